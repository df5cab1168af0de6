"""The Dask executor on a LocalCluster (127.0.0.1, two workers, one job each) with tiny YADE runs.

A parameter table and a short calibration give bitwise the same results as the local backend
(one OpenMP thread per job: the runs are deterministic), and killing a worker in the middle of a
run still completes every job exactly once. Each job's YADE process runs under cpuslot when it is
installed (YADE_LAB_JOB_PREFIX), so at most two YADE runs at a time, both in the machine's slots.
Specimens: 100-150 spheres, drained, 2-4 % axial strain (about 1-2 s of CPU per run).
"""
import json
import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
import yaml

from yade_lab.batch_table import specs_from_table
from yade_lab.executors import DaskExecutor, use
from yade_lab.results import read_run
from yade_lab.runner import run_batch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CPUSLOT = "/usr/local/bin/cpuslot"
pytestmark = pytest.mark.yade
TINY = {"n_particles": 100, "records": 10, "axial_strain_max": 0.02, "drainage": "drained"}


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    distributed = pytest.importorskip("distributed")
    old = {k: os.environ.get(k) for k in ("YADE_LAB_JOB_PREFIX", "YADE_LAB_CACHE")}
    if os.path.exists(CPUSLOT):
        os.environ["YADE_LAB_JOB_PREFIX"] = CPUSLOT
    os.environ["YADE_LAB_CACHE"] = str(tmp_path_factory.mktemp("worker-cache"))
    import dask
    # a quieter event loop: Dask's defaults (10 ms profiler, 20 ms tick) cost 6 % of a core for a
    # scheduler and two idle workers, 2 % with these, while jobs wait for a CPU slot
    quiet = dask.config.set({"distributed.worker.profile.enabled": False, "distributed.admin.tick.interval": "1s",
                             "distributed.admin.system-monitor.interval": "5s"})
    cl = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address="127.0.0.1:0")
    client = distributed.Client(cl)
    try:
        yield cl, client
    finally:
        client.close()
        cl.close()
        quiet.__exit__(None, None, None)
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def same_runs(a_dir, b_dir, records):
    """Bitwise the same series, summary and checks in both directories, and the same CSV."""
    for rec in records:
        name = os.path.basename(rec["path"])
        a, b = read_run(os.path.join(a_dir, name)), read_run(os.path.join(b_dir, name))
        assert a.run_id == b.run_id and sorted(a.series) == sorted(b.series)
        for k in a.series:
            assert np.array_equal(a.series[k], b.series[k]), (name, k)
        assert a.summary == b.summary and a.checks == b.checks
    for csv in {f for f in os.listdir(a_dir) if f.endswith(".csv")}:
        assert open(os.path.join(a_dir, csv)).read() == open(os.path.join(b_dir, csv)).read()


def test_table_on_dask_matches_local(cluster, tmp_path):
    """bin/yade-lab batch TABLE --executor dask --scheduler tcp://127.0.0.1:PORT against the local runner."""
    cl, client = cluster
    # the workers import Debian's numpy (YADE's), not another one
    assert all(f.startswith("/usr/lib/python3/") for f in client.run(lambda: __import__("numpy").__file__).values())
    table = tmp_path / "t.table"
    table.write_text("experiment confining_kpa preconsolidation_kpa seed n_particles records axial_strain_max drainage\n"
                     "clay-triaxial 100 100 1 100 10 0.02 drained\n"
                     "clay-triaxial 50  100 1 = = = =\n"
                     "clay-triaxial 100 100 2 = = = =\n")
    specs = specs_from_table(str(table))
    local = tmp_path / "local"
    env_prefix = [CPUSLOT] if os.path.exists(CPUSLOT) else []
    from yade_lab.executors import LocalExecutor
    recs = run_batch(specs, str(local), cache_dir=str(tmp_path / "cache"), log=None,
                     executor=LocalExecutor(jobs=2, job_prefix=env_prefix))
    assert all(r["status"] == "completed" for r in recs)
    dask_out = tmp_path / "dask"
    r = subprocess.run([os.path.join(ROOT, "bin", "yade-lab"), "batch", str(table), "--out", str(dask_out),
                        "--executor", "dask", "--scheduler", cl.scheduler_address], capture_output=True, text=True,
                       cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    batch = json.loads((dask_out / "batch.json").read_text())
    assert batch["executor"]["executor"] == "dask" and batch["executor"]["workers"] == 2
    assert [x["status"] for x in batch["runs"]] == ["completed"] * 3
    assert sorted(f for f in os.listdir(dask_out) if f.endswith(".h5")) == \
        sorted(os.path.basename(x["path"]) for x in recs)
    same_runs(str(local), str(dask_out), recs)
    summary = json.loads((dask_out / "summary.json").read_text())
    assert len(summary["runs"]) == 3 and not summary["failed"]
    # run again on Dask: everything is found complete by identity, nothing is submitted
    log = []
    again = run_batch(specs, str(dask_out), log=log.append, executor=DaskExecutor(client=client))
    assert all(x.get("reused") for x in again) and not [m for m in log if "submitted" in m]


def test_calibration_on_dask_matches_local(cluster, tmp_path):
    """A three-point calibration of the bond strength: the same points, objectives and answer on both."""
    from yade_lab.calibration.calibrate import calibrate
    from yade_lab.calibration.case import load_case
    from yade_lab.experiments import get_experiment
    from yade_lab.lab import build_specs
    from yade_lab.measured import write_curve
    cl, client = cluster
    raw = yaml.safe_load(open(os.path.join(ROOT, "materials", "clay-seed000-table1.yaml")))
    raw.update(bond_strength=2.5e5)
    (tmp_path / "truth.yaml").write_text(yaml.safe_dump(raw))
    raw.update(bond_strength=8.0e4)
    (tmp_path / "start.yaml").write_text(yaml.safe_dump(raw))
    sets = dict(TINY, confining_kpa=100.0, preconsolidation_kpa=100.0)
    spec = build_specs("clay-triaxial", str(tmp_path / "truth.yaml"), sets=sets, seed=1, series=[{}])[0]
    ex = DaskExecutor(client=client, transfer="shared")
    rec = run_batch([spec], str(tmp_path / "truth"), cache_dir=str(tmp_path / "cache"), log=None, executor=ex)[0]
    assert rec["status"] == "completed", rec
    write_curve(tmp_path / "measured.csv", get_experiment("clay-triaxial").to_curve(read_run(rec["path"])))
    case = {"experiment": "clay-triaxial", "material": "start.yaml", "measured": ["measured.csv"], "seed": 1,
            "parameters": {"bond_strength": {"bounds": [5.0e4, 6.0e5], "scale": "log"}}, "budget": 3, "seeds": [],
            "sets": {k: v for k, v in TINY.items() if k != "drainage"}, "initial_points": 3}
    (tmp_path / "case.yaml").write_text(yaml.safe_dump(case))
    results = {}
    for name in ("local", "dask"):
        with use(ex if name == "dask" else None):
            results[name] = calibrate(load_case(tmp_path / "case.yaml"), str(tmp_path / name),
                                      store=str(tmp_path / f"store-{name}"), log=lambda *_: None)
    a, b = results["local"], results["dask"]
    assert a["evaluations"]["runs_simulated"] == b["evaluations"]["runs_simulated"] == 3
    assert a["parameters"]["bond_strength"]["calibrated"] == b["parameters"]["bond_strength"]["calibrated"]
    assert a["objective"] == b["objective"]
    # every evaluated point with its objective, in the same order
    assert (tmp_path / "local" / "points.csv").read_text() == (tmp_path / "dask" / "points.csv").read_text()
    # shared transfer: the workers landed the files in the store themselves; no staging left over
    assert not os.listdir(tmp_path / "store-dask" / ".staging")
    assert len([f for f in os.listdir(tmp_path / "store-dask") if f.endswith(".h5")]) == 3


def _job_processes(marker):
    """PIDs of processes whose command line contains ``marker`` (the jobs of one spec)."""
    out = []
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                with open(f"/proc/{p}/cmdline", "rb") as fh:
                    if marker.encode() in fh.read():
                        out.append(int(p))
            except OSError:
                pass
    return out


def _state(pid):
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "X"


def test_killed_worker_job_is_retried_and_lands_once(cluster, tmp_path):
    cl, client = cluster
    from yade_lab.lab import build_specs
    specs = build_specs("clay-triaxial", sets=dict(TINY, n_particles=150, axial_strain_max=0.03, records=12), seed=5)
    ex = DaskExecutor(client=client)
    out = tmp_path / "out"
    box = {}
    th = threading.Thread(target=lambda: box.update(recs=run_batch(specs, str(out), cache_dir=None, log=None,
                                                                    executor=ex)))
    th.start()
    pids = client.run(os.getpid)
    victim = None
    t0 = time.time()
    while victim is None and time.time() - t0 < 300:
        for addr, keys in client.processing().items():
            running = [k for k in keys if k.startswith("yade-lab-run-")]
            if running and addr in pids:
                run_id = running[0].split("-")[3]
                if _job_processes(f"yade-lab-job-{run_id}"):  # its job process has started (cpuslot, then YADE)
                    victim = (addr, pids[addr], run_id)
                    break
        time.sleep(0.1)
    assert victim, "no run task was seen on a worker"
    jobs = _job_processes(f"yade-lab-job-{victim[2]}.")
    os.kill(victim[1], signal.SIGKILL)
    # the killed attempt's job (and its YADE process) dies with its worker: no orphan keeps running
    t_kill = time.time()
    while [p for p in jobs if os.path.exists(f"/proc/{p}") and _state(p) != "Z"] and time.time() - t_kill < 5:
        time.sleep(0.05)
    orphans = [p for p in jobs if os.path.exists(f"/proc/{p}") and _state(p) != "Z"]
    th.join(600)
    assert not th.is_alive()
    recs = box["recs"]
    assert [r["status"] for r in recs] == ["completed"] * 3, recs
    killed = [r for r in recs if r["run_id"] == victim[2]][0]
    assert killed["worker_pid"] != victim[1]  # the last attempt ran on another (or a restarted) worker
    assert len([f for f in os.listdir(out) if f.endswith(".h5")]) == 3
    for r in recs:
        assert read_run(r["path"]).run_id == r["run_id"]
    assert not [f for f in os.listdir(out) if f.endswith(".land")]
    assert jobs and not orphans, (jobs, orphans)
