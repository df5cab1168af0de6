"""Run specs: one in this process, or a batch in parallel worker processes.

A run writes ``<out>/<label>-<run_id>.h5`` (status, spec, series, checks, provenance) and the
contract CSV ``<out>/<label>.csv``. A batch runs each spec in its own process
(``python -m yade_lab.worker``) on an executor (``yade_lab.executors``: local processes, ``jobs``
at a time with one OpenMP thread each, by default; or a Dask cluster), isolates failures
(one job failing or being killed does not stop the others), and skips specs whose completed result
already exists, so running the same batch again runs only what is missing or failed.
"""
from __future__ import annotations

import inspect
import json
import os
import sys
import time
import traceback

from . import lab_version
from .cards import validate_card
from .errors import LabError, LabInputError, RunFailed
from .experiments import get_experiment
from .fileio import atomic_write_json
from .results import RunResult, read_run, write_run
from .spec import RunSpec

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PYTHON = "/usr/bin/python3"


def default_cache_dir() -> str:
    return os.environ.get("YADE_LAB_CACHE", os.path.join(REPO_ROOT, "results", ".cache"))


def label_of(spec: RunSpec) -> str:
    return get_experiment(spec.experiment).label(spec.params)


def find_completed(out_dir, spec: RunSpec):
    """Path of a completed result of ``spec`` in ``out_dir``, or None (identity read from the file)."""
    path = os.path.join(out_dir, f"{label_of(spec)}-{spec.run_id}.h5")
    if not os.path.exists(path):
        return None
    try:
        res = read_run(path)
    except LabInputError:
        return None
    return path if res.spec.run_id == spec.run_id else None


def run_spec(spec: RunSpec, out_dir: str, cache_dir: str | None = None, log=None) -> RunResult:
    """Run one spec in this process; always leaves a result file whose status says how it ended."""
    from .engine import load_yade, yade_version
    exp = get_experiment(spec.experiment)
    card = validate_card(spec.material, source=f"<spec {spec.run_id} material>")
    label = label_of(spec)
    path = os.path.join(out_dir, f"{label}-{spec.run_id}.h5")
    os.makedirs(out_dir, exist_ok=True)
    load_yade()
    prov = {"lab_version": lab_version(), "yade_version": yade_version(), "python": sys.version.split()[0],
            "omp_threads": int(os.environ.get("OMP_NUM_THREADS", "1")), "host": os.uname().nodename,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    t0 = time.perf_counter()
    try:
        kw = {}
        if "checkpoint_dir" in inspect.signature(exp.simulate).parameters:
            # a killed run resumes from here when the same spec runs again into the same directory
            kw["checkpoint_dir"] = os.path.join(out_dir, ".checkpoints", spec.run_id)
        if "out_dir" in inspect.signature(exp.simulate).parameters:
            kw["out_dir"] = out_dir  # side files of a run (sand-shear: micromechanics snapshots)
        out = exp.simulate(card, spec.params, spec.seed, cache_dir=cache_dir or default_cache_dir(), log=log, **kw)
    except RunFailed as exc:
        prov.update(wall_time_s=time.perf_counter() - t0, failure_cause=exc.cause, failure_message=str(exc))
        res = RunResult(spec=spec, status="failed", provenance=prov)
        write_run(path, res)
        raise
    except KeyboardInterrupt:
        prov.update(wall_time_s=time.perf_counter() - t0, failure_cause="interrupted")
        write_run(path, RunResult(spec=spec, status="interrupted", provenance=prov))
        raise
    prov["wall_time_s"] = time.perf_counter() - t0
    prov["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    prov.update(out["info"])
    res = RunResult(spec=spec, status="completed", series=out["series"], units=out["units"],
                    checks=out["checks"], provenance=prov)
    res.summary = exp.run_summary(res)
    res.summary["checks_ok"] = all(c.get("ok", True) is not False for c in res.checks.values())
    write_run(path, res)
    from .measured import write_curve
    write_curve(os.path.join(out_dir, f"{label}.csv"), exp.to_curve(res))
    return res


RESUME_MODES = ("auto", "resume", "fresh")


def resume_state(out_dir, specs) -> dict:
    """What ``out_dir`` holds of each spec: {run_id: 'completed' | 'checkpoint <stage>' | 'failed' |
    'interrupted' | 'running' | None} (None: nothing of it there)."""
    out = {}
    for spec in specs:
        if find_completed(out_dir, spec):
            out[spec.run_id] = "completed"
            continue
        meta = os.path.join(out_dir, ".checkpoints", spec.run_id, "checkpoint.json")
        try:
            with open(meta) as fh:
                out[spec.run_id] = "checkpoint " + str(json.load(fh).get("stage"))
            continue
        except (OSError, ValueError):
            pass
        path = os.path.join(out_dir, f"{label_of(spec)}-{spec.run_id}.h5")
        try:
            out[spec.run_id] = read_run(path, require_completed=False).status
        except LabInputError:
            out[spec.run_id] = None
    return out


def apply_resume_mode(specs, out_dir, mode="auto", log=print) -> dict:
    """Prepare ``out_dir`` for a batch by resume mode (README, 'Resuming'); returns resume_state before.

    - ``auto`` (default, no flag): completed runs are kept, runs with a checkpoint continue from it, the
      rest run from the start;
    - ``resume`` (``--resume``): the same, but ``out_dir`` must hold an earlier run of at least one of the
      specs (else LabInputError: a mistyped OUT would silently start everything again);
    - ``fresh`` (``--no-resume``): checkpoints of the specs are deleted, so incomplete runs start again from
      their (cached) specimen; completed runs are kept.
    """
    import shutil
    if mode not in RESUME_MODES:
        raise LabInputError("<command line>", "resume", f"must be one of {', '.join(RESUME_MODES)}, got {mode!r}")
    before = resume_state(out_dir, specs) if os.path.isdir(out_dir) else {s.run_id: None for s in specs}
    if mode == "resume" and not any(before.values()):
        raise LabInputError(out_dir, "--resume", "holds no earlier run of these specs to resume (drop --resume to "
                                                 "start them)")
    if mode == "fresh":
        for spec in specs:
            shutil.rmtree(os.path.join(out_dir, ".checkpoints", spec.run_id), ignore_errors=True)
    if log and mode == "resume":
        for spec in specs:
            log(f"[resume] {label_of(spec)} ({spec.run_id}): {before[spec.run_id] or 'not started'}")
    return before


def run_batch(specs: list, out_dir: str, jobs: int | None = None, cache_dir: str | None = None,
              prepare_first: bool = True, log=print, timeout_s: float | None = None, resume: str = "auto",
              executor=None) -> list[dict]:
    """Run specs on ``executor`` (default: the one set by ``executors.use``, else local worker
    processes, ``jobs`` at a time); returns one record per spec (status, path, cause).
    ``resume``: see ``apply_resume_mode`` (default 'auto': keep completed runs, continue checkpointed ones)."""
    from .executors import LocalExecutor, active
    executor = executor or active() or LocalExecutor(jobs=jobs)
    jobs = jobs or int(os.environ.get("YADE_LAB_JOBS", os.cpu_count() or 1))
    cache_dir = cache_dir or default_cache_dir()
    apply_resume_mode(specs, out_dir, resume, log=log)
    os.makedirs(out_dir, exist_ok=True)
    records = []
    todo, queued = [], set()
    for spec in specs:
        done = find_completed(out_dir, spec)
        if done:
            records.append({"run_id": spec.run_id, "label": label_of(spec), "status": "completed", "path": done,
                            "reused": True})
        elif spec.run_id not in queued:  # the same spec twice runs once (two attempts never share files)
            queued.add(spec.run_id)
            todo.append(spec)
    order = getattr(get_experiment(todo[0].experiment), "run_order", None) if todo else None
    if order is not None and len({s.experiment for s in todo}) == 1:
        todo = list(order(todo))  # an experiment may order its runs (e.g. so that they find shared stages cached)
    if prepare_first and todo:
        # every spec sharing a specimen finds it in the cache: prepare each distinct one once, in parallel
        seen = {}
        for spec in todo:
            seen.setdefault(_prep_identity(spec), spec)
        executor.run_jobs(list(seen.values()), out_dir, cache_dir, log=log, prepare_only=True, timeout_s=timeout_s,
                          jobs=jobs)
    ran = executor.run_jobs(todo, out_dir, cache_dir, log=log, prepare_only=False, timeout_s=timeout_s, jobs=jobs)
    by_id = {r["run_id"]: r for r in ran}
    # one record per given spec, in the given order
    reused = {r["run_id"]: r for r in records}
    records = [reused.get(s.run_id) or by_id[s.run_id] for s in specs]
    atomic_write_json(os.path.join(out_dir, "batch.json"), {"runs": records, "executor": executor.describe(),
                                                            "failed": [r for r in records if r["status"] != "completed"]})
    return records


def _prep_identity(spec):
    exp = get_experiment(spec.experiment)
    keys = getattr(exp, "PREPARATION_KEYS", None)
    p = spec.params if keys is None else {k: spec.params[k] for k in keys}
    return json.dumps({"e": spec.experiment, "m": spec.material, "p": p, "s": spec.seed}, sort_keys=True,
                      default=list)


def _run_workers(specs, out_dir, jobs, cache_dir, log, prepare_only, timeout_s):
    """Local worker processes (kept for callers of the old name; see executors.LocalExecutor)."""
    from .executors import LocalExecutor
    return LocalExecutor(jobs=jobs).run_jobs(specs, out_dir, cache_dir, log=log, prepare_only=prepare_only,
                                             timeout_s=timeout_s)


def _failure_cause(out_dir, spec, rc, log_file):
    path = os.path.join(out_dir, f"{label_of(spec)}-{spec.run_id}.h5")
    try:
        res = read_run(path, require_completed=False)
        if res.provenance.get("failure_message"):
            return res.provenance["failure_message"]
    except LabInputError:
        pass
    if rc < 0:
        return f"killed by signal {-rc}"
    try:
        with open(log_file) as fh:
            lines = [ln.strip() for ln in fh if ln.strip()]
        return lines[-1] if lines else f"exit code {rc}"
    except OSError:
        return f"exit code {rc}"
