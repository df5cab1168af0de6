"""Fault injection (``make reliability``): how runs end when they are killed, blow up, starve or find
their files truncated, and whether any result is lost.

Faults, each on a tiny clay triaxial specimen (one thread per job):

- kill -9 during preparation, during consolidation/bonding, and during shear (detected from the
  cache and checkpoint files the run writes), then the same batch again: it must complete, resume
  from the last checkpoint, and give the curve of an uninterrupted run (compared bitwise and by the
  largest relative difference);
- an oversize time step (timestep_safety 5): refused before it runs (cause timestep_beyond_stable);
  and the same forced through (allow_unstable_timestep): the run must stop as numerical_instability;
- a starved servo (servo_step_budget 100): servo_not_converged;
- a completed result file truncated on disk: read as an error, and the batch runs it again;
- the rockfill direct shear (360-sphere box): kill -9 during deposition, during compression and during
  shear, each followed by the same batch again (resumed curve against an uninterrupted run, bitwise and
  by the largest relative difference of the shear stress), and an oversize time step (refused; forced).

Results lost = completed runs whose file the lab can no longer read after all faults (must be 0).
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

from .errors import LabInputError
from .fileio import atomic_write_json
from .lab import build_specs
from .results import read_run
from .runner import PYTHON, REPO_ROOT, find_completed, run_batch

TINY = {"n_particles": 200, "records": 40, "confining_kpa": 200.0, "checkpoint_every": 0.2}
#: the rockfill direct shear on a 360-sphere box (7 diameters across: its top-disk stress is held to 10 %)
TINY_RF = {"box_scale": 0.35, "n_particles": 360, "records": 30, "normal_stress_kpa": 75.0,
           "normal_stress_tolerance": 0.10, "checkpoint_every": 0.25}


class _Done(Exception):
    """Ends the fault list early (``--only``)."""


def _count_lost(work) -> int:
    """Result files under ``work`` (checkpoints aside) that no longer read as what they claim to be."""
    lost = 0
    for root, _, files in os.walk(work):
        for f in files:
            if f.endswith(".h5") and ".checkpoints" not in root:
                try:
                    r = read_run(os.path.join(root, f), require_completed=False)
                    if r.status == "completed":
                        read_run(os.path.join(root, f))
                except LabInputError:
                    lost += 1
    return lost


def _worker(spec, out, cache, log_path=None):
    spec_file = os.path.join(out, f"{spec.run_id}.spec.json")
    os.makedirs(out, exist_ok=True)
    atomic_write_json(spec_file, spec.to_dict())
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=REPO_ROOT, PYTHONUNBUFFERED="1")
    sink = open(log_path, "w") if log_path else subprocess.DEVNULL
    return subprocess.Popen([PYTHON, "-m", "yade_lab.worker", spec_file, out, "--cache", cache], env=env,
                            stdout=sink, stderr=subprocess.DEVNULL, cwd=REPO_ROOT)


def _log_has(path, text) -> bool:
    try:
        with open(path) as fh:
            return text in fh.read()
    except OSError:
        return False


def _kill_when(proc, predicate, timeout=300):
    t0 = time.time()
    while proc.poll() is None and time.time() - t0 < timeout:
        if predicate():
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.02)
    proc.wait()
    return False


def _stage(out, spec):
    path = os.path.join(out, ".checkpoints", spec.run_id, "checkpoint.json")
    try:
        with open(path) as fh:
            return json.load(fh)["stage"]
    except (OSError, ValueError, KeyError):
        return None


def _rockfill_faults(work, report, log):
    """Kills in every stage of the rockfill engine, resumed; oversize time step refused and forced."""
    spec = build_specs("rockfill-shear", sets=TINY_RF, seed=11, series=[{}])[0]
    ref_dir = os.path.join(work, "rf-reference")
    run_batch([spec], ref_dir, jobs=1, cache_dir=os.path.join(work, "rf-cache-ref"), log=None)
    ref = read_run(find_completed(ref_dir, spec))

    def deposited(cache):
        return os.path.isdir(cache) and any(f.endswith(".npz") for f in os.listdir(cache))

    kills = [("rockfill: kill during deposition",
              lambda out, cache: _log_has(out + ".log", "deposit: step") and not deposited(cache)),
             ("rockfill: kill during compression", lambda out, cache: deposited(cache) and _stage(out, spec) is None),
             ("rockfill: kill during shear", lambda out, cache: (_stage(out, spec) or "").startswith("shear"))]
    for i, (name, pred) in enumerate(kills):
        out, cache = os.path.join(work, f"rf-kill-{i}"), os.path.join(work, f"rf-cache-{i}")
        os.makedirs(cache, exist_ok=True)
        proc = _worker(spec, out, cache, log_path=out + ".log")
        killed = _kill_when(proc, lambda: pred(out, cache))
        stage = _stage(out, spec)
        rec = run_batch([spec], out, jobs=1, cache_dir=cache, log=None)[-1]
        entry = {"fault": name, "killed": killed, "checkpoint_at_kill": stage, "after_rerun": rec["status"]}
        if rec["status"] == "completed":
            res = read_run(rec["path"])
            t0, t1 = ref["shear_stress"], res["shear_stress"]
            entry["resumed_from_checkpoint"] = res.provenance.get("resumed_from_checkpoint", 0)
            entry["same_length"] = len(t0) == len(t1)
            entry["bitwise_equal"] = bool(len(t0) == len(t1) and np.array_equal(t0, t1))
            if len(t0) == len(t1):
                entry["max_relative_difference_shear_stress"] = float(np.max(np.abs(t0 - t1)) / np.max(np.abs(t0)))
        entry["ok"] = bool(rec["status"] == "completed" and entry.get("bitwise_equal"))
        report["faults"].append(entry)
        log(f"[reliability] {name}: killed={killed} (checkpoint {stage}), rerun {rec['status']}, resumed "
            f"{entry.get('resumed_from_checkpoint')}, bitwise={entry.get('bitwise_equal')}, max rel diff="
            f"{entry.get('max_relative_difference_shear_stress')}")
    for name, sets, cause in (
            ("rockfill: oversize time step (refused)", dict(TINY_RF, timestep_safety=5.0), "timestep_beyond_stable"),
            ("rockfill: oversize time step (forced)", dict(TINY_RF, timestep_safety=5.0, allow_unstable_timestep=True),
             "numerical_instability")):
        s = build_specs("rockfill-shear", sets=sets, seed=11, series=[{}])[0]
        out = os.path.join(work, f"rf-{len(report['faults'])}")
        rec = run_batch([s], out, jobs=1, cache_dir=os.path.join(work, f"rf-cache-{len(report['faults'])}"),
                        log=None, timeout_s=300)[-1]
        got = None
        try:
            got = read_run(os.path.join(out, f"shear-75kpa-{s.run_id}.h5"),
                           require_completed=False).provenance.get("failure_cause")
        except LabInputError:
            pass
        report["faults"].append({"fault": name, "status": rec["status"], "cause": got, "expected_cause": cause,
                                 "message": rec.get("cause"), "ok": rec["status"] == "failed" and got == cause})
        log(f"[reliability] {name}: {rec['status']}, cause {got} (expected {cause})")


def main(out_dir="results/reliability", log=print, only=None) -> int:
    work = tempfile.mkdtemp(prefix="reliability-")
    report = {"faults": [], "fuzz": None, "results_lost": None}
    try:
        if only in (None, "rockfill-shear"):
            _rockfill_faults(work, report, log)
        if only == "rockfill-shear":
            raise _Done
        spec = build_specs("clay-triaxial", sets=TINY, seed=11, series=[{}])[0]
        ref_dir = os.path.join(work, "reference")
        run_batch([spec], ref_dir, jobs=1, cache_dir=os.path.join(work, "cache-ref"), log=None)
        ref = read_run(find_completed(ref_dir, spec))
        kills = [("kill during preparation", lambda out, cache: bool(os.listdir(cache)) if os.path.isdir(cache) else False, False),
                 ("kill during consolidation/bonding", lambda out, cache: bool(os.listdir(cache)) and _stage(out, spec) is None
                  and os.path.exists(os.path.join(out, ".checkpoints")) is False, False),
                 ("kill during shear", lambda out, cache: (_stage(out, spec) or "").startswith("shear"), True)]
        for name, pred, expect_ckpt in kills:
            out, cache = os.path.join(work, name.replace(" ", "-").replace("/", "-")), os.path.join(work, f"cache-{len(report['faults'])}")
            os.makedirs(cache, exist_ok=True)
            proc = _worker(spec, out, cache)
            killed = _kill_when(proc, lambda: pred(out, cache))
            recs = run_batch([spec], out, jobs=1, cache_dir=cache, log=None)
            rec = recs[-1]
            entry = {"fault": name, "killed": killed, "after_rerun": rec["status"]}
            if rec["status"] == "completed":
                res = read_run(rec["path"])
                q0, q1 = ref["q"], res["q"]
                entry["resumed_from_checkpoint"] = res.provenance.get("resumed_from_checkpoint", 0)
                entry["same_length"] = len(q0) == len(q1)
                entry["bitwise_equal"] = bool(len(q0) == len(q1) and np.array_equal(q0, q1))
                if len(q0) == len(q1):
                    entry["max_relative_difference_q"] = float(np.max(np.abs(q0 - q1)) / np.max(np.abs(q0)))
            report["faults"].append(entry)
            log(f"[reliability] {name}: killed={killed}, rerun {rec['status']}, "
                f"bitwise={entry.get('bitwise_equal')}, max rel diff={entry.get('max_relative_difference_q')}")
        for name, sets, cause in (
                ("oversize time step (refused)", dict(TINY, timestep_safety=5.0), "timestep_beyond_stable"),
                ("oversize time step (forced)", dict(TINY, timestep_safety=5.0, allow_unstable_timestep=True),
                 "numerical_instability"),
                ("servo starved", dict(TINY, servo_step_budget=100), "servo_not_converged")):
            s = build_specs("clay-triaxial", sets=sets, seed=11, series=[{}])[0]
            out = os.path.join(work, name.split(" (")[0].replace(" ", "-") + str(len(report["faults"])))
            rec = run_batch([s], out, jobs=1, cache_dir=os.path.join(work, f"cache-{name[:5]}"), log=None)[-1]
            got = None
            try:
                got = read_run(os.path.join(out, f"undrained-ocr2-200kpa-{s.run_id}.h5"),
                               require_completed=False).provenance.get("failure_cause")
            except LabInputError:
                pass
            report["faults"].append({"fault": name, "status": rec["status"], "cause": got, "expected_cause": cause,
                                     "message": rec.get("cause"), "ok": rec["status"] == "failed" and got == cause})
            log(f"[reliability] {name}: {rec['status']}, cause {got} (expected {cause})")
        # truncated result on disk
        out = os.path.join(work, "truncated")
        shutil.copytree(ref_dir, out)
        path = find_completed(out, spec)
        data = open(path, "rb").read()
        with open(path, "wb") as fh:
            fh.write(data[: len(data) // 3])
        try:
            read_run(path)
            read_error = None
        except LabInputError as exc:
            read_error = exc.rule
        rec = run_batch([spec], out, jobs=1, cache_dir=os.path.join(work, "cache-ref"), log=None)[-1]
        report["faults"].append({"fault": "result file truncated", "read_error": read_error,
                                 "after_rerun": rec["status"], "ok": read_error is not None and rec["status"] == "completed"})
        log(f"[reliability] truncated file: read error '{read_error}', rerun {rec['status']}")
        # results lost: every completed run must still read
        lost = _count_lost(work)
        report["results_lost"] = lost
        log(f"[reliability] results lost: {lost}")
    except _Done:
        report["results_lost"] = _count_lost(work)
        log(f"[reliability] results lost: {report['results_lost']}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    os.makedirs(out_dir, exist_ok=True)
    atomic_write_json(os.path.join(out_dir, "reliability.json"), report)
    # fuzzing counts come from the fuzz tests
    r = subprocess.run([PYTHON, "-m", "pytest", "-q", "-s", os.path.join(REPO_ROOT, "tests", "test_fuzz_inputs.py")],
                       capture_output=True, text=True, cwd=REPO_ROOT)
    for line in r.stdout.splitlines():
        if line.startswith("fuzz ") or "fuzz " in line:
            log("[reliability] " + line[line.index("fuzz "):])
    ok = all(f.get("ok", f.get("after_rerun") == "completed") for f in report["faults"]) and report["results_lost"] == 0
    log(f"[reliability] {'all faults handled' if ok else 'SOME FAULTS NOT HANDLED'}; report {out_dir}/reliability.json")
    return 0 if ok and r.returncode == 0 else 1


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser(prog="yade_lab.reliability")
    ap.add_argument("--out", default="results/reliability")
    ap.add_argument("--only", choices=("rockfill-shear",), default=None,
                    help="only the faults of one experiment (default: all)")
    a = ap.parse_args()
    sys.exit(main(a.out, only=a.only))
