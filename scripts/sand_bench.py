"""Benchmark of the sand direct shear (seed 001) on this machine: ``make sand-bench`` -> results/bench/sand.json.

1. The four times upscaled test at 160 kPa, run by the lab (one thread, default parameters: I = 2.5e-3); the
   scene at the start of its shear stage is saved (``$YADE_LAB_SAND_SAVE_SHEAR_START``) and a bare YADE
   ``O.run`` continues it in a fresh process (same packing, contacts, engines, lower-box velocity; no servo,
   no sampling): ratio = lab particle-steps/s over the whole shear stage / bare particle-steps/s.
2. ``--x2-sample STEPS``: the bare loop on a twice upscaled specimen (generated with a fast one-layer
   settling under 100 g: a packing for timing only, not a test specimen), STEPS steps: the particle-steps/s
   at 8x the particles. (The full x2 test, ~8,300 spheres, costs ~30 core-minutes here: run it with
   ``make sand-coarse-graining`` when the CPU is available.)
3. EXTRAPOLATION (labelled as such) of the unscaled test (~66,500 spheres, never run here): steps of each stage
   x 4 (time step ~ smallest radius) over the measured x4 run, particles from the sieve table, at the
   particle-steps/s of the finest sample (x2 bare x the lab/bare ratio, else x4).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

from yade_lab.fileio import atomic_write_json  # noqa: E402
from yade_lab.lab import build_specs  # noqa: E402
from yade_lab.runner import PYTHON, run_spec  # noqa: E402


def bare(spec, cache, steps):
    code = ("import json,sys\nfrom yade_lab.spec import RunSpec\nfrom yade_lab.cards import validate_card\n"
            "from yade_lab.engine.sandshear import bare_shear_throughput\n"
            "s=RunSpec.from_json(sys.argv[1])\n"
            "r=bare_shear_throughput(validate_card(s.material), s.params, s.seed, sys.argv[2], int(sys.argv[3]))\n"
            "print('BARE'+json.dumps(r))\n")
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=ROOT)
    t0 = time.perf_counter()
    out = subprocess.run([PYTHON, "-c", code, spec.to_json(), cache, str(steps)], capture_output=True, text=True,
                         env=env, cwd=ROOT)
    for line in out.stdout.splitlines():
        if line.startswith("BARE"):
            r = json.loads(line[4:])
            r["process_wall_time_s"] = time.perf_counter() - t0
            return r
    raise RuntimeError(out.stderr[-3000:])


def bare_from_state(state, steps):
    code = ("import json,sys\nfrom yade_lab.engine.sandshear import bare_throughput_from_state\n"
            "print('BARE'+json.dumps(bare_throughput_from_state(sys.argv[1], int(sys.argv[2]))))\n")
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=ROOT)
    out = subprocess.run([PYTHON, "-c", code, state, str(steps)], capture_output=True, text=True, env=env, cwd=ROOT)
    for line in out.stdout.splitlines():
        if line.startswith("BARE"):
            return json.loads(line[4:])
    raise RuntimeError(out.stderr[-3000:])


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="results/bench")
    ap.add_argument("--x2-sample", type=int, default=0, help="bare steps on a x2 packing (0: skip)")
    ap.add_argument("--bare-steps", type=int, default=4000)
    a = ap.parse_args(argv)
    work = tempfile.mkdtemp(prefix="bench-sand-")
    cache = os.path.join(work, "cache")
    spec = build_specs("sand-shear", sets={"upscale": 4.0, "normal_stress_kpa": 160.0})[0]
    state = os.path.join(work, "x4-shear-start.yade")
    os.environ["YADE_LAB_SAND_SAVE_SHEAR_START"] = state
    t0 = time.perf_counter()
    res = run_spec(spec, os.path.join(work, "x4"), cache_dir=cache)
    wall = time.perf_counter() - t0
    del os.environ["YADE_LAB_SAND_SAVE_SHEAR_START"]
    p = res.provenance
    lab_pss = p["shear_particle_steps_per_s"]
    b4 = bare_from_state(state, min(a.bare_steps, p["stage_steps"]["shear"]))
    out = {"x4_160kpa": {"particles": p["particles"], "contacts_end": p["contacts_end"], "wall_time_s": wall,
                         "stage_wall_time_s": p["stage_wall_time_s"], "stage_steps": p["stage_steps"],
                         "dt_s": p["dt_s"], "lab_shear_particle_steps_per_s": lab_pss,
                         "bare_particle_steps_per_s": b4["particle_steps_per_s"],
                         "lab_over_bare": lab_pss / b4["particle_steps_per_s"], "checks": res.checks,
                         "summary": res.summary, "inertial_number": spec.params["inertial_number"]},
           "command": "make sand-bench", "threads": 1}
    ratio = out["x4_160kpa"]["lab_over_bare"]
    pss, basis = lab_pss, "x4 lab shear"
    if a.x2_sample:
        s2 = build_specs("sand-shear", sets={"upscale": 2.0, "normal_stress_kpa": 160.0, "layers": 1,
                                             "generation_gravity_factor": 100.0, "generation_unbalanced": 0.5})[0]
        b2 = bare(s2, cache, a.x2_sample)
        out["x2_sample"] = dict(b2, note="bare loop on a fast one-layer 100 g packing (timing only)")
        pss, basis = b2["particle_steps_per_s"] * ratio, "x2 bare x lab/bare ratio"
    from yade_lab.cards import load_card
    sys.path.insert(0, HERE)
    from sand_coarse_graining import particles_at
    from yade_lab.spec import validate_params
    from yade_lab.experiments import sand_shear as exp
    n1, _, _ = particles_at(load_card(os.path.join(ROOT, exp.DEFAULT_CARD)), validate_params(exp.PARAMS, {}), 1.0)
    steps1 = {k: v * 4 for k, v in p["stage_steps"].items()}
    t1 = n1 * sum(steps1.values()) / pss
    out["unscaled_160kpa_EXTRAPOLATED"] = {
        "particles": n1, "steps": steps1, "particle_steps_per_s": pss, "basis": basis,
        "wall_time_s_one_thread": t1, "wall_time_h_one_thread": t1 / 3600,
        "note": "EXTRAPOLATION, not a run: x4 stage steps x 4 (dt ~ smallest radius), particles from the sieve "
                "table, throughput of the finest sample; 2 threads would give at most ~1.8x"}
    os.makedirs(a.out, exist_ok=True)
    atomic_write_json(os.path.join(a.out, "sand.json"), out)
    print(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
