"""Executors without YADE: landing results exactly once, option checks (docs/dask.md)."""
import multiprocessing
import os
import subprocess

import numpy as np
import pytest

from yade_lab.executors import DaskExecutor, LocalExecutor, active, land_files, use
from yade_lab.results import RunResult, read_run, write_run
from yade_lab.spec import RunSpec

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SPEC = RunSpec(experiment="clay-triaxial", material={"friction": 0.3}, params={"confining_kpa": 100.0}, seed=3)


def _result(status, attempt, n=2000):
    rng = np.random.default_rng(attempt)
    return RunResult(spec=SPEC, status=status, series={"q": rng.random(n), "p": rng.random(n)},
                     units={"q": "Pa", "p": "Pa"}, provenance={"attempt": attempt})


def _attempt(args):
    """One attempt in its own process: write the run file in a private staging dir, then land it."""
    out, stage, attempt, barrier = args
    os.makedirs(stage, exist_ok=True)
    h5 = f"run-{SPEC.run_id}.h5"
    write_run(os.path.join(stage, h5), _result("completed", attempt))
    with open(os.path.join(stage, "run.csv"), "w") as fh:
        fh.write(f"attempt {attempt}\n")
    barrier.wait()
    return attempt, land_files(out, SPEC.run_id, h5, {h5: os.path.join(stage, h5),
                                                       "run.csv": os.path.join(stage, "run.csv")})


def test_concurrent_attempts_land_one_whole_file(tmp_path):
    """Eight attempts of the same spec land at the same moment: one lands, seven keep it, no half file."""
    out = str(tmp_path / "out")
    n = 8
    ctx = multiprocessing.get_context("fork")
    with ctx.Manager() as mgr:
        barrier = mgr.Barrier(n)
        with ctx.Pool(n) as pool:
            got = pool.map(_attempt, [(out, str(tmp_path / f"stage{i}"), i, barrier) for i in range(n)])
    landed = [a for a, how in got if how == "landed"]
    assert len(landed) == 1 and sorted(how for _, how in got).count("kept") == n - 1
    res = read_run(os.path.join(out, f"run-{SPEC.run_id}.h5"))
    assert res.status == "completed" and res.provenance["attempt"] == landed[0]
    assert np.array_equal(res["q"], _result("completed", landed[0])["q"])
    # the CSV beside it is the landed attempt's, and no temporary file is left behind
    assert open(os.path.join(out, "run.csv")).read() == f"attempt {landed[0]}\n"
    assert sorted(os.listdir(out)) == sorted([".land.lock", "run.csv", f"run-{SPEC.run_id}.h5"])


def test_completed_replaces_failed_never_the_reverse(tmp_path):
    out = tmp_path / "out"
    h5 = f"run-{SPEC.run_id}.h5"
    failed = tmp_path / "failed.h5"
    write_run(failed, RunResult(spec=SPEC, status="failed", provenance={"attempt": 1}))
    done = tmp_path / "done.h5"
    write_run(done, _result("completed", 2))
    assert land_files(str(out), SPEC.run_id, h5, {h5: str(failed)}) == "landed"
    assert read_run(out / h5, require_completed=False).status == "failed"
    # bytes (what a Dask worker sends back) land the same way
    assert land_files(str(out), SPEC.run_id, h5, {h5: done.read_bytes()}) == "landed"
    assert read_run(out / h5).provenance["attempt"] == 2
    assert land_files(str(out), SPEC.run_id, h5, {h5: failed.read_bytes()}) == "kept"
    assert read_run(out / h5).status == "completed"


def test_dask_executor_needs_a_scheduler(tmp_path):
    from yade_lab.errors import LabInputError
    with pytest.raises(LabInputError, match="--scheduler"):
        DaskExecutor()
    with pytest.raises(LabInputError, match="does not exist"):
        DaskExecutor(scheduler_file=str(tmp_path / "nope.json"))
    with pytest.raises(LabInputError, match="bytes or shared"):
        DaskExecutor(scheduler="tcp://127.0.0.1:1", transfer="ftp")


@pytest.mark.parametrize("args, message", [
    (["--executor", "dask"], "give --scheduler tcp://HOST:PORT or --scheduler-file PATH"),
    (["--scheduler", "tcp://127.0.0.1:8786"], "a scheduler needs --executor dask"),
    (["--executor", "dask", "--scheduler-file", "/nonexistent/s.json"], "scheduler file does not exist"),
    (["--threads-per-job", "0"], "must be >= 1"),
])
def test_cli_executor_options_fail_before_anything_runs(tmp_path, args, message):
    out = tmp_path / "o"
    r = subprocess.run([os.path.join(ROOT, "bin", "yade-lab"), "run", "clay-triaxial", "--out", str(out), "--quick",
                        *args], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr
    assert not out.exists()


def test_use_sets_the_executor_of_a_block():
    assert active() is None
    ex = LocalExecutor(jobs=1, threads_per_job=2)
    with use(ex):
        assert active() is ex
        with use(None):
            assert active() is ex
    assert active() is None
