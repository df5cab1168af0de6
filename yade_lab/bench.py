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


def bench_dask(out_dir, quick=False) -> dict:
    """Throughput of the 16-run table scripts/dask-bench.table (150 spheres, 3 % strain, about 1-2 s of
    CPU each) on the local process pool and on a Dask LocalCluster (127.0.0.1) of 1 and 2 workers
    (one job each, one thread per job); every configuration starts from an empty output directory
    and specimen cache, so each does the same 4 preparations and 16 runs. Scheduling overhead per
    job = (wall on Dask - wall on the local pool at the same concurrency) / 16. The reference for
    each configuration is the simulation time inside its own jobs (sum of the runs' YADE wall
    times / (wall x concurrency)), measured in the same run. Needs both cores: run it as
    ``cpuslot -n 2 bin/yade-lab bench --only dask``."""
    from distributed import Client, LocalCluster
    from .batch_table import specs_from_table
    from .executors import DaskExecutor, LocalExecutor
    from .results import read_run
    from .runner import run_batch
    table = os.path.join(REPO_ROOT, "scripts", "dask-bench.table")
    specs = specs_from_table(table)
    if quick:
        specs = specs[:8]
    work = tempfile.mkdtemp(prefix="bench-dask-", dir=out_dir)
    old_prefix = os.environ.get("YADE_LAB_JOB_PREFIX")
    os.environ["YADE_LAB_JOB_PREFIX"] = ""  # the benchmark holds both cores itself (cpuslot -n 2)
    configs = []
    try:
        def one(name, executor, concurrency):
            out = os.path.join(work, name)
            t0 = time.perf_counter()
            recs = run_batch(specs, out, cache_dir=os.path.join(work, f"cache-{name}"), log=None, executor=executor,
                             jobs=concurrency)
            wall = time.perf_counter() - t0
            ok = [r for r in recs if r["status"] == "completed"]
            sim = sum(float(read_run(r["path"]).provenance["wall_time_s"]) for r in ok)
            configs.append({"name": name, "concurrency": concurrency, "wall_time_s": round(wall, 3),
                            "completed": len(ok), "failed": len(recs) - len(ok),
                            "jobs_per_minute": round(60.0 * len(ok) / wall, 2),
                            "simulation_time_s": round(sim, 3),
                            "simulation_share": round(sim / (wall * concurrency), 3)})
            return recs

        for k in (1, 2):
            one(f"local-{k}", LocalExecutor(jobs=k), k)
        for k in (1, 2):
            with LocalCluster(n_workers=k, threads_per_worker=1, processes=True, host="127.0.0.1",
                              dashboard_address="127.0.0.1:0") as cl, Client(cl) as client:
                one(f"dask-{k}-worker{'s' if k > 1 else ''}", DaskExecutor(client=client), k)
        by = {c["name"]: c for c in configs}
        n = len(specs)
        overhead = {f"{k}": round((by[f"dask-{k}-worker{'s' if k > 1 else ''}"]["wall_time_s"]
                                   - by[f"local-{k}"]["wall_time_s"]) / n, 3) for k in (1, 2)}
        ratio = {f"{k}": round(by[f"dask-{k}-worker{'s' if k > 1 else ''}"]["jobs_per_minute"]
                               / by[f"local-{k}"]["jobs_per_minute"], 3) for k in (1, 2)}
        res0 = read_run(next(os.path.join(work, "local-1", f) for f in sorted(os.listdir(os.path.join(work, "local-1")))
                             if f.endswith(".h5")))
        return {"benchmark": f"{n}-run table {os.path.relpath(table, REPO_ROOT)} on the local pool and on a Dask "
                             "LocalCluster (127.0.0.1), one job per worker, one thread per job",
                "runs": n, "particles": res0.provenance.get("particles"), "configs": configs,
                "dask_over_local_throughput": ratio,
                "scheduling_overhead_per_job_s": overhead,
                "speedup_2_over_1_workers": round(by["dask-2-workers"]["jobs_per_minute"]
                                                  / by["dask-1-worker"]["jobs_per_minute"], 3),
                "yade_version": res0.provenance.get("yade_version"), "lab_version": res0.provenance.get("lab_version"),
                "command": "cpuslot -n 2 bin/yade-lab bench --only dask" + (" --quick" if quick else "")}
    finally:
        if old_prefix is None:
            os.environ.pop("YADE_LAB_JOB_PREFIX", None)
        else:
            os.environ["YADE_LAB_JOB_PREFIX"] = old_prefix
        shutil.rmtree(work, ignore_errors=True)


BENCHES = {"clay": bench_clay, "dask": bench_dask}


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
