"""Benchmarks (``make bench``): wall time of experiment series at the papers' size, and the lab's
throughput against a bare YADE loop on the same packing and contact law, measured in the same run.

Ratio method: one shear test (one thread) run by the lab, then the same number of steps of a bare
``O.run`` on the same cached specimen, engines and boundary motion, run right after it in a fresh
process; ratio = lab particle-steps/s (whole shear stage incl. sampling) / bare particle-steps/s.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from .fileio import atomic_write_json
from .runner import PYTHON, REPO_ROOT


def _engine_command(module, function, spec, cache_dir, *args) -> list:
    """Command line calling ``yade_lab.engine.<module>.<function>(card, params, seed, cache_dir, *args)`` for
    ``spec`` in a fresh process (``args`` JSON-encoded); it prints its result as ``BARE<json>``."""
    code = (
        "import json,sys\n"
        "from yade_lab.spec import RunSpec\nfrom yade_lab.cards import validate_card\n"
        f"from yade_lab.engine.{module} import {function} as fn\n"
        "s=RunSpec.from_json(sys.argv[1])\n"
        "r=fn(validate_card(s.material), s.params, s.seed, sys.argv[2], *json.loads(sys.argv[3]))\n"
        "print('BARE'+json.dumps(r))\n")
    return [PYTHON, "-c", code, spec.to_json(), cache_dir, json.dumps(list(args))]


def _engine_env() -> dict:
    return dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=REPO_ROOT)


def _bare_result(stdout, stderr) -> dict:
    for line in stdout.splitlines():
        if line.startswith("BARE"):
            return json.loads(line[4:])
    raise RuntimeError(f"bare loop failed: {stderr[-2000:]}")


def bench_clay(out_dir, quick=False, ratio_strain=0.03, ratio_repeats=2) -> dict:
    from .lab import build_specs, run_series
    from .results import read_run
    work = tempfile.mkdtemp(prefix="bench-clay-", dir=out_dir)
    cache = os.path.join(work, "cache")
    os.environ["YADE_LAB_CACHE"] = cache
    try:
        specs = build_specs("clay-triaxial", quick=quick)
        t0 = time.perf_counter()
        summary = run_series(specs, os.path.join(work, "series"), jobs=2, log=lambda m: None)
        series_wall = time.perf_counter() - t0
        # throughput ratio in one process alone on the machine, lab and bare alternated A B B A over the first
        # share of the last test's shear, from its cached specimen (triaxial.interleaved_throughput)
        spec = specs[-1]
        proc = subprocess.run(_engine_command("triaxial", "interleaved_throughput", spec, cache, float(ratio_strain),
                                              int(ratio_repeats)), capture_output=True, text=True, env=_engine_env(),
                              cwd=REPO_ROOT)
        ratio = _bare_result(proc.stdout, proc.stderr)
        res = read_run(os.path.join(work, "series", [r for r in summary["runs"] if r["run_id"] == spec.run_id][0]["file"]))
        runs = [{"label": r["label"], "particles": r["particles"], "wall_time_s": r["wall_time_s"],
                 "checks_ok": r["summary"]["checks_ok"]} for r in summary["runs"]]
        return {"benchmark": "clay-triaxial series (3 OCRs, prepare + consolidate + undrained shear to 15 %)",
                "quick": quick, "particles": res.provenance["particles"], "series_wall_time_s": series_wall,
                "series_target_s": 300.0, "jobs": 2, "runs": runs, "failed": len(summary["failed"]),
                "friction_angles": {k: summary["series"].get(k) for k in ("phi_peak_deg", "phi_cs_deg")},
                "ratio_test": dict(ratio, label=res.summary["label"], target=0.9,
                                   method="one process after the series, alone: the lab's test and a bare O.run "
                                          "alternated A B B A over the first axial strain share of the shear, same "
                                          "cached prepared specimen"),
                "yade_version": res.provenance["yade_version"], "lab_version": res.provenance["lab_version"],
                "command": "make bench" + (" QUICK=1" if quick else "")}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def bench_rockfill(out_dir, quick=False, ratio_strain=0.01, ratio_repeats=2) -> dict:
    """The full rockfill series (3 normal stresses on one deposited specimen, 2 one-thread jobs) from an
    empty cache, then the lab/bare throughput ratio measured in the same run, interleaved: one process, alone
    on the machine, alternates the lab's shear stage and a bare ``O.run`` over the first ``ratio_strain`` of
    the 100 kPa test's shear from its cached compressed specimen, A B B A (``directshear.interleaved_throughput``),
    so that neither the other job of the series nor a drift of the machine's speed enters the ratio. (A bare
    loop run beside the series' last job, as before, ran mostly alone after the series ended and read 0.82 on a
    run whose lab code had not changed from one reading 0.95.)"""
    from .lab import build_specs, run_series
    from .results import read_run
    work = tempfile.mkdtemp(prefix="bench-rockfill-", dir=out_dir)
    cache = os.path.join(work, "cache")
    os.environ["YADE_LAB_CACHE"] = cache
    try:
        specs = build_specs("rockfill-shear", quick=quick)
        spec = max(specs, key=lambda s: float(s.params["normal_stress_kpa"]))
        t0 = time.perf_counter()
        summary = run_series(specs, os.path.join(work, "series"), jobs=2)
        series_wall = time.perf_counter() - t0
        proc = subprocess.run(_engine_command("directshear", "interleaved_throughput", spec, cache, float(ratio_strain),
                                              int(ratio_repeats)), capture_output=True, text=True, env=_engine_env(),
                              cwd=REPO_ROOT)
        ratio = _bare_result(proc.stdout, proc.stderr)
        run = [r for r in summary["runs"] if r["run_id"] == spec.run_id]
        res = read_run(os.path.join(work, "series", run[0]["file"])) if run else None
        runs = [{"label": r["label"], "particles": r["particles"], "wall_time_s": r["wall_time_s"],
                 "stage_wall_time_s": None, "checks_ok": r["summary"]["checks_ok"],
                 "shear_stress_at_5pct_kpa": r["summary"].get("shear_stress_at_5pct_kpa")} for r in summary["runs"]]
        for r in runs:
            rr = read_run(os.path.join(work, "series", [x for x in summary["runs"] if x["label"] == r["label"]][0]["file"]))
            r["stage_wall_time_s"] = rr.provenance.get("stage_wall_time_s")
            r["stage_steps"] = rr.provenance.get("stage_steps")
            r["shear_particle_steps_per_s_in_series"] = rr.provenance.get("shear_particle_steps_per_s")
            r["porosity_at_shear_start"] = rr.provenance.get("porosity_at_shear_start")
            r["compression_stages"] = [{k: st.get(k) for k in ("stage_kpa", "steps", "cached", "wall_time_s", "porosity")}
                                       for st in rr.provenance.get("compression_stages") or []]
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
                "ratio_test": dict(ratio, label=run[0]["label"] if run else None, target=0.9,
                                   method="one process after the series, alone: lab shear stage and bare O.run "
                                          "alternated A B B A over the first shear strain share, same cached "
                                          "compressed specimen"),
                "yade_version": res.provenance["yade_version"] if res else None,
                "lab_version": res.provenance["lab_version"] if res else None,
                "series_output": keep,
                "command": "make bench [WHICH=rockfill-shear]" + (" QUICK=1" if quick else "")}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _tt_bare(spec, cache_dir, steps, schedule=None) -> subprocess.Popen:
    """The bare loop in a fresh process; ``schedule`` ([steps, r1, r2, r3] rows) replays a lab test's deformation."""
    return subprocess.Popen(_engine_command("truetriax", "bare_shear_throughput", spec, cache_dir, int(steps), schedule),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_engine_env(), cwd=REPO_ROOT)


def _tt_result(proc) -> dict:
    out, err = proc.communicate()
    return _bare_result(out, err)


TT_BENCH_SETS = {"mean_stress_kpa": 2400.0, "b": 0.5}


def _tt_spec(quick):
    from .lab import build_specs
    return build_specs("true-triaxial", sets=dict(TT_BENCH_SETS), quick=quick)[0]


def _tt_cache(out_dir):
    return os.environ.get("YADE_LAB_BENCH_CACHE", os.path.join(os.path.abspath(out_dir), ".cache-true-triaxial"))


def replay_schedule(series, dt) -> list:
    """[steps, rate_1, rate_2, rate_3] per record interval of a true-triaxial run (compression positive, 1/s), from
    its log strains and step counts: the cell deformation the bare loop replays."""
    step = np.asarray(series["step"], float)
    rows = []
    for k in range(1, len(step)):
        n = int(round(step[k] - step[k - 1]))
        if n <= 0:
            continue
        rows.append([n] + [float((series[f"strain_{i}"][k] - series[f"strain_{i}"][k - 1]) / (n * dt)) for i in (1, 2, 3)])
    return rows


def sweep_extrapolation(single: dict, parallel_efficiency: float = 1.0, jobs: int = 2) -> dict:
    """Wall time (s) of the 30-test sweep on ``jobs`` cores from one measured test at p_ref: the shear steps scale
    as 1 / rate ~ p^-1/2 (rate from the inertial number), the per-step cost does not depend on p or b; the
    frictionless specimen is built once, the hydrostatic loading once per p; jobs run ``jobs`` at a time,
    each at ``parallel_efficiency`` of the single-job speed."""
    from .experiments.true_triaxial import B_VALUES, MEAN_STRESSES_KPA
    p_ref = single["mean_stress_kpa"]
    shear = single["shear_wall_time_s"] / parallel_efficiency
    tests = sum(shear * math.sqrt(p_ref / p) for p in MEAN_STRESSES_KPA for _ in B_VALUES)
    hydro = len(MEAN_STRESSES_KPA) * single["hydrostatic_wall_time_s"] / parallel_efficiency
    base = single["prepare_wall_time_s"]
    overhead = single["test_overhead_s"] * len(MEAN_STRESSES_KPA) * len(B_VALUES)
    total = base + hydro / jobs + (tests + overhead) / jobs
    return {"tests": len(MEAN_STRESSES_KPA) * len(B_VALUES), "jobs": jobs, "parallel_efficiency": parallel_efficiency,
            "frictionless_preparation_s": base, "hydrostatic_loading_s_total": hydro, "shear_s_total": tests,
            "per_test_overhead_s_total": overhead, "sweep_wall_time_s": total, "sweep_wall_time_min": total / 60.0,
            "target_min": 45.0, "method": "shear steps ~ p^-1/2 from the measured test at p_ref; "
                                           "the frictionless specimen once, the hydrostatic loading once per p"}


def bench_true_triaxial(out_dir, quick=False) -> dict:
    """One full-size test (8,927 spheres, p = 2.4 MPa, b = 0.5): wall times of every stage, lab/bare throughput
    ratio in shear (the bare loop replays this test's cell deformation: ``replay_schedule``), and the extrapolated 30-test sweep on 2 cores (parallel efficiency from
    results/bench/true-triaxial-parallel.json when measured, else 1)."""
    from .results import read_run
    from .runner import run_batch
    cache = _tt_cache(out_dir)
    work = tempfile.mkdtemp(prefix="bench-tt-", dir=out_dir)
    try:
        spec = _tt_spec(quick)
        t0 = time.perf_counter()
        recs = run_batch([spec], work, jobs=1, cache_dir=cache, log=None)
        wall = time.perf_counter() - t0
        if recs[0]["status"] != "completed":
            raise RuntimeError(f"bench run failed: {recs[0].get('cause')}")
        res = read_run(recs[0]["path"])
        prov = res.provenance
        prep = prov["preparation"]
        steps = int(prov["stage_steps"]["shear"])
        lab_rate = float(prov["shear_particle_steps_per_s"])
        schedule = replay_schedule(res.series, prov["dt_s"])
        bare = _tt_result(_tt_bare(spec, cache, steps, schedule))
        bare_steps = bare["steps"]
        single = {"mean_stress_kpa": spec.params["mean_stress_kpa"], "b": spec.params["b"],
                  "particles": prov["particles"], "shear_steps": steps, "dt_s": prov["dt_s"],
                  "prepare_steps": prep["prepare"]["steps"], "hydrostatic_steps": prep["hydrostatic"]["steps"],
                  "prepare_wall_time_s": prep["prepare"]["wall_time_s"],
                  "hydrostatic_wall_time_s": prep["hydrostatic"]["wall_time_s"],
                  "shear_wall_time_s": prov["shear_wall_time_s"], "run_wall_time_s": prov["wall_time_s"],
                  "batch_wall_time_s": wall,
                  "test_overhead_s": max(0.0, prov["wall_time_s"] - prov["shear_wall_time_s"]
                                         - (0.0 if prep.get("cached") else 0.0)),
                  "void_ratio_prepared": prep["void_ratio_frictionless"], "fabric_prepared": prep["fabric_frictionless"],
                  "void_ratio_at_shear_start": prov["void_ratio_at_shear_start"], "summary": res.summary,
                  "checks_ok": res.summary.get("checks_ok"), "stress_path": res.checks["stress_path"]}
        eff = 1.0
        par_path = os.path.join(out_dir, "true-triaxial-parallel.json")
        if os.path.exists(par_path):
            with open(par_path) as fh:
                eff = float(json.load(fh)["parallel_efficiency"])
        return {"benchmark": "true-triaxial: one test at the paper's size (p 2.4 MPa, b 0.5), spheres",
                "quick": quick, "single_test": single,
                "ratio_test": {"shear_steps": steps, "lab_particle_steps_per_s": lab_rate,
                               "bare_steps": bare_steps, "bare_particle_steps_per_s": bare["particle_steps_per_s"],
                               "lab_over_bare": lab_rate / bare["particle_steps_per_s"], "target": 0.9,
                               "bare": "same specimen and engines, no servo PyRunner and no records: the lab test's "
                                       "cell deformation replayed with the mean rates of each record interval "
                                       f"({bare['chunks']} O.run chunks), with YADE's own collider trigger (the "
                                       "lab's ColliderSchedule belongs to the lab loop)",
                               "bare_contacts_end": bare.get("contacts_end")},
                "sweep_extrapolation": sweep_extrapolation(single, eff),
                "yade_version": prov["yade_version"], "lab_version": prov["lab_version"],
                "command": "cpuslot bin/yade-lab bench --only true-triaxial" + (" --quick" if quick else "")}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def bench_true_triaxial_parallel(out_dir, quick=False, steps=1000) -> dict:
    """Parallel efficiency on 2 cores: two bare loops on the cached bench specimen at once, against one alone.
    Needs both cores (``cpuslot -n 2``); updates the sweep extrapolation in results/bench/true-triaxial.json."""
    cache = _tt_cache(out_dir)
    spec = _tt_spec(quick)
    single = _tt_result(_tt_bare(spec, cache, steps))
    procs = [_tt_bare(spec, cache, steps) for _ in range(2)]
    both = [_tt_result(p) for p in procs]
    eff = float(np.mean([b["particle_steps_per_s"] for b in both]) / single["particle_steps_per_s"])
    out = {"benchmark": "true-triaxial: two single-thread jobs at once against one", "steps": steps,
           "single_particle_steps_per_s": single["particle_steps_per_s"],
           "parallel_particle_steps_per_s": [b["particle_steps_per_s"] for b in both], "parallel_efficiency": eff,
           "command": "cpuslot -n 2 bin/yade-lab bench --only true-triaxial-parallel"}
    tt_path = os.path.join(out_dir, "true-triaxial.json")
    if os.path.exists(tt_path):
        with open(tt_path) as fh:
            tt = json.load(fh)
        tt["sweep_extrapolation"] = sweep_extrapolation(tt["single_test"], eff)
        atomic_write_json(tt_path, tt)
        out["sweep_extrapolation"] = tt["sweep_extrapolation"]
    return out


def bench_true_triaxial_options(out_dir, quick=True) -> dict:
    """Cost of the crushing and clump options against spheres: one test each on the quick cell (600 particles,
    p = 8 MPa, b = 0; its own specimen each, built first), wall time of the shear and particle-steps/s."""
    from .cards import load_card
    from .lab import build_specs
    from .results import read_run
    from .runner import run_batch
    cache = os.path.join(os.path.abspath(out_dir), ".cache-true-triaxial-options")
    work = tempfile.mkdtemp(prefix="bench-tt-opt-", dir=out_dir)
    variants = {"spheres": ({}, {}), "crushing": ({"crushing": True}, {}),
                "clumps": ({}, {"particle_shape": "clump", "clump_aspect_ratio": 1.5})}
    try:
        rows = {}
        for name, (sets, card_changes) in variants.items():
            spec = build_specs("true-triaxial", sets=dict(sets, mean_stress_kpa=8000.0, b=0.0), quick=True)[0]
            if card_changes:
                from .spec import RunSpec
                card = load_card(os.path.join(REPO_ROOT, "materials", "rockfill-seed002-table1.yaml"))
                spec = RunSpec(spec.experiment, card.with_values(**card_changes).to_dict(), spec.params, spec.seed)
            d = os.path.join(work, name)
            rec = run_batch([spec], d, jobs=1, cache_dir=cache, log=None)[0]
            if rec["status"] != "completed":
                rows[name] = {"failed": rec.get("cause")}
                continue
            res = read_run(rec["path"])
            pv = res.provenance
            rows[name] = {"particles_end": pv["particles"], "dt_s": pv["dt_s"], "shear_steps": pv["stage_steps"]["shear"],
                          "shear_wall_time_s": pv["shear_wall_time_s"],
                          "shear_particle_steps_per_s": pv["shear_particle_steps_per_s"],
                          "prepare_wall_time_s": pv["preparation"]["prepare"]["wall_time_s"],
                          "q_max_kpa": res.summary["q_max_kpa"], "broken": res.summary.get("broken_particles"),
                          "checks_ok": res.summary.get("checks_ok")}
        base = rows.get("spheres", {}).get("shear_wall_time_s")
        for name, r in rows.items():
            if base and "shear_wall_time_s" in r:
                r["shear_wall_time_over_spheres"] = r["shear_wall_time_s"] / base
        return {"benchmark": "true-triaxial options on the quick cell (600 particles, p 8 MPa, b 0)", "variants": rows,
                "command": "cpuslot bin/yade-lab bench --only true-triaxial-options"}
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


BENCHES = {"clay": bench_clay, "rockfill-shear": bench_rockfill, "true-triaxial": bench_true_triaxial, "true-triaxial-options": bench_true_triaxial_options,
           "true-triaxial-parallel": bench_true_triaxial_parallel, "dask": bench_dask}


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
