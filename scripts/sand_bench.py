"""Benchmark of the sand direct shear (seed 001) on this machine: ``make sand-bench`` -> results/bench/sand.json.

    PYTHONPATH=. /usr/bin/python3 scripts/sand_bench.py --out results/bench [--scales 4 2 1] [--threads N]

For each upscaling factor in ``--scales`` (default 4; the issue's targets are 2: at most 10 min, and 1, the
unscaled specimen: at most 2 h, both on this 2-core machine), the whole test at 160 kPa with the default
parameters (I = 2.5e-3, 8 mm), run by the lab from an empty cache (generation, confinement and shear all
timed) with ``--threads`` OpenMP threads (default: $OMP_NUM_THREADS or 1; set before YADE is imported):

1. the lab's run: stage steps, wall times, checks (quasi-static by the inertial number and the unbalanced
   force among them), peak and residual;
2. bare loops continue the lab's final scene in memory for ``--bare-steps`` (same packing, contacts, engines,
   time stepper, the lower half moving at the shear velocity again; no servo, no sampling, no rolling
   refresh), once as YADE's ``O.run`` and once as ``O.step()`` in a Python loop: ratio = the lab's
   particle-steps/s over its last ``--bare-steps`` shear steps (records carry the elapsed wall time) / the
   faster bare loop's. For comparison, the former reference: the scene saved at the start of the shear
   (``$YADE_LAB_SAND_SAVE_SHEAR_START``) reloaded in a fresh process and run by ``O.run``;
3. for every target scale not run, an EXTRAPOLATION (labelled as such) from the finest scale run: steps of
   each stage x (that scale / target scale) (the time step follows the smallest radius), particles from the
   sieve table, at the finest run's particle-steps/s.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

#: the issue's wall-time targets on this 2-core machine (s)
TARGETS_S = {2.0: 600.0, 1.0: 7200.0}


def bare_from_state(state, steps, threads):
    """YADE's O.run from the saved scene, reloaded in a fresh process with ``threads`` OpenMP threads."""
    code = ("import json,sys\nfrom yade_lab.engine.sandshear import bare_throughput_from_state\n"
            "print('BARE'+json.dumps(bare_throughput_from_state(sys.argv[1], int(sys.argv[2]))))\n")
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), PYTHONPATH=ROOT)
    from yade_lab.runner import PYTHON
    out = subprocess.run([PYTHON, "-c", code, state, str(steps)], capture_output=True, text=True, env=env, cwd=ROOT)
    for line in out.stdout.splitlines():
        if line.startswith("BARE"):
            return json.loads(line[4:])
    raise RuntimeError(out.stderr[-3000:])


def run_scale(scale, pressure, work, threads, bare_steps, log=None, sets=None):
    from yade_lab.lab import build_specs
    from yade_lab.runner import run_spec
    spec = build_specs("sand-shear", sets=dict(sets or {}, upscale=scale, normal_stress_kpa=pressure))[0]
    tag = f"x{scale:g}"
    state = os.path.join(work, f"{tag}-shear-start.yade")
    os.environ["YADE_LAB_SAND_SAVE_SHEAR_START"] = state
    t0 = time.perf_counter()
    try:
        res = run_spec(spec, os.path.join(work, tag), cache_dir=os.path.join(work, f"cache-{tag}"), log=log)
    finally:
        del os.environ["YADE_LAB_SAND_SAVE_SHEAR_START"]
    wall = time.perf_counter() - t0
    p = res.provenance
    lab_pss = p["shear_particle_steps_per_s"]
    n_bare = min(bare_steps, p["stage_steps"]["shear"])
    # like for like: the lab's wall time over its last n_bare shear steps (records carry the step and the
    # elapsed wall time; linear interpolation) against bare loops continuing the same scene in memory
    from yade_lab.engine.sandshear import bare_continuation_throughput
    bares = {loop: bare_continuation_throughput(n_bare, loop) for loop in ("step", "run")}
    bare = max(bares.values(), key=lambda b: b["particle_steps_per_s"])  # the faster bare loop is the reference
    step, wall_s = np.asarray(res.series["step"]), np.asarray(res.series["elapsed_wall_time"])
    lab_last = p["particles"] * n_bare / float(wall_s[-1] - np.interp(step[-1] - n_bare, step, wall_s))
    # the former reference, kept for comparison: a bare O.run from the scene saved at the start of the shear
    # and reloaded in a fresh process (a reloaded scene steps slower here: see docs/sand.md)
    reloaded = bare_from_state(state, n_bare, threads)
    os.remove(state)
    q = res.checks["quasi_static"]
    row = {"upscale": scale, "particles": p["particles"], "contacts_end": p["contacts_end"], "wall_time_s": wall,
           "stage_wall_time_s": p["stage_wall_time_s"], "stage_steps": p["stage_steps"],
           "time_step": p.get("time_step"), "threads": threads,
           "lab_shear_particle_steps_per_s": lab_pss,
           "lab_last_steps_particle_steps_per_s": lab_last, "bare_particle_steps_per_s": bare["particle_steps_per_s"],
           "bare_steps": n_bare, "lab_over_bare": lab_last / bare["particle_steps_per_s"],
           "bare_loops_particle_steps_per_s": {k: b["particle_steps_per_s"] for k, b in bares.items()},
           "bare_reloaded_start_particle_steps_per_s": reloaded["particle_steps_per_s"],
           "lab_over_bare_note": "lab over its last bare_steps shear steps / the faster bare loop (YADE's O.run or "
                                 "O.step() in a Python loop) continuing the same scene in memory for as many steps",
           "quasi_static": q, "all_checks_ok": all(c.get("ok", True) for c in res.checks.values()),
           "summary": res.summary, "inertial_number": spec.params["inertial_number"], "sets": dict(sets or {}),
           "mass_scaling": p.get("mass_scaling")}
    if scale in TARGETS_S:
        row["target_wall_time_s"] = TARGETS_S[scale]
        row["target_met"] = bool(wall <= TARGETS_S[scale] and q["ok"])
    return row


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="results/bench")
    ap.add_argument("--scales", type=float, nargs="+", default=[4.0], help="upscaling factors run in full")
    ap.add_argument("--pressure", type=float, default=160.0, help="normal stress (kPa)")
    ap.add_argument("--threads", type=int, default=int(os.environ.get("OMP_NUM_THREADS", "1")))
    ap.add_argument("--bare-steps", type=int, default=4000)
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="test parameters besides the defaults (e.g. mass_scaling_quantile=2), validated before any run")
    a = ap.parse_args(argv)
    if a.threads < 1:
        ap.error("--threads must be >= 1")
    if os.environ.get("OMP_NUM_THREADS") != str(a.threads):
        # YADE reads OMP_NUM_THREADS when it is imported: restart with it set
        env = dict(os.environ, OMP_NUM_THREADS=str(a.threads))
        os.execve(sys.executable, [sys.executable] + sys.argv, env)
    from yade_lab.cards import load_card
    from yade_lab.fileio import atomic_write_json
    from yade_lab.spec import validate_params
    from yade_lab.experiments import sand_shear as exp
    sys.path.insert(0, HERE)
    from sand_coarse_graining import particles_at
    from yade_lab.lab import parse_sets
    sets = parse_sets(a.set, "--set")
    for k in ("upscale", "normal_stress_kpa"):
        if k in sets:
            ap.error(f"--set {k}: given by --scales / --pressure")
    validate_params(exp.PARAMS, sets)  # bad names or values fail here, before any simulation
    work = tempfile.mkdtemp(prefix="bench-sand-")
    out = {"command": "scripts/sand_bench.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "threads": a.threads, "normal_stress_kpa": a.pressure, "sets": sets, "runs": {}}
    for s in sorted(a.scales, reverse=True):
        print(f"[sand-bench] x{s:g} at {a.pressure:g} kPa, {a.threads} thread(s)", flush=True)
        out["runs"][f"x{s:g}"] = row = run_scale(s, a.pressure, work, a.threads, a.bare_steps,
                                                 log=lambda m: print(m, flush=True), sets=sets)
        print(f"[sand-bench] x{s:g}: {row['particles']} spheres, {row['wall_time_s']:.1f} s, lab/bare "
              f"{row['lab_over_bare']:.3f}, checks ok {row['all_checks_ok']}", flush=True)
    finest = out["runs"][f"x{min(a.scales):g}"]
    card = load_card(os.path.join(ROOT, exp.DEFAULT_CARD))
    for target in sorted(TARGETS_S):
        if target in a.scales or target > min(a.scales):
            continue
        n, _, _ = particles_at(card, validate_params(exp.PARAMS, {}), target)
        f = finest["upscale"] / target
        steps = {k: v * f for k, v in finest["stage_steps"].items()}
        t = n * sum(steps.values()) / finest["lab_shear_particle_steps_per_s"]
        out[f"x{target:g}_EXTRAPOLATED"] = {
            "particles": n, "steps": steps, "particle_steps_per_s": finest["lab_shear_particle_steps_per_s"],
            "basis": f"x{finest['upscale']:g} run, {a.threads} thread(s)", "wall_time_s": t,
            "target_wall_time_s": TARGETS_S[target],
            "note": "EXTRAPOLATION, not a run: stage steps x upscale ratio (dt ~ smallest radius), particles "
                    "from the sieve table, the finest run's shear throughput"}
    os.makedirs(a.out, exist_ok=True)
    atomic_write_json(os.path.join(a.out, "sand.json"), out)
    print(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
