"""Calibration results as a regression subject (issue 11; ``yade_lab.regression``, docs/regression.md).

``regression_subjects()`` gives one subject, ``calibration``, whose reference configuration depends on
the tier:

* **quick** — recover a known bond strength. The "measured" curve is simulated by the lab itself
  (drained triaxial at 100 kPa, 200 spheres, 5 % axial strain, the Table 1 card with a bond strength of
  2.5e5 Pa) at the regression seed; the calibration starts at 8e4 Pa on the same packing seed and spends
  a fixed budget of points. The same setup as ``tests/test_calibration_yade.py`` (bonds form after
  consolidation, so every point shares one specimen and the response is smooth in the bond strength).
  Headline: the recovered bond strength (and its ratio to the known one), J before and after, the
  points spent and the stop reason.
* **full** — the shipped clay case ``cases/clay-seed000.yaml`` (friction, bond strength and stiffness
  against the paper's peak and critical-state angles; the quick search on 500 spheres, then the
  refinement at the paper's 5,155 spheres), with the case's packing seed set to the regression seed
  and its noise seeds to the two next ones. Headline: calibrated and refined parameters, J before and
  after (quick size and refinement size), the simulated angles, points spent.

Every run goes into a store inside the regression's fresh work directory: nothing is reused from an
earlier calibration.
"""
from __future__ import annotations

import os

import yaml

from ..regression import REPO_ROOT, Subject, SubjectError

#: quick tier: one-parameter recovery on a tiny specimen (values of the Table 1 card otherwise)
QUICK = {
    "experiment": "clay-triaxial",
    "card": "materials/clay-seed000-table1.yaml",
    "known": {"bond_strength": 2.5e5},
    "start": {"bond_strength": 8.0e4},
    "parameters": {"bond_strength": {"bounds": [5.0e4, 6.0e5], "scale": "log"}},
    "sets": {"n_particles": 200, "axial_strain_max": 0.05, "records": 25},
    "condition": {"confining_kpa": 100.0, "preconsolidation_kpa": 100.0, "drainage": "drained"},
    "budget": 6,
    "initial_points": 3,
    "noise_seeds": [],
}
#: full tier: the shipped clay calibration case (seed and noise seeds replaced by the regression's)
FULL = {"case": "cases/clay-seed000.yaml", "noise_seed_offsets": [1, 2]}


def _num(v):
    return None if v is None else float(v)


def calibration_quantities(result: dict, known: dict | None = None) -> dict:
    """Headline numbers of a ``calibrate()`` result (its calibration.json dict).

    ``<param>.calibrated`` (and ``.refined``, ``.std``, ``.recovered_ratio`` = calibrated / known when the
    truth is known), ``objective.before/after/after_mean_over_seeds``, ``refine.objective_before/after``,
    ``feature.<condition>.<name>`` (simulated value at the calibrated point, main seed),
    ``evaluations.points/points_simulated/runs_failed/stop_reason`` (:func:`stop_kind`)."""
    q = {}
    for name, p in sorted(result.get("parameters", {}).items()):
        q[f"{name}.calibrated"] = _num(p.get("calibrated"))
        if known and name in known:
            q[f"{name}.recovered_ratio"] = _num(p.get("calibrated")) / float(known[name]) \
                if p.get("calibrated") is not None else None
        if "refined" in p:
            q[f"{name}.refined"] = _num(p.get("refined"))
        q[f"{name}.std"] = _num(p.get("std"))
    ob = result.get("objective", {})
    for k in ("before", "after", "after_mean_over_seeds"):
        q[f"objective.{k}"] = _num(ob.get(k))
    ref = result.get("refine")
    if ref:
        q["refine.objective_before"] = _num(ref.get("objective_before"))
        q["refine.objective_after"] = _num(ref.get("objective_after"))
        q["refine.steps"] = len(ref.get("history", [])) - 1
    for f in result.get("features_after", []):
        if f.get("name") in ("points", "curve"):
            continue
        key = f"feature.{f.get('condition') or 'series'}.{f['name']}"
        if f.get("x") is not None:
            key += f"@{f['x']:g}"
        q[key] = _num(f.get("simulated"))
    ev = result.get("evaluations", {})
    for k in ("points", "points_simulated", "runs_failed"):
        q[f"evaluations.{k}"] = _num(ev.get(k))
    q["evaluations.stop_reason"] = stop_kind(ev.get("stop_reason"))
    return q


def stop_kind(reason) -> str | None:
    """The optimiser's stop reason without its numbers (compared exactly): budget | tolerance |
    trust-radius floor | fell back | no restart point | no new point | the text itself for anything else."""
    if reason is None:
        return None
    text = str(reason)
    for key, kind in (("budget", "budget"), ("tolerance", "tolerance"),
                      ("no point left outside", "no restart point"), ("fell back", "fell back"),
                      ("trust radius", "trust-radius floor"), ("no new point", "no new point")):
        if key in text:
            return kind
    return text


def write_recovery_case(workdir: str, seed: int, cfg: dict = QUICK, log=print) -> str:
    """Simulate the "measured" curve with the known card at ``seed`` and write the case file; returns its path."""
    from ..experiments import get_experiment
    from ..lab import build_specs
    from ..measured import write_curve
    from ..results import read_run
    from ..runner import run_batch
    os.makedirs(workdir, exist_ok=True)
    with open(os.path.join(REPO_ROOT, cfg["card"]), encoding="utf-8") as fh:
        raw = yaml.safe_load(fh)
    truth, start = dict(raw, **cfg["known"]), dict(raw, **cfg["start"])
    for name, card in (("truth.yaml", truth), ("start.yaml", start)):
        with open(os.path.join(workdir, name), "w", encoding="utf-8") as fh:
            yaml.safe_dump(card, fh)
    sets = dict(cfg["sets"], **cfg["condition"])
    spec = build_specs(cfg["experiment"], os.path.join(workdir, "truth.yaml"), sets=sets, seed=int(seed),
                       series=[{}])[0]
    rec = run_batch([spec], os.path.join(workdir, "truth"), jobs=1, cache_dir=os.path.join(workdir, ".specimens"),
                    log=log)[0]
    if rec["status"] != "completed":
        raise SubjectError(f"the run with the known card {rec['status']}: {rec.get('cause')}")
    curve = get_experiment(cfg["experiment"]).to_curve(read_run(rec["path"]))
    write_curve(os.path.join(workdir, "measured.csv"), curve)
    case = {"experiment": cfg["experiment"], "material": "start.yaml", "measured": ["measured.csv"],
            "seed": int(seed), "parameters": cfg["parameters"], "budget": cfg["budget"],
            "seeds": [int(seed) + int(k) for k in cfg["noise_seeds"]], "sets": dict(cfg["sets"]),
            "store": "store", "initial_points": cfg["initial_points"]}
    path = os.path.join(workdir, "case.yaml")
    with open(path, "w", encoding="utf-8") as fh:
        yaml.safe_dump(case, fh, sort_keys=False)
    return path


def write_full_case(workdir: str, seed: int, cfg: dict = FULL) -> str:
    """The shipped case with its packing seed = ``seed`` and noise seeds seed + offsets, paths made absolute."""
    src = os.path.join(REPO_ROOT, cfg["case"])
    base = os.path.dirname(src)
    with open(src, encoding="utf-8") as fh:
        raw = yaml.safe_load(fh)
    raw["material"] = os.path.join(base, raw["material"])
    raw["measured"] = [os.path.join(base, m) for m in raw["measured"]]
    raw["seed"] = int(seed)
    raw["seeds"] = [int(seed) + int(k) for k in cfg["noise_seed_offsets"]]
    raw["store"] = os.path.join(workdir, "store")
    os.makedirs(workdir, exist_ok=True)
    path = os.path.join(workdir, "case.yaml")
    with open(path, "w", encoding="utf-8") as fh:
        yaml.safe_dump(raw, fh, sort_keys=False)
    return path


class CalibrationSubject(Subject):
    """``calibration``: a known bond strength recovered (quick), the shipped clay case (full)."""

    name = "calibration"
    kind = "calibration"

    def reference(self, tier):
        if tier == "quick":
            return {"what": "recover a known card parameter from data simulated by the lab at the same packing seed",
                    **QUICK, "threads_per_run": 1}
        return {"what": "the shipped clay calibration case, packing seed = regression seed", **FULL,
                "threads_per_run": 1}

    def measure(self, tier, seed, workdir, log=print, baseline=None):
        import shutil
        from .calibrate import calibrate
        from .case import load_case
        if os.path.isdir(workdir):
            shutil.rmtree(workdir)  # fresh: no stored point or specimen is reused
        os.makedirs(workdir)
        if tier == "quick":
            path = write_recovery_case(workdir, seed, QUICK, log=log)
            known = QUICK["known"]
        else:
            path = write_full_case(workdir, seed, FULL)
            known = None
        result = calibrate(load_case(path), os.path.join(workdir, "out"), log=log)
        return calibration_quantities(result, known)


def regression_subjects() -> list:
    return [CalibrationSubject()]
