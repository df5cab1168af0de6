"""Headless regression: every experiment (and any registered subject) against ``results/baselines/``.

``make regression [FULL=1]`` and ``make regression-update REASON="..."`` (docs/regression.md).

* A *subject* is something whose headline answers are regressed: every experiment of the registry
  (``yade_lab.experiments.EXPERIMENTS``) joins automatically; calibration and diagnosis join through
  :func:`register_subject` or a module listed in :data:`SUBJECT_HOOK_MODULES` that defines
  ``regression_subjects() -> list[Subject]``.
* An experiment is compared through a small *description* (:data:`DESCRIPTIONS`, or the experiment
  module's own ``REGRESSION`` dict): headline numbers of its ``summary.json`` (series and per run) and
  its contract CSV curves sampled at fixed strains.
* Baselines: ``results/baselines/<tier>/<subject>.json``. ``regression-update`` runs the reference
  configuration at N seeds (:data:`SEEDS`); each quantity stores the reference seed's value
  (``baseline``), the seed mean and standard deviation, and ``tolerance = max(K_SIGMA * std,
  REL_FLOOR * |baseline|, ABS_FLOOR)``. A check re-runs the reference seed only: one thread per run is
  bitwise reproducible, so any difference is a real change, judged against the seed-to-seed spread.
* The engine smoke test (YADE's own ``yade --check`` scripts, or the quicker ``yade --test`` unit suite
  in the quick tier) runs first, with YADE imported as a library (no sockets), and is a row of the table.
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import time

from .fileio import atomic_write_json

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BASELINE_DIR = os.path.join(REPO_ROOT, "results", "baselines")
DEFAULT_OUT = os.path.join(REPO_ROOT, "results", "regression")
PYTHON = "/usr/bin/python3" if os.path.exists("/usr/bin/python3") else sys.executable
YADE_LIB_DIR = os.environ.get("YADE_LAB_YADE_LIB", "/usr/lib/x86_64-linux-gnu/yade-double")

TIERS = ("quick", "full")
#: seeds run by regression-update to measure the seed-to-seed spread (the reference seed first)
SEEDS = {"quick": 5, "full": 3}
REFERENCE_SEED = 1
#: tolerance = max(K_SIGMA * std over seeds, REL_FLOOR * |baseline|, ABS_FLOOR)
K_SIGMA = 3.0
REL_FLOOR = 1e-3
ABS_FLOOR = 1e-9
#: the engine smoke test of each tier: 'check' = YADE's check scripts (yade --check),
#: 'test' = YADE's unit suite (yade --test, yade.tests.testAll())
ENGINE_CHECK = {"quick": "test", "full": "check"}

PASS, DRIFT, MISSING, NEW, CRASH, NOBASE = "ok", "DRIFT", "MISSING", "new", "CRASH", "NO BASELINE"
FAILING = {DRIFT, MISSING, CRASH, NOBASE, "FAIL"}

# ----------------------------------------------------------------------------------------------
# per-experiment descriptions of what to compare

#: ``quick``/``full``: test parameters set on top of the tier's size (quick: the experiment's QUICK), and
#: optionally the tier's own ``series``/``runs``/``curves`` (replacing the shared ones) and ``conditions``
#: (the list of test-parameter dicts to run instead of the experiment's default series, e.g. a b sweep),
#: ``series``: dotted keys of summary['series'], ``runs``: keys of each run's summary (per label),
#: ``curves``: contract-CSV column ``x`` and columns ``y`` sampled (linear interpolation) at ``at``.
DESCRIPTIONS = {
    "clay-triaxial": {
        "quick": {"sets": {}},
        "full": {"sets": {}},
        "series": ["phi_peak_deg", "phi_cs_deg", "all_checks_ok"],
        "runs": ["q_max_kpa", "p_at_q_max_kpa", "axial_strain_at_q_max", "q_end_kpa", "p_end_kpa",
                 "bonds_broken_fraction", "checks_ok"],
        "curves": {"x": "axial_strain", "y": ["q_kpa", "p_kpa"], "at": [0.01, 0.03, 0.06, 0.10, 0.14]},
    },
    "rockfill-shear": {
        "quick": {"sets": {}},
        "full": {"sets": {}},
        "series": ["mohr_coulomb.c_kpa", "mohr_coulomb.phi_deg", "mohr_coulomb_through_origin_phi_deg",
                   "all_checks_ok"],
        "runs": ["shear_stress_at_5pct_kpa", "shear_stress_max_kpa", "shear_strain_at_max",
                 "shear_stress_end_kpa", "normal_displacement_end_mm", "checks_ok"],
        "curves": {"x": "shear_strain", "y": ["shear_stress_kpa", "normal_displacement_mm"],
                   "at": [0.005, 0.01, 0.02, 0.035, 0.049]},
    },
}


def description(experiment: str) -> dict:
    """What to compare for ``experiment``: its module's REGRESSION, else DESCRIPTIONS, else a generic one."""
    from .experiments import get_experiment
    mod = get_experiment(experiment)
    desc = getattr(mod, "REGRESSION", None) or DESCRIPTIONS.get(experiment)
    if desc is None:  # generic: every number of the summaries, every column at 5 points of the x range
        desc = {"series": "auto", "runs": "auto", "curves": {"x": "auto", "y": "auto", "at": "auto"}}
    return desc


def tier_description(desc: dict, tier: str) -> dict:
    """``desc`` with the keys ``series``, ``runs``, ``curves`` of its ``desc[tier]`` block (if given)
    replacing the shared ones: e.g. the reference tier's longer curves are sampled at other points."""
    out = dict(desc)
    over = desc.get(tier) or {}
    for k in ("series", "runs", "curves"):
        if k in over:
            out[k] = over[k]
    return out


# ----------------------------------------------------------------------------------------------
# subjects


class SubjectError(RuntimeError):
    """A subject could not produce its quantities (a crash: counts as a failure)."""


class Subject:
    """Something whose headline numbers are regressed. Subclasses define reference() and measure()."""

    name = "subject"
    kind = "subject"

    def reference(self, tier: str) -> dict:
        """JSON description of the reference configuration of ``tier``."""
        return {}

    def measure(self, tier: str, seed: int, workdir: str, log=print, baseline: dict | None = None) -> dict:
        """Quantities {name: number | bool | str | None} of one run at ``seed``; raise on a crash.

        ``baseline`` is the stored baseline file (if any), e.g. for points chosen at update time."""
        raise NotImplementedError

    def seeds(self, tier: str, n: int | None = None) -> list:
        n = n or SEEDS[tier]
        return [REFERENCE_SEED + i for i in range(n)]


class FunctionSubject(Subject):
    """A subject from a function ``fn(tier, seed, workdir, log) -> {quantity: value}`` (for hooks)."""

    def __init__(self, name, fn, reference=None, kind="custom", n_seeds=None):
        self.name, self.kind, self._fn, self._ref, self._n = name, kind, fn, reference or {}, n_seeds

    def reference(self, tier):
        return self._ref(tier) if callable(self._ref) else dict(self._ref)

    def measure(self, tier, seed, workdir, log=print, baseline=None):
        return self._fn(tier, seed, workdir, log)

    def seeds(self, tier, n=None):
        return super().seeds(tier, n or (self._n.get(tier) if isinstance(self._n, dict) else self._n))


def _dig(obj, dotted):
    for part in dotted.split("."):
        if not isinstance(obj, dict) or part not in obj:
            return None
        obj = obj[part]
    return obj


def _numeric_leaves(obj, prefix=""):
    out = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == "table" or str(k).startswith("paper"):
                continue
            out.update(_numeric_leaves(v, f"{prefix}{k}."))
    elif isinstance(obj, bool) or (isinstance(obj, (int, float)) and math.isfinite(obj)):
        out[prefix[:-1]] = obj
    return out


def _clean(v):
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return f if math.isfinite(f) else None


def sample_curve(x, y, at):
    """y at each x0 of ``at`` by linear interpolation; None where x0 lies outside the curve's x range."""
    pts = sorted((float(a), float(b)) for a, b in zip(x, y) if math.isfinite(a) and math.isfinite(b))
    out = []
    for x0 in at:
        val = None
        if pts and pts[0][0] - 1e-12 <= x0 <= pts[-1][0] + 1e-12:
            for (xa, ya), (xb, yb) in zip(pts, pts[1:] + pts[-1:]):
                if xa <= x0 <= xb:
                    val = ya if xb == xa else ya + (yb - ya) * (x0 - xa) / (xb - xa)
                    break
            if val is None:
                val = pts[-1][1]
        out.append(val)
    return out


def experiment_quantities(summary: dict, curves: dict, desc: dict, points: list | None = None) -> dict:
    """Quantities of one series from its summary dict and its curves {label: Curve}.

    Names: ``series.<key>``, ``<label>.<key>``, ``<label>.<column>@<x>=<x0>``."""
    q = {}
    ser = dict(summary.get("series") or {})
    ser["all_checks_ok"] = summary.get("all_checks_ok")
    keys = desc.get("series", [])
    if keys == "auto":
        for k, v in _numeric_leaves(ser).items():
            q[f"series.{k}"] = _clean(v)
    else:
        for k in keys:
            q[f"series.{k}"] = _clean(_dig(ser, k))
    for run in summary.get("runs", []):
        lab, rs = run["label"], run.get("summary", {})
        rkeys = desc.get("runs", [])
        if rkeys == "auto":
            rkeys = [k for k in _numeric_leaves(rs)]
        for k in rkeys:
            q[f"{lab}.{k}"] = _clean(_dig(rs, k))
    cdesc = desc.get("curves") or {}
    for lab, curve in sorted(curves.items()):
        cols = list(curve.columns)
        xname = cdesc.get("x", "auto")
        if xname == "auto":
            xname = cols[0]
        ynames = cdesc.get("y", "auto")
        if ynames == "auto":
            ynames = [c for c in cols if c != xname]
        at = cdesc.get("at", "auto")
        if at == "auto":
            at = points
            if not at:
                xmax = min(max(c.columns[xname]) for c in curves.values())
                at = [round(f * xmax, 6) for f in (0.1, 0.25, 0.5, 0.75, 0.95)]
        if xname not in curve.columns:
            raise SubjectError(f"{lab}: curve has no column {xname!r}")
        for yname in ynames:
            if yname not in curve.columns:
                q.update({f"{lab}.{yname}@{xname}={x0:g}": None for x0 in at})
                continue
            for x0, v in zip(at, sample_curve(curve.columns[xname], curve.columns[yname], at)):
                q[f"{lab}.{yname}@{xname}={x0:g}"] = _clean(v)
    return q


def curve_points(quantities: dict) -> list:
    """The x points used in curve quantity names (for descriptions with at='auto')."""
    pts = set()
    for name in quantities:
        m = re.search(r"@[^=]+=([-+0-9.eE]+)$", name)
        if m:
            pts.add(float(m.group(1)))
    return sorted(pts)


class ExperimentSubject(Subject):
    """One registered experiment: its series at the tier's reference size, compared via its description."""

    kind = "experiment"

    def __init__(self, experiment: str):
        self.name = experiment
        self.desc = description(experiment)

    def reference(self, tier):
        block = self.desc.get(tier) or {}
        sets = dict(block.get("sets") or {})
        desc = tier_description(self.desc, tier)
        ref = {"experiment": self.name, "quick": tier == "quick", "sets": sets}
        if block.get("conditions"):
            ref["conditions"] = [dict(c) for c in block["conditions"]]
        return {**ref, "card": "default",
                "reference_seed": REFERENCE_SEED, "compare": {k: desc.get(k) for k in ("series", "runs", "curves")},
                "threads_per_run": 1}

    def measure(self, tier, seed, workdir, log=print, baseline=None):
        from .lab import build_specs, run_series
        from .measured import read_curve
        ref = self.reference(tier)
        if os.path.isdir(workdir):
            shutil.rmtree(workdir)  # a fresh directory: no completed run or cached specimen is reused
        os.makedirs(workdir)
        old_cache = os.environ.get("YADE_LAB_CACHE")
        os.environ["YADE_LAB_CACHE"] = os.path.join(workdir, ".cache")
        try:
            specs = build_specs(self.name, sets=ref["sets"], quick=ref["quick"], seed=seed,
                                series=ref.get("conditions"))
            summary = run_series(specs, workdir, jobs=None, log=log)
        finally:
            if old_cache is None:
                os.environ.pop("YADE_LAB_CACHE", None)
            else:
                os.environ["YADE_LAB_CACHE"] = old_cache
        if summary.get("failed"):
            causes = "; ".join(f"{f.get('label')}: {f.get('cause')}" for f in summary["failed"])
            raise SubjectError(f"{len(summary['failed'])} of {len(specs)} run(s) failed: {causes}")
        curves = {r["label"]: read_curve(os.path.join(workdir, r["csv"])) for r in summary["runs"]}
        points = curve_points((baseline or {}).get("quantities", {})) or None
        return experiment_quantities(summary, curves, tier_description(self.desc, tier), points=points)


_REGISTERED: dict = {}
#: modules that may define ``regression_subjects() -> list[Subject]`` (calibration, diagnosis);
#: a missing module is skipped, a module that fails to import is reported as a crash
SUBJECT_HOOK_MODULES = ("yade_lab.calibration.regression", "yade_lab.diagnosis.regression")


def register_subject(subject: Subject) -> Subject:
    """Add a subject (e.g. a calibration's headline answer) to every regression run."""
    _REGISTERED[subject.name] = subject
    return subject


class _BrokenSubject(Subject):
    def __init__(self, name, error):
        self.name, self.kind, self.error = name, "hook", error

    def measure(self, *a, **k):
        raise SubjectError(self.error)


def all_subjects() -> list:
    """Every experiment of the registry, then registered subjects, then hook modules' subjects."""
    import importlib
    from .experiments import EXPERIMENTS
    subs = [ExperimentSubject(name) for name in EXPERIMENTS]
    for mod_name in SUBJECT_HOOK_MODULES:
        try:
            mod = importlib.import_module(mod_name)
        except ModuleNotFoundError as exc:
            if exc.name and mod_name.startswith(exc.name):
                continue
            subs.append(_BrokenSubject(mod_name, f"import failed: {exc}"))
            continue
        except Exception as exc:  # noqa: BLE001  (a broken hook is a failure, not a silent skip)
            subs.append(_BrokenSubject(mod_name, f"import failed: {type(exc).__name__}: {exc}"))
            continue
        fn = getattr(mod, "regression_subjects", None)
        if fn:
            try:
                subs.extend(fn())
            except Exception as exc:  # noqa: BLE001
                subs.append(_BrokenSubject(mod_name, f"regression_subjects() failed: {type(exc).__name__}: {exc}"))
    names = {s.name for s in subs}
    subs.extend(s for n, s in _REGISTERED.items() if n not in names)
    return subs


# ----------------------------------------------------------------------------------------------
# tolerances and comparison (pure functions: unit-tested without YADE)


def seed_statistics(values: list, baseline, k: float = K_SIGMA, rel_floor: float = REL_FLOOR,
                    abs_floor: float = ABS_FLOOR) -> dict:
    """Baseline entry from one quantity's values over seeds (values[0] is the reference seed's)."""
    if isinstance(baseline, (bool, str)) or baseline is None:
        return {"baseline": baseline, "values": list(values), "n": len(values), "tolerance": None,
                "rule": "exact match"}
    nums = [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)
            and math.isfinite(float(v))]
    n = len(nums)
    mean = sum(nums) / n if n else None
    std = math.sqrt(sum((v - mean) ** 2 for v in nums) / (n - 1)) if n > 1 else 0.0
    floor = max(rel_floor * abs(float(baseline)), abs_floor)
    tol = max(k * std, floor)
    return {"baseline": float(baseline), "mean": mean, "std": std, "n": n, "values": nums,
            "tolerance": tol, "rule": "k*std" if k * std >= floor else "floor"}


def compare_quantity(name: str, entry: dict | None, now) -> dict:
    """One table row: {quantity, baseline, now, tolerance, verdict, delta}."""
    row = {"quantity": name, "baseline": None, "now": now, "tolerance": None, "delta": None}
    if entry is None:
        row["verdict"] = NEW
        return row
    base, tol = entry.get("baseline"), entry.get("tolerance")
    row.update(baseline=base, tolerance=tol)
    if base is None and now is None:
        row["verdict"] = PASS
    elif base is None or now is None:
        row["verdict"] = MISSING if now is None else DRIFT
    elif isinstance(base, (bool, str)) or isinstance(now, (bool, str)) or tol is None:
        row["verdict"] = PASS if base == now else DRIFT
    else:
        delta = float(now) - float(base)
        row["delta"] = delta
        row["verdict"] = PASS if (math.isfinite(delta) and abs(delta) <= float(tol)) else DRIFT
    return row


def compare(baseline: dict, now: dict) -> list:
    """Rows for every quantity of the baseline file and of ``now`` (baseline order, then new ones)."""
    stored = baseline.get("quantities", {})
    rows = [compare_quantity(n, e, now.get(n)) if n in now else
            {"quantity": n, "baseline": e.get("baseline"), "now": None, "tolerance": e.get("tolerance"),
             "delta": None, "verdict": MISSING} for n, e in stored.items()]
    rows += [compare_quantity(n, None, v) for n, v in now.items() if n not in stored]
    return rows


def make_baseline(subject_name: str, tier: str, per_seed: list, seeds: list, reference: dict, meta: dict,
                  k: float = K_SIGMA, rel_floor: float = REL_FLOOR, abs_floor: float = ABS_FLOOR) -> dict:
    """Baseline file contents from the quantities of each seed (per_seed[0] = reference seed)."""
    names = list(per_seed[0])
    quantities = {}
    for name in names:
        values = [q.get(name) for q in per_seed]
        quantities[name] = seed_statistics(values, per_seed[0][name], k, rel_floor, abs_floor)
    return {"subject": subject_name, "tier": tier, **meta, "reference": reference,
            "tolerance_rule": {"k": k, "rel_floor": rel_floor, "abs_floor": abs_floor, "seeds": list(seeds),
                               "n_seeds": len(seeds), "reference_seed": seeds[0],
                               "how": (f"regression-update ran the reference configuration at seeds {seeds}; "
                                       f"baseline = value at seed {seeds[0]}; tolerance = max({k:g} * sample std "
                                       f"over the seeds, {rel_floor:g} * |baseline|, {abs_floor:g}); "
                                       "booleans and strings must match exactly")},
            "quantities": quantities}


def baseline_path(tier: str, name: str, root: str | None = None) -> str:
    return os.path.join(root or BASELINE_DIR, tier, f"{name}.json")


def load_baseline(tier, name, root=None):
    path = baseline_path(tier, name, root)
    if not os.path.exists(path):
        return None
    with open(path) as fh:
        return json.load(fh)


# ----------------------------------------------------------------------------------------------
# engine smoke test: YADE's own check scripts / unit suite, YADE imported as a library

_ENGINE_WORKER = r'''
import argparse, json, os, sys, time as _t
sys.path.insert(1, os.path.join(sys.argv[2], "py"))
os.environ.setdefault("OMP_NUM_THREADS", "1")
# yade.tests imports yade.mpy, which initialises Open MPI: a singleton would start an 'orted' daemon and
# listen on TCP ports. Isolated singleton + shared-memory transports only: no daemon, no socket.
os.environ.setdefault("OMPI_MCA_ess_singleton_isolated", "1")
os.environ.setdefault("OMPI_MCA_btl", "self,vader")
_t0 = _t.time()
import yade, yade.config, yade.wrapper, yade.log, yade.system, yade.runtime, yade.libVersions
if sys.argv[1] == "test":
    import yade.tests
    r = yade.tests.testAll()
    out = {"mode": "test", "ok": r.wasSuccessful(), "tests_run": r.testsRun,
           "failed": [str(t) for t, _ in r.failures] + [str(t) for t, _ in r.errors], "code": 0 if r.wasSuccessful() else 1}
else:
    # as /usr/bin/yade --check does: the check scripts run in __main__'s namespace (PyRunner looks there)
    import __main__
    from past.builtins import execfile
    g = __main__.__dict__
    opts = argparse.Namespace(threads=None, cores=None, checkall=(sys.argv[1] == "checkall"), check=True)
    yade.runtime.opts = opts
    exec("from yade import utils, pack, geom\nfrom yade.utils import *\nfrom yade.pack import *\nfrom math import *", g)
    g.update(opts=opts, features=list(yade.config.features), execfile=execfile,
             checksPath=os.path.join(sys.argv[2], "py", "yade", "tests", "checks"))
    try:
        execfile(g["checksPath"] + "/checkList.py", g)
        code = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    out = {"mode": sys.argv[1], "ok": code == 0, "code": code}
sys.stdout.flush()
print("\nYADE_LAB_ENGINE_RESULT " + json.dumps(out), flush=True)
'''


def _strip_ansi(text):
    return re.sub(r"\x1b\[[0-9;]*m", "", text)


def parse_check_log(text: str) -> dict:
    """Scripts run, failed and skipped from the output of YADE's checkList.py."""
    text = _strip_ansi(text)
    ran = re.findall(r"^running:\s+(\S+)", text, re.M)
    failed = re.findall(r"^\s*(\S+\.py)\s+failure, caught exception", text, re.M)
    skipped = re.findall(r"^Skipping (\S+?\.py)", text, re.M)
    return {"ran": ran, "failed": failed, "skipped": skipped, "passed": [s for s in ran if s not in failed]}


def run_engine_check(mode: str, workdir: str, log=print, timeout_s: float = 1800) -> dict:
    """Run YADE's check scripts (mode 'check'/'checkall') or unit suite ('test') in a subprocess.

    YADE is imported as a library by Debian's python3 (no prompt on port 9000, no XMLRPC on 21000), in a
    scratch directory (the checks write files into the working directory), one OpenMP thread, and Open MPI
    (initialised by yade.mpy) as an isolated singleton on shared-memory transports (no orted, no TCP)."""
    if os.path.isdir(workdir):
        shutil.rmtree(workdir)
    os.makedirs(workdir)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    t0 = time.perf_counter()
    cmd = [PYTHON, "-c", _ENGINE_WORKER, mode, YADE_LIB_DIR]
    try:
        proc = subprocess.run(cmd, cwd=workdir, env=env, capture_output=True, text=True, timeout=timeout_s)
        stdout, stderr, rc = proc.stdout, proc.stderr, proc.returncode
    except subprocess.TimeoutExpired as exc:
        stdout, stderr, rc = (exc.stdout or b"").decode() if isinstance(exc.stdout, bytes) else (exc.stdout or ""), \
            "timeout", -9
    wall = time.perf_counter() - t0
    with open(os.path.join(workdir, "engine.log"), "w") as fh:
        fh.write(stdout + "\n--- stderr ---\n" + (stderr or ""))
    m = re.search(r"^YADE_LAB_ENGINE_RESULT (\{.*\})$", stdout, re.M)
    res = json.loads(m.group(1)) if m else {"mode": mode, "ok": False, "code": rc,
                                              "error": (_strip_ansi(stderr or "").strip().splitlines() or
                                                        [f"exit code {rc}"])[-1]}
    if mode != "test":
        res.update(parse_check_log(stdout))
    res["wall_time_s"] = wall
    res["command"] = {"test": "yade --test", "check": "yade --check", "checkall": "yade --checkall"}[mode] + \
        " (YADE imported as a library by /usr/bin/python3)"
    return res


def engine_rows(res: dict, baseline: dict | None) -> list:
    """Table rows of the engine smoke test; a script/test that passed at baseline time and fails now fails."""
    name = res["command"].split(" (")[0]
    if res["mode"] == "test":
        now = f"{res.get('tests_run', 0)} tests, {len(res.get('failed', []))} failed" if "tests_run" in res \
            else f"crash: {res.get('error')}"
        ok = bool(res.get("ok"))
        base_txt = "all pass" if not baseline else f"{baseline.get('tests_run')} tests, 0 failed"
    else:
        failed = set(res.get("failed", []))
        known = set((baseline or {}).get("failed", []))
        new_fail = sorted(failed - known)
        ok = "error" not in res and bool(res.get("ran")) and not new_fail
        now = (f"{len(res.get('passed', []))}/{len(res.get('ran', []))} scripts pass"
               + (f", failed: {', '.join(sorted(failed))}" if failed else "")) if res.get("ran") else \
            f"crash: {res.get('error', 'no script ran')}"
        base_txt = "all pass" if not known else f"all but {', '.join(sorted(known))}"
    return [{"quantity": f"engine: {name}", "baseline": base_txt, "now": f"{now} ({res['wall_time_s']:.0f} s)",
             "tolerance": "no new failure", "delta": None, "verdict": PASS if ok else "FAIL"}]


# ----------------------------------------------------------------------------------------------
# driver


def _fmt(v, width=12):
    if v is None:
        s = "-"
    elif isinstance(v, bool) or isinstance(v, str):
        s = str(v)
    elif isinstance(v, (int, float)):
        s = f"{v:.5g}"
    else:
        s = str(v)
    return s


def format_table(rows: list) -> str:
    head = ("quantity", "baseline", "now", "tolerance", "verdict")
    cells = [head] + [tuple(_fmt(r.get(k)) for k in ("quantity", "baseline", "now", "tolerance", "verdict"))
                      for r in rows]
    widths = [min(max(len(c[i]) for c in cells), 72 if i == 0 else 40) for i in range(5)]
    lines = []
    for j, c in enumerate(cells):
        lines.append("  ".join(c[i][:widths[i]].ljust(widths[i]) if i < 4 else c[i] for i in range(5)))
        if j == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _meta(reason, command):
    from . import lab_version
    try:
        from .engine import yade_version
        yv = yade_version()
    except Exception as exc:  # noqa: BLE001
        yv = f"unknown ({type(exc).__name__})"
    return {"reason": reason, "lab_version": lab_version(), "yade_version": yv,
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "command": command}


def select_subjects(only=None) -> list:
    """Subjects named in ``only`` (None: all; 'engine' is not a subject here)."""
    subs = all_subjects()
    if only is not None:
        unknown = set(only) - {s.name for s in subs} - {"engine"}
        if unknown:
            raise SystemExit(f"regression: unknown subject(s) {', '.join(sorted(unknown))} "
                             f"(known: engine, {', '.join(s.name for s in subs)})")
        subs = [s for s in subs if s.name in only]
    return subs


def run_check(tier: str, out: str, only=None, engine: str | None = None, baseline_root=None, log=print,
              allow_missing: bool = False) -> dict:
    """Compare the tier's reference runs with the baselines; returns the report (also <out>/regression.json)."""
    t0 = time.perf_counter()
    os.makedirs(out, exist_ok=True)
    rows, subjects = [], {}
    engine = ENGINE_CHECK[tier] if engine is None else engine
    if engine != "none" and (not only or "engine" in only):
        log(f"[regression] engine smoke test: {engine} ...")
        res = run_engine_check(engine, os.path.join(out, "work", "engine"), log=log)
        eb = load_baseline(tier, f"engine-{engine}", baseline_root)
        er = engine_rows(res, eb)
        rows += er
        subjects["engine"] = {"kind": "engine", "result": res, "verdict": er[0]["verdict"],
                              "wall_time_s": res["wall_time_s"]}
        log(f"[regression] engine: {er[0]['now']} ({res['wall_time_s']:.1f} s) -> {er[0]['verdict']}")
    for sub in select_subjects(None if not only else [o for o in only if o != "engine"]):
        base = load_baseline(tier, sub.name, baseline_root)
        st = time.perf_counter()
        if base is None:
            rows.append({"quantity": f"{sub.name}: baseline", "baseline": None, "now": None, "tolerance": None,
                         "delta": None, "verdict": NOBASE if not allow_missing else "skipped"})
            subjects[sub.name] = {"kind": sub.kind, "verdict": NOBASE, "note":
                                  f"no {baseline_path(tier, sub.name, baseline_root)}: run make regression-update"}
            log(f"[regression] {sub.name}: no baseline for tier {tier}" + (" (skipped)" if allow_missing else ""))
            continue
        seed = base.get("tolerance_rule", {}).get("reference_seed", REFERENCE_SEED)
        log(f"[regression] {sub.name}: seed {seed} ...")
        try:
            now = sub.measure(tier, seed, os.path.join(out, "work", sub.name, f"seed{seed}"), log=log, baseline=base)
            sub_rows = [dict(r, quantity=f"{sub.name}: {r['quantity']}") for r in compare(base, now)]
            verdict = "FAIL" if any(r["verdict"] in FAILING for r in sub_rows) else PASS
            err = None
        except Exception as exc:  # noqa: BLE001  (a crash is a failure, never a pass)
            err = f"{type(exc).__name__}: {exc}"
            sub_rows = [{"quantity": f"{sub.name}: run", "baseline": "completes", "now": err[:200], "tolerance": None,
                         "delta": None, "verdict": CRASH}]
            verdict = CRASH
            now = None
        rows += sub_rows
        subjects[sub.name] = {"kind": sub.kind, "verdict": verdict, "seed": seed, "error": err,
                              "wall_time_s": time.perf_counter() - st, "quantities": now,
                              "baseline_file": os.path.relpath(baseline_path(tier, sub.name, baseline_root), REPO_ROOT)}
        log(f"[regression] {sub.name}: {verdict} ({time.perf_counter() - st:.1f} s)")
    failing = [r for r in rows if r["verdict"] in FAILING]
    report = {"tier": tier, "ok": not failing, "n_rows": len(rows), "n_failing": len(failing),
              "wall_time_s": time.perf_counter() - t0, **_meta(None, _command()), "subjects": subjects,
              "rows": rows}
    report.pop("reason")
    atomic_write_json(os.path.join(out, "regression.json"), report)
    return report


def run_update(tier: str, out: str, reason: str, only=None, n_seeds: int | None = None, engine: str | None = None,
               baseline_root=None, log=print) -> dict:
    """Re-measure baselines (N seeds each) and write them; returns {subject: path or error}."""
    if not reason or not str(reason).strip():
        raise SystemExit("regression-update: give a REASON")
    root = baseline_root or BASELINE_DIR
    meta = _meta(reason, _command())
    done = {}
    engine = ENGINE_CHECK[tier] if engine is None else engine
    if engine != "none" and (not only or "engine" in only):
        log(f"[regression-update] engine smoke test: {engine} ...")
        res = run_engine_check(engine, os.path.join(out, "work", "engine"), log=log)
        if res.get("mode") == "test" and not res.get("ok"):
            done["engine"] = f"FAILED: {res.get('failed') or res.get('error')}"
        elif res.get("mode") != "test" and not res.get("ran"):
            done["engine"] = f"FAILED: {res.get('error', 'no script ran')}"
        else:
            keep = {k: res.get(k) for k in ("mode", "tests_run", "ran", "passed", "failed", "skipped",
                                            "wall_time_s") if k in res}
            keep["engine_command"] = res.get("command")
            path = baseline_path(tier, f"engine-{engine}", root)
            atomic_write_json(path, {"subject": "engine", "tier": tier, **meta, **keep,
                                     "note": "scripts listed in 'failed' failed when the baseline was written and "
                                             "are tolerated; any other failure fails the regression"})
            done["engine"] = path
        log(f"[regression-update] engine: {done['engine']}")
    for sub in select_subjects(None if not only else [o for o in only if o != "engine"]):
        seeds = sub.seeds(tier, n_seeds)
        per_seed = []
        st = time.perf_counter()
        try:
            for seed in seeds:
                log(f"[regression-update] {sub.name}: seed {seed} ({len(per_seed) + 1}/{len(seeds)}) ...")
                per_seed.append(sub.measure(tier, seed, os.path.join(out, "work", sub.name, f"seed{seed}"), log=log,
                                            baseline=None))
        except Exception as exc:  # noqa: BLE001
            done[sub.name] = f"FAILED at seed {seed}: {type(exc).__name__}: {exc}"
            log(f"[regression-update] {sub.name}: {done[sub.name]} (baseline not written)")
            continue
        base = make_baseline(sub.name, tier, per_seed, seeds, sub.reference(tier),
                             dict(meta, wall_time_s=time.perf_counter() - st))
        path = baseline_path(tier, sub.name, root)
        atomic_write_json(path, base)
        done[sub.name] = path
        log(f"[regression-update] {sub.name}: {len(base['quantities'])} quantities, {len(seeds)} seeds, "
            f"{time.perf_counter() - st:.0f} s -> {os.path.relpath(path, REPO_ROOT)}")
    return done


def _command():
    cmd = " ".join(shlex.quote(a) for a in sys.argv)
    make = os.environ.get("YADE_LAB_MAKE_COMMAND")
    return f"{make} ({cmd})" if make else cmd


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="regression", description="Headless regression of every experiment "
                                 "against results/baselines/ (docs/regression.md).")
    ap.add_argument("--full", action="store_true", help="reference tier at the papers' sizes (default: quick tier)")
    ap.add_argument("--update", action="store_true", help="re-measure and rewrite the baselines (needs --reason)")
    ap.add_argument("--reason", default=None, help="why the baselines change (recorded in the files)")
    ap.add_argument("--only", nargs="+", default=None, help="subjects to run (experiment names, 'engine', ...)")
    ap.add_argument("--seeds", type=int, default=None, help=f"seeds for --update (default {SEEDS})")
    ap.add_argument("--engine", choices=("test", "check", "checkall", "none"), default=None,
                    help=f"engine smoke test (default per tier: {ENGINE_CHECK})")
    ap.add_argument("--out", default=None, help="work directory and report (default results/regression/<tier>)")
    ap.add_argument("--baselines", default=None, help="baseline directory (default results/baselines)")
    ap.add_argument("--allow-missing", action="store_true", help="subjects without a baseline are skipped, "
                                                                 "not failed")
    ap.add_argument("--list", action="store_true", help="list the subjects and exit")
    a = ap.parse_args(argv)
    tier = "full" if a.full else "quick"
    out = a.out or os.path.join(DEFAULT_OUT, tier)
    if a.list:
        for s in all_subjects():
            has = "baseline" if load_baseline(tier, s.name, a.baselines) else "no baseline"
            print(f"{s.name:24s} {s.kind:12s} {has}")
        return 0
    if a.update:
        if not a.reason:
            print("regression-update: give REASON=\"why the baselines change\"", file=sys.stderr)
            return 2
        done = run_update(tier, out, a.reason, only=a.only, n_seeds=a.seeds, engine=a.engine,
                          baseline_root=a.baselines)
        bad = {k: v for k, v in done.items() if str(v).startswith("FAILED")}
        print("\nbaselines (" + tier + "):")
        for k, v in done.items():
            print(f"  {k}: {os.path.relpath(v, REPO_ROOT) if not str(v).startswith('FAILED') else v}")
        return 1 if bad else 0
    report = run_check(tier, out, only=a.only, engine=a.engine, baseline_root=a.baselines,
                       allow_missing=a.allow_missing)
    print()
    print(format_table(report["rows"]))
    print(f"\nregression ({tier}): {report['n_rows']} rows, {report['n_failing']} failing, "
          f"{report['wall_time_s']:.0f} s -> {'PASS' if report['ok'] else 'FAIL'}")
    print(f"report: {os.path.join(os.path.abspath(out), 'regression.json')}")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
