"""Benchmarks (``make bench``): wall time of experiment series at the papers' size, and the lab's
throughput against a bare YADE loop on the same packing and contact law, measured in the same run.

Ratio method: one shear test (one thread) run by the lab, then the same number of steps of a bare
``O.run`` on the same cached specimen, engines and boundary motion, run right after it in a fresh
process; ratio = lab particle-steps/s (whole shear stage incl. sampling) / bare particle-steps/s.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

from .fileio import atomic_write_json
from .runner import PYTHON, REPO_ROOT


def _bare_command(spec, cache_dir, steps, engine="triaxial") -> list:
    code = (
        "import json,sys\n"
        "from yade_lab.spec import RunSpec\nfrom yade_lab.cards import validate_card\n"
        f"from yade_lab.engine.{engine} import bare_shear_throughput\n"
        "s=RunSpec.from_json(sys.argv[1])\n"
        "r=bare_shear_throughput(validate_card(s.material), s.params, s.seed, sys.argv[2], int(sys.argv[3]))\n"
        "print('BARE'+json.dumps(r))\n")
    return [PYTHON, "-c", code, spec.to_json(), cache_dir, str(steps)]


def _bare_result(stdout, stderr) -> dict:
    for line in stdout.splitlines():
        if line.startswith("BARE"):
            return json.loads(line[4:])
    raise RuntimeError(f"bare loop failed: {stderr[-2000:]}")


def _bare_in_subprocess(spec, cache_dir, steps) -> dict:
    code = (
        "import json,sys\n"
        "from yade_lab.spec import RunSpec\nfrom yade_lab.cards import validate_card\n"
        "from yade_lab.engine.triaxial import bare_shear_throughput\n"
        "s=RunSpec.from_json(sys.argv[1])\n"
        "r=bare_shear_throughput(validate_card(s.material), s.params, s.seed, sys.argv[2], int(sys.argv[3]))\n"
        "print('BARE'+json.dumps(r))\n")
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=REPO_ROOT)
    out = subprocess.run([PYTHON, "-c", code, spec.to_json(), cache_dir, str(steps)], capture_output=True,
                         text=True, env=env, cwd=REPO_ROOT)
    for line in out.stdout.splitlines():
        if line.startswith("BARE"):
            return json.loads(line[4:])
    raise RuntimeError(f"bare loop failed: {out.stderr[-2000:]}")


def bench_clay(out_dir, quick=False) -> dict:
    from .lab import build_specs, run_series
    from .results import read_run
    from .runner import run_batch
    work = tempfile.mkdtemp(prefix="bench-clay-", dir=out_dir)
    cache = os.path.join(work, "cache")
    os.environ["YADE_LAB_CACHE"] = cache
    try:
        specs = build_specs("clay-triaxial", quick=quick)
        t0 = time.perf_counter()
        summary = run_series(specs, os.path.join(work, "series"), jobs=2, log=lambda m: None)
        series_wall = time.perf_counter() - t0
        # throughput ratio on one test, one thread, nothing else of the lab's running
        spec = specs[-1]
        single_dir = os.path.join(work, "single")
        run_batch([spec], single_dir, jobs=1, cache_dir=cache, log=None)
        res = read_run([os.path.join(single_dir, f) for f in os.listdir(single_dir) if f.endswith(".h5")][0])
        steps = int(res.provenance["stage_steps"]["shear"])
        lab_rate = float(res.provenance["shear_particle_steps_per_s"])
        bare = _bare_in_subprocess(spec, cache, steps)
        runs = [{"label": r["label"], "particles": r["particles"], "wall_time_s": r["wall_time_s"],
                 "checks_ok": r["summary"]["checks_ok"]} for r in summary["runs"]]
        return {"benchmark": "clay-triaxial series (3 OCRs, prepare + consolidate + undrained shear to 15 %)",
                "quick": quick, "particles": res.provenance["particles"], "series_wall_time_s": series_wall,
                "series_target_s": 300.0, "jobs": 2, "runs": runs, "failed": len(summary["failed"]),
                "friction_angles": {k: summary["series"].get(k) for k in ("phi_peak_deg", "phi_cs_deg")},
                "ratio_test": {"label": res.summary["label"], "shear_steps": steps,
                               "lab_particle_steps_per_s": lab_rate,
                               "bare_particle_steps_per_s": bare["particle_steps_per_s"],
                               "lab_over_bare": lab_rate / bare["particle_steps_per_s"], "target": 0.9},
                "yade_version": res.provenance["yade_version"], "lab_version": res.provenance["lab_version"],
                "command": "make bench" + (" QUICK=1" if quick else "")}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def bench_rockfill(out_dir, quick=False) -> dict:
    """The full rockfill series (3 normal stresses on one deposited specimen, 2 one-thread jobs) from an
    empty cache, and the lab/bare throughput ratio measured in the same run: the 100 kPa test runs alone
    in the series' second round, and the bare loop (same deposited specimen, compression, engines and
    shear boundary, one ``O.run``) is started on the free core as soon as the other job of the first
    round has finished, so lab and bare step side by side under the same load (no third process)."""
    from .cards import validate_card
    from .engine.directshear import expected_shear_steps
    from .lab import build_specs, run_series
    from .results import read_run
    work = tempfile.mkdtemp(prefix="bench-rockfill-", dir=out_dir)
    cache = os.path.join(work, "cache")
    os.environ["YADE_LAB_CACHE"] = cache
    try:
        specs = build_specs("rockfill-shear", quick=quick)
        spec = specs[-1]
        steps = expected_shear_steps(validate_card(spec.material), spec.params)
        env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=REPO_ROOT)
        st = {"started": 0, "finished": 0, "bare": None, "bare_started_s": None}
        t0 = time.perf_counter()

        def hook(msg):
            if msg.startswith("[batch] run "):
                st["started"] += 1
            elif msg.startswith("[batch] ") and msg.split(": ", 1)[-1].split()[0] in ("completed", "failed"):
                st["finished"] += 1
            if st["bare"] is None and st["started"] == len(specs) and st["started"] - st["finished"] == 1:
                st["bare"] = subprocess.Popen(_bare_command(spec, cache, steps, "directshear"), stdout=subprocess.PIPE,
                                              stderr=subprocess.PIPE, text=True, env=env, cwd=REPO_ROOT)
                st["bare_started_s"] = time.perf_counter() - t0

        summary = run_series(specs, os.path.join(work, "series"), jobs=2, log=hook)
        series_wall = time.perf_counter() - t0
        if st["bare"] is None:  # the series failed before its last round: measure the bare loop alone
            st["bare"] = subprocess.Popen(_bare_command(spec, cache, steps, "directshear"), stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True, env=env, cwd=REPO_ROOT)
        out, err = st["bare"].communicate()
        bare = _bare_result(out, err)
        bare_end = time.perf_counter() - t0
        run = [r for r in summary["runs"] if r["run_id"] == spec.run_id]
        res = read_run(os.path.join(work, "series", run[0]["file"])) if run else None
        lab_rate = float(res.provenance["shear_particle_steps_per_s"]) if res else None
        runs = [{"label": r["label"], "particles": r["particles"], "wall_time_s": r["wall_time_s"],
                 "stage_wall_time_s": None, "checks_ok": r["summary"]["checks_ok"],
                 "shear_stress_at_5pct_kpa": r["summary"].get("shear_stress_at_5pct_kpa")} for r in summary["runs"]]
        for r in runs:
            rr = read_run(os.path.join(work, "series", [x for x in summary["runs"] if x["label"] == r["label"]][0]["file"]))
            r["stage_wall_time_s"] = rr.provenance.get("stage_wall_time_s")
            r["stage_steps"] = rr.provenance.get("stage_steps")
            r["porosity_at_shear_start"] = rr.provenance.get("porosity_at_shear_start")
        prep = res.provenance["preparation"] if res else {}
        # the series itself is the paper-size result (make rockfill-shear runs the same specs): keep it
        keep = os.path.join(out_dir, "rockfill-shear-series")
        shutil.rmtree(keep, ignore_errors=True)
        shutil.copytree(os.path.join(work, "series"), keep,
                        ignore=shutil.ignore_patterns(".checkpoints", ".specs", "*.log"))
        return {"benchmark": "rockfill-shear series (deposit once; compress + shear to 5 % at 50, 75, 100 kPa)",
                "quick": quick, "particles": res.provenance["particles"] if res else None,
                "series_wall_time_s": series_wall, "series_target_s": 600.0, "jobs": 2, "runs": runs,
                "failed": len(summary["failed"]), "deposition": {k: prep.get(k) for k in (
                    "steps", "wall_time_s", "porosity", "surface_height_m", "kinetic_over_released_energy")},
                "series": {k: summary["series"].get(k) for k in ("table", "mohr_coulomb")},
                "ratio_test": {"label": run[0]["label"] if run else None, "shear_steps_lab": (
                    res.provenance["stage_steps"]["shear"] if res else None), "shear_steps_bare": bare["steps"],
                               "lab_particle_steps_per_s": lab_rate,
                               "bare_particle_steps_per_s": bare["particle_steps_per_s"],
                               "lab_over_bare": lab_rate / bare["particle_steps_per_s"] if lab_rate else None,
                               "bare_started_at_s": st["bare_started_s"], "bare_finished_at_s": bare_end,
                               "target": 0.9},
                "yade_version": res.provenance["yade_version"] if res else None,
                "lab_version": res.provenance["lab_version"] if res else None,
                "series_output": keep,
                "command": "make bench [WHICH=rockfill-shear]" + (" QUICK=1" if quick else "")}
    finally:
        shutil.rmtree(work, ignore_errors=True)


BENCHES = {"clay": bench_clay, "rockfill-shear": bench_rockfill}


def main(out_dir="results/bench", quick=False, which="all") -> int:
    os.makedirs(out_dir, exist_ok=True)
    names = list(BENCHES) if which == "all" else which.split(",")
    for name in names:
        if name not in BENCHES:
            print(f"unknown benchmark {name} (known: {', '.join(BENCHES)})", file=sys.stderr)
            return 2
        res = BENCHES[name](out_dir, quick=quick)
        path = os.path.join(out_dir, f"{name}.json")
        atomic_write_json(path, res)
        print(json.dumps({k: v for k, v in res.items() if k != "runs"}, indent=1, default=str))
        print(f"wrote {path}")
    return 0
