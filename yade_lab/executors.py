"""Where a batch's jobs run: one executor interface, a local process pool (default) and Dask.

A *job* is one RunSpec (card + params + seed) run by ``python -m yade_lab.worker`` in its own
process, so YADE's OpenMP threads are set per job (``threads_per_job``, OMP_NUM_THREADS) and a
crash of the simulation cannot take the scheduler down. Every executor returns one record per
spec (``status``, ``path``, ``cause``, ``log``, ``wall_time_s``, ...), and leaves the result file
``<out>/<label>-<run_id>.h5``, its contract CSV ``<out>/<label>.csv`` and the job's log
``<out>/<label>-<run_id>.log`` exactly where and as a local run leaves them.

* ``LocalExecutor(jobs)``: worker processes on this machine, ``jobs`` at a time. Opens no socket.
* ``DaskExecutor(scheduler=... | scheduler_file=... | client=...)``: each job is a Dask task
  (``_dask_job``) on a ``dask-worker``; the task runs the same worker command in a subprocess of
  the Dask worker, in a private staging directory, and the result comes back as bytes
  (``transfer='bytes'``: no shared file system needed, the client lands the files) or is landed
  by the worker itself into the output directory on shared storage (``transfer='shared'``). The
  Dask backend connects to a scheduler over TCP: it is opt-in (``--executor dask``), the lab's
  default never opens a socket. Jobs per worker: the worker's ``--nthreads`` (one task per
  thread), or a worker resource (``dask-worker --resources yade=K`` with ``resource='yade'``).

Exactly once in the final results: every attempt of a job runs in its own staging directory
(never in the output directory, never with another attempt's checkpoints), and lands its files
with ``land_files``: under an exclusive ``flock`` on ``<out>/.land.lock`` it keeps an already
landed completed result of the same run_id and otherwise moves its own in with ``os.replace``
(atomic on one file system). So a job retried after a lost worker, or run twice by a zombie
attempt, leaves one whole file, never two and never a half-written one. A lost worker's task is
rescheduled by the Dask scheduler on another worker; a task that still ends in an error
(``KilledWorker`` after repeated losses, a connection error) is resubmitted up to ``retries`` times.
"""
from __future__ import annotations

import contextlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import uuid

from .errors import LabInputError
from .fileio import atomic_write_json, atomic_write_text

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PYTHON = "/usr/bin/python3"


def job_prefix_from_env() -> list:
    """Command prefix of every job (e.g. ``/usr/local/bin/cpuslot``), from $YADE_LAB_JOB_PREFIX."""
    return shlex.split(os.environ.get("YADE_LAB_JOB_PREFIX", ""))


def worker_command(spec_file, out_dir, cache_dir, prepare_only=False, prefix=None) -> list:
    cmd = list(prefix or []) + [PYTHON, "-m", "yade_lab.worker", spec_file, out_dir]
    if cache_dir:
        cmd += ["--cache", cache_dir]
    if prepare_only:
        cmd.append("--prepare-only")
    return cmd


def job_env(threads_per_job: int, repo_root: str = REPO_ROOT) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=str(int(threads_per_job)), PYTHONPATH=repo_root)
    env["YADE_LAB_DIE_WITH_PARENT"] = "1"
    return env


def _load_prctl():
    try:
        import ctypes
        return ctypes.CDLL("libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):  # pragma: no cover (not Linux)
        return None


_PRCTL = _load_prctl()  # loaded before any fork: the child only calls it


def _die_with_parent():
    """preexec_fn: the job gets SIGKILL when the process that started it dies (Linux prctl)."""
    if _PRCTL is not None:
        _PRCTL(1, 9)  # PR_SET_PDEATHSIG, SIGKILL


def die_with_parent_if_asked():
    """In a job process: follow the parent's death if $YADE_LAB_DIE_WITH_PARENT is set."""
    if os.environ.get("YADE_LAB_DIE_WITH_PARENT") == "1":
        ppid = os.getppid()
        _die_with_parent()
        if os.getppid() != ppid:  # the parent died before prctl
            os._exit(137)


# ---------------------------------------------------------------------------------------------- landing

@contextlib.contextmanager
def _land_lock(out_dir):
    import fcntl
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, ".land.lock"), "a") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _completed_id(path):
    from .results import read_run
    try:
        res = read_run(path)
    except LabInputError:
        return None
    return res.run_id


def land_files(out_dir, run_id, h5_name, files: dict) -> str:
    """Move one attempt's files into ``out_dir`` exactly once; returns 'landed' or 'kept'.

    files: {name in out_dir: source path or bytes}; ``h5_name`` is the run file among them. If a
    completed result of ``run_id`` is already there, nothing is touched ('kept': another attempt
    of the same spec landed first). Otherwise every file is written to a temporary name in
    ``out_dir`` and renamed over the final name (os.replace), under an exclusive lock, so readers
    only ever see a whole file.
    """
    os.makedirs(out_dir, exist_ok=True)
    staged = {}
    try:
        for name, src in files.items():
            fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".land", dir=out_dir)
            with os.fdopen(fd, "wb") as fh:
                if isinstance(src, (bytes, bytearray)):
                    fh.write(src)
                else:
                    with open(src, "rb") as sf:
                        shutil.copyfileobj(sf, fh)
                fh.flush()
                os.fsync(fh.fileno())
            staged[name] = tmp
        with _land_lock(out_dir):
            final = os.path.join(out_dir, h5_name)
            if os.path.exists(final) and _completed_id(final) == run_id:
                return "kept"
            # the run file last: a reader that finds it completed finds the CSV beside it
            for name in sorted(staged, key=lambda n: n == h5_name):
                os.replace(staged[name], os.path.join(out_dir, name))
            staged.clear()
            return "landed"
    finally:
        for tmp in staged.values():
            with contextlib.suppress(FileNotFoundError):
                os.remove(tmp)


# ---------------------------------------------------------------------------------------------- executors

class Executor:
    """Runs jobs (RunSpecs) and returns one record per spec (see the module docstring)."""

    name = "base"

    def run_jobs(self, specs, out_dir, cache_dir, log=None, prepare_only=False, timeout_s=None) -> list:
        raise NotImplementedError

    def describe(self) -> dict:
        return {"executor": self.name}

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _record(spec, out_dir, rc, log_file, wall, prepare_only):
    from .runner import _failure_cause, find_completed, label_of
    rec = {"run_id": spec.run_id, "label": label_of(spec), "returncode": rc, "log": log_file, "wall_time_s": wall}
    if prepare_only:
        rec["status"] = "prepared" if rc == 0 else "failed"
    else:
        path = find_completed(out_dir, spec)
        rec["status"] = "completed" if (rc == 0 and path) else "failed"
        rec["path"] = path
    if rec["status"] == "failed":
        rec["cause"] = _failure_cause(out_dir, spec, rc, log_file)
    return rec


class LocalExecutor(Executor):
    """Worker processes on this machine, ``jobs`` at a time, ``threads_per_job`` OpenMP threads each."""

    name = "local"

    def __init__(self, jobs: int | None = None, threads_per_job: int = 1, job_prefix: list | None = None):
        self.jobs = jobs
        self.threads_per_job = max(1, int(threads_per_job or 1))
        self.job_prefix = job_prefix_from_env() if job_prefix is None else list(job_prefix)

    def describe(self):
        return {"executor": self.name, "jobs": self.jobs, "threads_per_job": self.threads_per_job}

    def run_jobs(self, specs, out_dir, cache_dir, log=None, prepare_only=False, timeout_s=None, jobs=None):
        from .runner import label_of
        jobs = jobs or self.jobs or int(os.environ.get("YADE_LAB_JOBS", os.cpu_count() or 1))
        pending = list(specs)
        running = []
        records = []
        env = job_env(self.threads_per_job)
        spec_dir = os.path.join(out_dir, ".specs")
        os.makedirs(spec_dir, exist_ok=True)
        while pending or running:
            while pending and len(running) < jobs:
                spec = pending.pop(0)
                spec_file = os.path.join(spec_dir, f"{spec.run_id}.json")
                atomic_write_json(spec_file, spec.to_dict())
                log_file = os.path.join(out_dir, f"{label_of(spec)}-{spec.run_id}{'.prepare' if prepare_only else ''}.log")
                cmd = worker_command(spec_file, out_dir, cache_dir, prepare_only, self.job_prefix)
                fh = open(log_file, "w")
                proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env, cwd=REPO_ROOT,
                                        preexec_fn=_die_with_parent)
                running.append((spec, proc, fh, log_file, time.time()))
                if log:
                    log(f"[batch] {'prepare' if prepare_only else 'run'} {label_of(spec)} ({spec.run_id}) started")
            time.sleep(0.2)
            still = []
            for spec, proc, fh, log_file, t0 in running:
                rc = proc.poll()
                if rc is None and timeout_s and time.time() - t0 > timeout_s:
                    proc.kill()
                    rc = proc.wait()
                if rc is None:
                    still.append((spec, proc, fh, log_file, t0))
                    continue
                fh.close()
                rec = _record(spec, out_dir, rc, log_file, time.time() - t0, prepare_only)
                records.append(rec)
                if log:
                    log(f"[batch] {rec['label']}: {rec['status']}" + (f" ({rec['cause']})" if "cause" in rec else ""))
            running = still
        return records


def _dask_job(spec_dict: dict, out_dir: str | None, cache_dir: str | None, prepare_only: bool,
              threads_per_job: int, timeout_s: float | None, job_prefix: list | None, attempt: str) -> dict:
    """One job on a Dask worker: run the spec in a subprocess, return its files (bytes) or land them.

    out_dir None: 'bytes' transfer, the files come back in the result; otherwise 'shared' transfer,
    the worker lands them into out_dir itself (a path every worker and the client see).
    """
    import socket
    from .runner import label_of
    from .spec import RunSpec
    spec = RunSpec.from_dict(spec_dict)
    label = label_of(spec)
    cache = cache_dir or os.environ.get("YADE_LAB_CACHE") or os.path.join(tempfile.gettempdir(), "yade-lab-cache")
    parent = out_dir if out_dir else None
    if parent:
        os.makedirs(os.path.join(parent, ".staging"), exist_ok=True)
        stage = tempfile.mkdtemp(prefix=f"{spec.run_id}.{attempt}.", dir=os.path.join(parent, ".staging"))
    else:
        stage = tempfile.mkdtemp(prefix=f"yade-lab-job-{spec.run_id}.")
    prefix = job_prefix if job_prefix is not None else job_prefix_from_env()
    t0 = time.time()
    try:
        spec_file = os.path.join(stage, "spec.json")
        atomic_write_json(spec_file, spec.to_dict())
        log_file = os.path.join(stage, "job.log")
        with open(log_file, "w") as fh:
            proc = subprocess.Popen(worker_command(spec_file, stage, cache, prepare_only, prefix), stdout=fh,
                                    stderr=subprocess.STDOUT, env=job_env(threads_per_job), cwd=REPO_ROOT,
                                    preexec_fn=_die_with_parent)
            try:
                rc = proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                rc = proc.wait()
        out = {"run_id": spec.run_id, "returncode": rc, "host": socket.gethostname(), "worker_pid": os.getpid(),
               "job_wall_time_s": time.time() - t0, "attempt": attempt, "files": {}}
        with open(log_file, "rb") as fh:
            log_bytes = fh.read()
        log_name = f"{label}-{spec.run_id}{'.prepare' if prepare_only else ''}.log"
        if prepare_only:
            files = {}
        else:
            files = {n: os.path.join(stage, n) for n in (f"{label}-{spec.run_id}.h5", f"{label}.csv")
                     if os.path.exists(os.path.join(stage, n))}
        if parent:
            h5 = f"{label}-{spec.run_id}.h5"
            out["landed"] = land_files(parent, spec.run_id, h5, files) if h5 in files else "nothing"
            atomic_write_text(os.path.join(parent, log_name), log_bytes.decode(errors="replace"))
        else:
            out["files"] = {n: open(p, "rb").read() for n, p in files.items()}
            out["log_bytes"] = log_bytes
        out["log_name"] = log_name
        return out
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _transient(exc) -> bool:
    """An error worth a resubmission: a lost worker or connection, a file-system hiccup; not a bug."""
    names = {c.__name__ for c in type(exc).__mro__}
    return bool(names & {"KilledWorker", "CommClosedError", "OSError", "TimeoutError", "CancelledError"}) \
        and not isinstance(exc, ImportError)


class DaskExecutor(Executor):
    """Jobs as Dask tasks on a distributed cluster (scheduler address, scheduler file or a Client)."""

    name = "dask"

    def __init__(self, scheduler: str | None = None, scheduler_file: str | None = None, client=None,
                 threads_per_job: int = 1, transfer: str = "bytes", retries: int = 2, resource: str | None = None,
                 job_prefix: list | None = None, worker_cache: str | None = None, connect_timeout_s: float = 30.0):
        if transfer not in ("bytes", "shared"):
            raise LabInputError("--transfer", "transfer", f"must be bytes or shared, got {transfer!r}")
        if client is None and not (scheduler or scheduler_file):
            raise LabInputError("--executor dask", "scheduler",
                                "give --scheduler tcp://HOST:PORT or --scheduler-file PATH")
        if scheduler and scheduler_file:
            raise LabInputError("--executor dask", "scheduler", "give --scheduler or --scheduler-file, not both")
        if scheduler_file and not os.path.exists(scheduler_file):
            raise LabInputError(scheduler_file, "<file>", "scheduler file does not exist")
        self.scheduler, self.scheduler_file, self._client = scheduler, scheduler_file, client
        self._own_client = client is None
        self.threads_per_job = max(1, int(threads_per_job or 1))
        self.transfer, self.retries, self.resource = transfer, int(retries), resource
        self.job_prefix = job_prefix
        self.worker_cache = worker_cache
        self.connect_timeout_s = connect_timeout_s
        self.resubmitted = 0

    @property
    def client(self):
        if self._client is None:
            try:
                from distributed import Client
            except ImportError:  # pragma: no cover
                from .errors import LabError
                raise LabError("the Dask executor needs Debian's python3-distributed (make setup)") from None
            try:
                if self.scheduler_file:
                    self._client = Client(scheduler_file=self.scheduler_file, timeout=self.connect_timeout_s)
                else:
                    self._client = Client(self.scheduler, timeout=self.connect_timeout_s)
            except (OSError, TimeoutError) as exc:
                from .errors import LabError
                raise LabError(f"cannot reach the Dask scheduler {self.scheduler or self.scheduler_file}: {exc}") \
                    from None
        return self._client

    def describe(self):
        d = {"executor": self.name, "scheduler": self.scheduler or self.scheduler_file,
             "threads_per_job": self.threads_per_job, "transfer": self.transfer, "retries": self.retries,
             "resubmitted": self.resubmitted}
        if self._client is not None:
            with contextlib.suppress(Exception):
                d["workers"] = len(self._client.scheduler_info()["workers"])
        return d

    def close(self):
        if self._client is not None and self._own_client:
            self._client.close()
            self._client = None

    def _submit(self, spec, out_dir, cache_dir, prepare_only, timeout_s):
        attempt = uuid.uuid4().hex[:8]
        shared = self.transfer == "shared"
        cache = cache_dir if shared and self.worker_cache is None else self.worker_cache
        # no Dask-level retries: an error inside the job is deterministic (a failed simulation is a
        # result); a lost worker is handled by the scheduler, and what still fails transiently is
        # resubmitted by run_jobs
        kw = {"key": f"yade-lab-{'prepare' if prepare_only else 'run'}-{spec.run_id}-{attempt}", "pure": False}
        if self.resource:
            kw["resources"] = {self.resource: 1}
        return self.client.submit(_dask_job, spec.to_dict(), os.path.abspath(out_dir) if shared else None, cache,
                                  prepare_only, self.threads_per_job, timeout_s, self.job_prefix, attempt, **kw)

    def run_jobs(self, specs, out_dir, cache_dir, log=None, prepare_only=False, timeout_s=None, jobs=None):
        from distributed import as_completed
        from .runner import label_of
        if not specs:
            return []
        os.makedirs(out_dir, exist_ok=True)
        what = "prepare" if prepare_only else "run"
        t_start, tries, futures = {}, {}, {}   # futures: key -> (future, spec), kept until read
        for spec in specs:
            fut = self._submit(spec, out_dir, cache_dir, prepare_only, timeout_s)
            futures[fut.key] = (fut, spec)
            t_start[spec.run_id] = time.time()
            tries[spec.run_id] = 0
            if log:
                log(f"[batch] {what} {label_of(spec)} ({spec.run_id}) submitted")
        records = []
        ac = as_completed([f for f, _ in futures.values()])
        for fut in ac:
            _, spec = futures.pop(fut.key)
            try:
                out = fut.result()
            except Exception as exc:  # noqa: BLE001 (KilledWorker, CommClosedError, an error in the task)
                if tries[spec.run_id] < self.retries and _transient(exc):
                    tries[spec.run_id] += 1
                    self.resubmitted += 1
                    if log:
                        log(f"[batch] {label_of(spec)}: {type(exc).__name__} ({exc}); resubmitted")
                    new = self._submit(spec, out_dir, cache_dir, prepare_only, timeout_s)
                    futures[new.key] = (new, spec)
                    ac.add(new)
                    continue
                hint = (" (the Dask workers cannot import the lab: start them with PYTHONPATH=<lab checkout>, "
                        "docs/dask.md)" if isinstance(exc, ImportError) else "")
                rec = {"run_id": spec.run_id, "label": label_of(spec), "returncode": None, "log": None,
                       "wall_time_s": time.time() - t_start[spec.run_id], "status": "failed",
                       "cause": f"dask: {type(exc).__name__}: {exc}{hint}", "attempts": tries[spec.run_id] + 1}
                if not prepare_only:
                    rec["path"] = None
                records.append(rec)
                if log:
                    log(f"[batch] {rec['label']}: failed ({rec['cause']})")
                continue
            log_file = os.path.join(out_dir, out["log_name"])
            if self.transfer == "bytes":
                h5 = f"{label_of(spec)}-{spec.run_id}.h5"
                if h5 in out["files"]:
                    out["landed"] = land_files(out_dir, spec.run_id, h5, out["files"])
                atomic_write_text(log_file, out["log_bytes"].decode(errors="replace"))
            rec = _record(spec, out_dir, out["returncode"], log_file, time.time() - t_start[spec.run_id],
                          prepare_only)
            rec.update(host=out["host"], worker_pid=out["worker_pid"], job_wall_time_s=out["job_wall_time_s"],
                       attempts=tries[spec.run_id] + 1)
            if out.get("landed"):
                rec["landed"] = out["landed"]
            records.append(rec)
            if log:
                log(f"[batch] {rec['label']}: {rec['status']} on {out['host']}"
                    + (f" ({rec['cause']})" if "cause" in rec else ""))
        return records


# ---------------------------------------------------------------------------------------------- selection

_ACTIVE: list = []


def active() -> Executor | None:
    """The executor set by ``use`` (innermost), or None: run_batch then uses a LocalExecutor."""
    return _ACTIVE[-1] if _ACTIVE else None


@contextlib.contextmanager
def use(executor: Executor | None):
    """Run every batch inside the block (sensitivity, calibration, diagnosis) on ``executor``."""
    if executor is None:
        yield None
        return
    _ACTIVE.append(executor)
    try:
        yield executor
    finally:
        _ACTIVE.remove(executor)


def add_arguments(parser):
    """The executor options of every command that runs simulations."""
    g = parser.add_argument_group("executor (docs/dask.md)")
    g.add_argument("--executor", choices=("local", "dask"), default="local",
                   help="local worker processes (default, no socket) or a Dask cluster")
    g.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://HOST:PORT")
    g.add_argument("--scheduler-file", default=None, help="Dask scheduler file (dask-scheduler --scheduler-file)")
    g.add_argument("--threads-per-job", type=int, default=1, help="OpenMP threads of each YADE job (default 1)")
    g.add_argument("--transfer", choices=("bytes", "shared"), default="bytes",
                   help="Dask: result files come back as bytes (default) or are written on shared storage")
    g.add_argument("--worker-resource", default=None,
                   help="Dask: each job takes one unit of this worker resource (dask-worker --resources NAME=K)")
    g.add_argument("--retries", type=int, default=2, help="Dask: resubmissions of a job whose task failed")


def from_arguments(a) -> Executor | None:
    """The executor of parsed command-line options (None: the default local one)."""
    if a.threads_per_job < 1:
        raise LabInputError("--threads-per-job", "threads-per-job", f"must be >= 1, got {a.threads_per_job}")
    if a.executor == "local":
        if a.scheduler or a.scheduler_file:
            raise LabInputError("--scheduler", "executor", "a scheduler needs --executor dask")
        return LocalExecutor(jobs=getattr(a, "jobs", None), threads_per_job=a.threads_per_job) \
            if a.threads_per_job != 1 else None
    if a.retries < 0:
        raise LabInputError("--retries", "retries", f"must be >= 0, got {a.retries}")
    return DaskExecutor(scheduler=a.scheduler, scheduler_file=a.scheduler_file, threads_per_job=a.threads_per_job,
                        transfer=a.transfer, retries=a.retries, resource=a.worker_resource)
