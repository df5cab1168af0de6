"""Diagnosis answers as a regression subject (issue 11; ``yade_lab.regression``, docs/regression.md).

``regression_subjects()`` gives one subject, ``diagnosis``: a hidden-effect case (the lab generates the
"measured" curves with bonds switched on, the workflow gets the card without them and must name the
missing effect), at a size that depends on the tier:

* **quick** — hidden bonds (1.1e5 Pa, Table 1) in two drained triaxial tests (100 and 200 kPa from a
  400 kPa preconsolidation) on 200 spheres, 5 % axial strain; the friction is known (fixed at the
  truth's 0.15), so there is no existing calibration: the workflow measures the gap and its noise,
  ranks bond_cohesion against rolling_resistance by their simulated signatures (at the main packing
  seed, no screening recalibration) and recalibrates the winner's bond strength on a 6-point budget.
* **full** — the bond proof of ``tests/test_diagnosis_yade.py`` (``make diagnosis-proof ONLY=bonds``):
  three drained tests (100/200/400 kPa), "measured" curves the mean of 3 specimens of 500 spheres,
  friction calibrated first (6 points), candidates ranked with screening recalibrations, 8 points for
  the winner.

The regression seed ``s`` is the model's packing seed; the noise seeds are ``s + 1`` (quick) or
``s + 1, s + 2`` (full), the hidden data's packing seed ``s + 10`` (11 for the reference seed, the
proofs' ``DATA_SEED``), which the workflow never uses. Headline: the named effect (``none`` when
nothing is named), the gap before and after, the noise gap, each candidate's score and rank, the
added parameters (and the recovered bond strength over the hidden one), simulations spent.
"""
from __future__ import annotations

import os

from ..regression import REPO_ROOT, Subject

_CARD = "materials/clay-seed000-table1.yaml"

QUICK = {
    "experiment": "clay-triaxial",
    "card": _CARD,
    "truth": {"friction": 0.15, "bond_strength": 1.1e5, "bond_stiffness": 1.0e9},
    "start": {"friction": 0.15, "bond_strength": 0.0, "bond_stiffness": 0.0},
    "parameters": {"friction": 0.15},
    "sets": {"n_particles": 200, "axial_strain_max": 0.05, "records": 25},
    "conditions": [{"drainage": "drained", "confining_kpa": c, "preconsolidation_kpa": 400.0} for c in (100.0, 200.0)],
    "data_specimens": 1,
    "data_seed_offset": 10,
    "noise_seed_offsets": [1],
    "diagnosis": {"budget_effect": 6, "effects": ["rolling_resistance", "bond_cohesion"], "screen": False,
                  "signature_seeds": "main"},
}

FULL = {
    "experiment": "clay-triaxial",
    "card": _CARD,
    "truth": {"friction": 0.15, "bond_strength": 1.1e5, "bond_stiffness": 1.0e9},
    "start": {"friction": 0.3, "bond_strength": 0.0, "bond_stiffness": 0.0},
    "parameters": {"friction": [0.05, 1.0]},
    "sets": {"n_particles": 500, "axial_strain_max": 0.06, "records": 30, "timestep_safety": 0.2},
    "conditions": [{"drainage": "drained", "confining_kpa": c, "preconsolidation_kpa": 400.0}
                   for c in (100.0, 200.0, 400.0)],
    "data_specimens": 3,
    "data_seed_offset": 10,
    "noise_seed_offsets": [1, 2],
    "diagnosis": {"budget_existing": 6, "budget_effect": 8, "effects": ["rolling_resistance", "bond_cohesion"]},
}

CONFIG = {"quick": QUICK, "full": FULL}


def _num(v):
    return None if v is None else float(v)


def diagnosis_quantities(doc: dict, truth: dict | None = None) -> dict:
    """Headline numbers of a diagnosis.json dict: ``missing_effect`` ('none' if null), ``gap_before``,
    ``gap_after`` (beyond noise), ``raw_gap_before/after``, ``noise_gap``, ``within_noise``, ``candidate.<effect>.score/rank/gap_after``,
    ``added.<key>`` (and ``added.<key>.recovered_ratio`` against the hidden value), ``simulations.*``."""
    q = {"missing_effect": doc.get("missing_effect") or "none",
         "gap_before": _num(doc.get("gap_before")), "gap_after": _num(doc.get("gap_after")),
         "raw_gap_before": _num(doc.get("raw_gap_before")), "raw_gap_after": _num(doc.get("raw_gap_after"))}
    noise = doc.get("noise") or {}
    q["noise_gap"] = _num(noise.get("noise_gap"))
    q["within_noise"] = noise.get("within_noise")
    for region, g in sorted((doc.get("gap_before_regions") or {}).items()):
        q[f"gap_before.{region}"] = _num(g)
    for rank, c in enumerate(doc.get("candidates") or [], start=1):
        e = c["effect"]
        q[f"candidate.{e}.rank"] = float(rank)
        q[f"candidate.{e}.score"] = _num(c.get("score"))
        q[f"candidate.{e}.gap_after"] = _num(c.get("gap_after"))
        q[f"candidate.{e}.status"] = c.get("status")
    for k, v in sorted((doc.get("added_parameters") or {}).items()):
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            q[f"added.{k}"] = float(v)
            if truth and truth.get(k):
                q[f"added.{k}.recovered_ratio"] = float(v) / float(truth[k])
        else:
            q[f"added.{k}"] = v if isinstance(v, (bool, str)) or v is None else str(v)
    for k, v in sorted((doc.get("calibrated_existing") or {}).items()):
        q[f"existing.{k}"] = _num(v)
    sims = doc.get("simulations") or {}
    for k in ("runs_simulated", "runs_failed"):
        if k in sims:
            q[f"simulations.{k}"] = _num(sims[k])
    return q


def write_hidden_case(workdir: str, seed: int, cfg: dict, log=print) -> str:
    """Generate the hidden-effect data (packing seed seed + data_seed_offset) and write the diagnose case."""
    from ..cards import load_card
    from . import hidden
    card = load_card(os.path.join(REPO_ROOT, cfg["card"]))
    truth, start = card.with_values(**cfg["truth"]), card.with_values(**cfg["start"])
    data = hidden.generate(cfg["experiment"], truth, cfg["conditions"], os.path.join(workdir, "measured"),
                           int(seed) + int(cfg["data_seed_offset"]), quick=True, sets=cfg["sets"],
                           store=os.path.join(workdir, "hidden-runs"), specimens=int(cfg["data_specimens"]), log=log)
    return hidden.write_case(os.path.join(workdir, "case.yaml"), cfg["experiment"], start, data, quick=True,
                             seed=int(seed), sets=cfg["sets"],
                             seeds=[int(seed) + int(k) for k in cfg["noise_seed_offsets"]],
                             parameters=cfg["parameters"], diagnosis=cfg["diagnosis"])


class DiagnosisSubject(Subject):
    """``diagnosis``: hidden bonds named (or not) on a tiny case (quick) or the bond proof's case (full)."""

    name = "diagnosis"
    kind = "diagnosis"

    def reference(self, tier):
        return {"what": "hidden-effect case: data simulated with bonds on, the card without them",
                **CONFIG[tier], "threads_per_run": 1}

    def measure(self, tier, seed, workdir, log=print, baseline=None):
        import shutil
        from .workflow import diagnose
        cfg = CONFIG[tier]
        if os.path.isdir(workdir):
            shutil.rmtree(workdir)  # fresh: no stored run or specimen is reused
        os.makedirs(workdir)
        case = write_hidden_case(workdir, seed, cfg, log=log)
        res = diagnose(case, os.path.join(workdir, "out"), log=log)
        return diagnosis_quantities(res["json"], cfg["truth"])


def regression_subjects() -> list:
    return [DiagnosisSubject()]
