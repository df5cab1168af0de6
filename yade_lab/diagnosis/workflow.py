"""``diagnose(case_path, out)``: find the disagreement, name the missing effect, add it, show the gap shrink.

The workflow sees the case's measured CSV files and its starting card, nothing else. Steps:

1. **Calibrate the existing parameters** (``calibration.calibrate``, the calibration package's
   optimiser and objective) on the card as it is. *Existing* are the case's free parameters (the
   calibration's defaults for the experiment when the case names none) minus the parameters of
   effects that are off in the card: a card without bonds does not calibrate ``bond_strength``.
2. **Disagreement** (``regions.py``): the region features of the calibrated model, simulated at the
   case's packing seed and its noise seeds (``seeds``); the simulated value is the mean over the
   seeds, the noise sigma_k the seed-to-seed standard deviation. Every feature's relative error and
   whether it exceeds the noise, the gap per region and overall: ``gap_before`` is the *gap beyond
   noise* (``regions.excess_gap``, on the ruler of this model's sigma_k, which every later gap of the
   diagnosis uses too), the raw gap is reported beside it. If every region's raw gap is within its
   noise gap, or no feature exceeds its threshold, recalibrating the existing parameters explains the
   data: ``missing_effect`` is null.
3. **Rank the candidates** (every registered effect that is off in the card, ``effects.py``). The
   signature of an effect is computed by simulation: the calibrated model with the effect switched
   on at its probe value (existing parameters held), at the same packing seeds (common random
   numbers), minus the calibrated model: ``s = r(probe) - r(calibrated)``, a vector over the region
   features. The existing parameters' own local response ``J`` (d r / d u of each free parameter in
   the unit box) is fitted to the points the calibration evaluated (kernel-weighted least squares,
   ``calibration.optimize.fit_surrogate``), at no extra cost. The score of an effect is the fraction
   of the residual that a non-negative step along its signature removes, with the existing
   parameters free to re-adjust within their bounds (linearised, weights w_k of the gap)::

       base  = min_{beta in box}           || r + J beta ||_w^2
       with  = min_{0<=alpha<=ALPHA_MAX, beta in box} || r + alpha s + J beta ||_w^2
       score = 1 - with / base                (0: explains nothing, 1: explains all)

   so an effect scores only for the part of the disagreement that the existing parameters cannot
   produce. ``alpha`` estimates the effect's size in probe steps (the recalibration's start value),
   ``sqrt(with)`` the gap after adding it (``gap_after`` of a candidate not recalibrated, marked
   ``predicted``).
   Then each ranked candidate gets a short *screening recalibration* (its free parameters and the
   existing ones, ``budget_screen`` points at the main seed, starting at the linear prediction: the
   effect at its estimate and the existing parameters moved by the fit's step beta; the design's
   second point the calibrated values with the effect at its estimate, the rest a Latin hypercube
   within ``DESIGN_RADIUS`` of the start): ``score = 1 - (gap_screen / gap_calibrated)^2`` in gaps beyond
   noise at the main seed (thresholds for one seed), the ranking's final score (the linear one
   is kept as ``linear_score``), since the existing parameters may have compensated for the missing
   effect at the calibrated point, where the linear signature then misleads.
4. **Add the best effect** when its score is at least ``MIN_SCORE`` (0.5): recalibrate its free
   parameters together with the existing ones (``calibration.calibrate`` on a case whose card has the
   effect on; the same start and design as the screening). It is accepted when the gap beyond noise
   falls by at least ``MIN_REDUCTION`` (30 %, gap_after <= 0.7 gap_before) and the raw gap left is at
   most ``MAX_NOISE_RATIO`` (2) noise gaps of the final model; otherwise the next
   candidate above ``MIN_SCORE`` is tried (at most ``max_tries``, 2). When none qualifies the result
   is null with the explanation, never the least bad candidate.
5. **Re-simulate** the final model at the same seeds: ``gap_after`` per region and overall, in the
   same measure as ``gap_before`` (``regions.excess_gap``; the raw ``regions.gap`` beside it).

Case file: the calibration's case format (``calibration/case.py``), plus an optional
``diagnosis:`` mapping (removed before the calibration validates the rest)::

    diagnosis:
      budget_existing: 10     # points of step 1 (default: the case's 'budget' if given, else 6 + 4 d)
      budget_effect: 14       # points of step 4 (default 6 + 4 d, d = existing + effect parameters)
      effects: [rolling_resistance, bond_cohesion]   # candidates (default: every available effect off in the card)
      min_score: 0.5
      min_reduction: 0.3
      max_noise_ratio: 2      # accepted only if the gap left is at most this many noise gaps
      max_tries: 2
      rank_within_noise: true # still compute the candidates' scores when the data are explained (report only)
      probe: {rolling_resistance: 0.1}               # probe values by card key (default: effects.py)
      recalibration_replicates: 1                    # packings per point of the recalibrations with an effect
                                                     # (> 1: the answer is the point with the smallest gap beyond noise)
      recalibration_objective: calibration           # what those recalibrations minimise: 'calibration' (the
                                                     # case's objective and weights) or 'gap' (the diagnosis' raw
                                                     # gap, every response region weighing the same)

Every simulation goes through ``calibration.model.LabModel`` into one store (``<OUT>/points``), so
a repeated diagnosis reuses every run, and the counts in the report are the runs actually simulated.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import os
import time

import numpy as np
import yaml
from scipy.optimize import lsq_linear

from ..errors import LabInputError
from ..calibration import defaults as cal_defaults
from ..calibration.calibrate import calibrate
from ..calibration.case import FreeParameter, validate_case
from ..calibration.model import LabModel
from ..calibration.optimize import Space, fit_surrogate
from . import effects as fx
from . import regions as rg

MIN_SCORE = 0.5
MIN_REDUCTION = 0.3
#: an added effect *explains* the disagreement only if the gap left after it is at most this many
#: noise gaps (of the final model); a cut by 30 % that leaves the model many noise gaps off is the
#: least bad candidate, not the missing physics
MAX_NOISE_RATIO = 2.0
MAX_TRIES = 2
JACOBIAN_BANDWIDTH = 0.25
#: the recalibration with an effect starts from the ranking's estimate: its Latin-hypercube design fills
#: the box start +- this (unit coordinates), not the whole parameter box
DESIGN_RADIUS = 0.25

OPTION_KEYS = ("budget_existing", "budget_effect", "budget_screen", "effects", "min_score", "min_reduction",
               "max_noise_ratio", "max_tries", "rank_within_noise", "probe", "screen", "signature_seeds",
               "recalibration_replicates", "recalibration_objective")
RECALIBRATION_OBJECTIVES = ("calibration", "gap")


# --- the case -------------------------------------------------------------------------------------

def load_diagnosis_case(path):
    """(calibration Case, diagnosis options, raw mapping) of a case file with an optional 'diagnosis' block."""
    path = os.fspath(path)
    try:
        with open(path, "r", encoding="utf-8") as fh:
            raw = yaml.safe_load(fh.read())
    except FileNotFoundError:
        raise LabInputError(path, "<file>", "case file does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise LabInputError(path, "<file>", f"cannot be read as UTF-8 text ({exc})") from None
    except yaml.YAMLError as exc:
        raise LabInputError(path, "<yaml>", f"is not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(raw, dict):
        raise LabInputError(path, "<top level>", "a case file must be a YAML mapping of key: value")
    raw = dict(raw)
    opts = raw.pop("diagnosis", None) or {}
    if not isinstance(opts, dict):
        raise LabInputError(path, "diagnosis", f"must be a mapping ({', '.join(OPTION_KEYS)})")
    for k in opts:
        if k not in OPTION_KEYS:
            raise LabInputError(path, f"diagnosis.{k}", f"unknown key (known: {', '.join(OPTION_KEYS)})")
    if "signature_seeds" in opts and opts["signature_seeds"] not in ("all", "main"):
        raise LabInputError(path, "diagnosis.signature_seeds", "must be 'all' (the packing seed and the noise seeds) or "
                                                               "'main' (the packing seed only)")
    if "recalibration_objective" in opts and opts["recalibration_objective"] not in RECALIBRATION_OBJECTIVES:
        raise LabInputError(path, "diagnosis.recalibration_objective",
                            f"must be one of {', '.join(RECALIBRATION_OBJECTIVES)}, got {opts['recalibration_objective']!r}")
    if "screen" in opts and not isinstance(opts["screen"], bool):
        raise LabInputError(path, "diagnosis.screen", "must be true or false")
    for k in ("budget_existing", "budget_effect", "budget_screen", "max_tries", "recalibration_replicates"):
        if k in opts and (isinstance(opts[k], bool) or not isinstance(opts[k], int) or opts[k] < 1):
            raise LabInputError(path, f"diagnosis.{k}", f"must be an integer >= 1, got {opts[k]!r}")
    for k in ("min_score", "min_reduction"):
        if k in opts and (isinstance(opts[k], bool) or not isinstance(opts[k], (int, float)) or not 0 <= opts[k] <= 1):
            raise LabInputError(path, f"diagnosis.{k}", f"must be a number in [0, 1], got {opts[k]!r}")
    if "max_noise_ratio" in opts and (isinstance(opts["max_noise_ratio"], bool)
                                      or not isinstance(opts["max_noise_ratio"], (int, float))
                                      or not opts["max_noise_ratio"] > 0):
        raise LabInputError(path, "diagnosis.max_noise_ratio", f"must be a number > 0, got {opts['max_noise_ratio']!r}")
    if "effects" in opts:
        if not isinstance(opts["effects"], list) or any(e not in fx.EFFECTS for e in opts["effects"]):
            raise LabInputError(path, "diagnosis.effects", f"must be a list of effects from: {', '.join(fx.EFFECTS)}")
        for e in opts["effects"]:
            if not fx.EFFECTS[e].available:
                raise LabInputError(path, "diagnosis.effects", f"effect {e} is not available in this lab's card schema")
    if "probe" in opts:
        names = fx.effect_parameter_names()
        if not isinstance(opts["probe"], dict) or any(k not in names for k in opts["probe"]):
            raise LabInputError(path, "diagnosis.probe", f"must map effect parameters ({', '.join(sorted(names))}) "
                                                         "to probe values")
    raw, dropped = _without_off_effect_parameters(raw, path)
    case = validate_case(raw, path, require_parameters=False)
    opts["_dropped"] = dropped
    return case, opts, raw


def _without_off_effect_parameters(raw, path):
    """The case's free parameters (the calibration's defaults for the experiment when it names none)
    without the keys of effects that are off in the starting card: those are the effects' to add."""
    from ..calibration.case import _resolve
    from ..cards import load_card
    if "material" not in raw or "experiment" not in raw:
        return raw, []
    base = os.path.dirname(os.path.abspath(path))
    card_path = _resolve(base, raw["material"])
    if not os.path.exists(card_path):
        return raw, []  # validate_case reports it
    card = load_card(card_path)
    off_names = {p.name for e in fx.off_effects(card) for p in e.parameters}
    spec = raw.get("parameters")
    if spec is None:
        spec = list(cal_defaults.default_parameters(card["contact_model"], raw["experiment"]))
    if isinstance(spec, list):
        kept = [n for n in spec if n not in off_names]
        dropped = [n for n in spec if n in off_names]
    elif isinstance(spec, dict):
        kept = {k: v for k, v in spec.items() if k not in off_names}
        dropped = [k for k in spec if k in off_names]
    else:
        return raw, []
    raw = dict(raw, parameters=kept)
    return raw, dropped


def existing_parameters(case, opts) -> tuple:
    """(free existing parameters, the effect parameters left out because their effect is off in the card)."""
    return list(case.parameters), list(opts.get("_dropped", []))


# --- models and features --------------------------------------------------------------------------

class RecordingModel(LabModel):
    """LabModel that remembers every point it simulated (the calibration's history, for J)."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.record = []

    def simulate_many(self, points, seeds=None):
        out = super().simulate_many(points, seeds)
        seeds = seeds or [None] * len(points)
        for p, s, c in zip(points, seeds, out):
            self.record.append((dict(p), s, c))
        return out


def block_features(case, sims) -> list:
    """Region features of every block (experiment) of the case."""
    feats, i = [], 0
    multi = len(case.blocks) > 1
    for b in case.blocks:
        n = len(b.measured)
        fs = rg.features(b.measured, sims[i:i + n])
        if multi:
            for f in fs:
                f.condition = f"{b.name}:{f.condition}"
        feats += fs
        i += n
    return feats


def gap_evaluator(case):
    """The diagnosis' own measure as a calibration objective: ``evaluator(measured, sims)`` for
    ``calibration.calibrate`` whose residuals are the region features' r_k and whose weights are the
    gap's w_k (``regions.feature_weights``), so the calibration's J is the raw gap (sum w_k = 1) and the
    optimiser fits every region the data support with the same weight, as the gap judges it. The
    smooth raw residuals, not the excess ones: the excess is flat inside the noise band, where the
    optimiser's response surfaces would see no gradient."""
    from ..calibration.objective import Evaluation, Feature

    def evaluator(measured, sims):
        feats = block_features(case, sims)
        w = rg.feature_weights(feats)
        return Evaluation([Feature(name=f"{f.region}:{f.name}", condition=f.condition, measured=f.measured,
                                   simulated=f.simulated, scale=f.reference, weight=float(wk), note=f.note)
                           for f, wk in zip(feats, w)])

    evaluator.definition = ("the diagnosis' raw gap: RMS over the response regions of the RMS normalised residual of "
                            "their features, every region weighing the same (docs/diagnosis.md)")
    return evaluator


def _ok(sims) -> bool:
    return all(s is not None for s in sims)


class Counter:
    def __init__(self):
        self.models = []

    def add(self, m):
        self.models.append(m)
        return m

    def totals(self) -> dict:
        keys = ("points_simulated", "points_reused", "runs_simulated", "runs_reused", "runs_failed",
                "simulation_wall_time_s")
        out = {k: 0 for k in keys}
        for m in self.models:
            c = m.counts()
            for k in keys:
                out[k] += c.get(k, 0)
        out["simulation_wall_time_s"] = round(out["simulation_wall_time_s"], 1)
        return out


def evaluate_at(model, case, params, seeds):
    """(mean features over the seeds, sigma per feature, simulated curves per seed)."""
    sims = model.simulate_many([params] * len(seeds), list(seeds))
    good = [s for s in sims if _ok(s)]
    if not good:
        feats = block_features(case, sims[0])
        return feats, np.full(len(feats), rg.NOISE_FLOOR), sims
    runs = [block_features(case, s) for s in good]
    return rg.mean_features(runs), rg.noise(runs) if len(runs) > 1 else np.full(len(runs[0]), rg.NOISE_FLOOR), sims


# --- ranking ----------------------------------------------------------------------------------------

def local_jacobian(record, space: Space, case, u_center, weights) -> np.ndarray:
    """d r / d u of the region residuals w.r.t. the free existing parameters, fitted to the recorded
    points of the main seed (kernel-weighted least squares around u_center); shape (n_features, d)."""
    if space.dim == 0:
        return np.zeros((len(weights), 0))
    U, R = [], []
    seen = set()
    for params, seed, sims in record:
        if seed not in (None, case.seed) or not _ok(sims):
            continue
        if set(params) != set(space.names):
            continue  # signature probes and other points off the existing parameters' space
        key = tuple(round(params[n], 12) for n in space.names)
        if key in seen:
            continue
        seen.add(key)
        U.append(space.to_unit(params))
        R.append(rg.residuals(block_features(case, sims)))
    if len(U) < space.dim + 1:
        return np.zeros((len(weights), space.dim))
    sur = fit_surrogate(np.array(U), np.array(R), weights, np.asarray(u_center, float), JACOBIAN_BANDWIDTH)
    return sur.jacobian(np.asarray(u_center, float))


def score_candidate(r, s, J, u, w, alpha_max: float = fx.ALPHA_MAX) -> dict:
    """Fraction of the weighted residual removed by a step alpha >= 0 along signature s, the existing
    parameters (Jacobian J at unit point u, box [0, 1]) re-adjusting (see the module docstring)."""
    r, s, w = np.asarray(r, float), np.asarray(s, float), np.asarray(w, float)
    J = np.zeros((len(r), 0)) if J is None else np.atleast_2d(np.asarray(J, float)).reshape(len(r), -1)
    u = np.asarray(u, float).reshape(-1)
    sw = np.sqrt(w)
    lo_b, hi_b = -u, 1.0 - u
    if J.shape[1]:
        base_fit = lsq_linear(sw[:, None] * J, -sw * r, bounds=(lo_b, hi_b + 1e-12))
        base = float(np.sum((sw * (r + J @ base_fit.x)) ** 2))
    else:
        base = float(np.sum((sw * r) ** 2))
    A = np.column_stack([s, J]) * sw[:, None]
    lo = np.concatenate([[0.0], lo_b])
    hi = np.concatenate([[alpha_max], hi_b]) + 1e-12
    if not np.any(s):
        return {"score": 0.0, "alpha": 0.0, "beta": [0.0] * J.shape[1], "base": base, "with": base,
                "predicted_gap": math.sqrt(base)}
    fit = lsq_linear(A, -sw * r, bounds=(lo, hi))
    alpha, beta = float(fit.x[0]), fit.x[1:]
    with_ = float(np.sum((sw * (r + alpha * s + J @ beta)) ** 2))
    score = 0.0 if base <= 1e-15 else max(0.0, 1.0 - with_ / base)
    return {"score": float(score), "alpha": alpha, "beta": [float(b) for b in beta], "base": base, "with": with_,
            "predicted_gap": math.sqrt(max(with_, 0.0))}


# --- the workflow -----------------------------------------------------------------------------------

def _round_params(space, params):
    return space.from_unit(space.to_unit(params)) if space.dim else {}


def _effect_probe(effect, card, measured, opts):
    vals = effect.probe_values(card, measured)
    for k, v in (opts.get("probe") or {}).items():
        if k in vals:
            vals[k] = float(v)
    return vals


def diagnose(case_path, out: str, jobs: int | None = None, log=print, store: str | None = None,
             model_factory=None) -> dict:
    """Run the whole workflow; writes <out>/diagnosis.json, report.md, plots, the card. Returns the result.

    ``model_factory(case, store, jobs=, log=)`` builds the model of each stage (default
    ``RecordingModel``, the lab); anything with LabModel's ``simulate_many``, ``blocks``, ``counts``
    and a ``record`` list of (params, seed, curves) can stand in (the tests' analytic model)."""
    factory = model_factory or RecordingModel
    from .report import write_outputs
    t0 = time.perf_counter()
    case, opts, raw = load_diagnosis_case(case_path)
    out = os.path.abspath(out)
    os.makedirs(out, exist_ok=True)
    store = store or case.store or os.path.join(out, "points")
    measured = case.measured
    seeds = [case.seed] + list(case.seeds)
    counter = Counter()
    min_score = float(opts.get("min_score", MIN_SCORE))
    min_reduction = float(opts.get("min_reduction", MIN_REDUCTION))
    max_noise_ratio = float(opts.get("max_noise_ratio", MAX_NOISE_RATIO))
    max_tries = int(opts.get("max_tries", MAX_TRIES))
    existing, dropped = existing_parameters(case, opts)
    if dropped:
        log(f"[diagnose] not calibrated as existing parameters (their effect is off in the card): {', '.join(dropped)}")
    candidates_fx = [e for e in fx.off_effects(case.card) if e.name in (opts.get("effects") or fx.EFFECTS)
                     and all(e.supports(b.experiment) for b in case.blocks)]
    log(f"[diagnose] case {case.path}: {len(measured)} condition(s) of {case.experiment}; existing parameters "
        f"{', '.join(p.name for p in existing) or '(none)'}; candidate effects {', '.join(e.name for e in candidates_fx)}")
    stages = {}

    # 1. calibrate the existing parameters
    d = len(existing)
    budget1 = int(opts.get("budget_existing") or (case.budget if "budget" in raw else 6 + 4 * d))
    case1 = dataclasses.replace(case, parameters=existing, store=store)
    model1 = counter.add(factory(case1, store, jobs=jobs, log=log))
    space1 = Space(existing)
    if d:
        t1 = time.perf_counter()
        # restarts=0: the diagnosis' budgets (6 + 4 d points) leave no room for a second local search
        cal1 = calibrate(case1, os.path.join(out, "1-calibrate-existing"), store=store, jobs=jobs, budget=budget1,
                         log=log, model=model1, restarts=0)
        theta1 = {k: v["calibrated"] for k, v in cal1["parameters"].items()}
        stages["calibrate_existing"] = {"parameters": cal1["parameters"], "objective": cal1["objective"],
                                        "points": cal1["evaluations"]["points"], "budget": budget1,
                                        "stop_reason": cal1["evaluations"]["stop_reason"],
                                        "wall_time_s": round(time.perf_counter() - t1, 1)}
    else:
        theta1 = {}
        stages["calibrate_existing"] = {"parameters": {}, "note": "no free existing parameter: the card as given"}
    card1 = case1.start_card.with_values(**theta1)

    # 2. the disagreement of the calibrated model, with the DEM noise over the packing seeds
    log(f"[diagnose] disagreement of the calibrated model over packing seeds {seeds}")
    feats1, sigma, sims1 = evaluate_at(model1, case1, theta1, seeds)
    w = rg.feature_weights(feats1)
    r1 = rg.residuals(feats1)
    # the headline gap is the gap beyond noise, on one ruler: the noise sigma of this calibrated model
    gap_before = rg.excess_gap(feats1, sigma, len(seeds))
    raw_before = rg.gap(feats1)
    noise_check = rg.within_noise(feats1, sigma, len(seeds))
    log(f"[diagnose] gap after calibrating the existing parameters: {gap_before['overall']:.4g} beyond noise "
        f"(raw {raw_before['overall']:.4g}, noise gap {noise_check['noise_gap']:.3g}); "
        + ", ".join(f"{k} {v['gap']:.3g}{'' if v['within_noise'] else ' *'}" for k, v in noise_check['regions'].items()))
    explained = noise_check["all_within_noise"] or gap_before["overall"] <= 0.0

    # 3. rank the candidates by their simulated signatures
    candidates = []
    u1 = space1.to_unit(theta1) if d else np.zeros(0)
    J = local_jacobian(model1.record, space1, case1, u1, w)
    sig_seeds = seeds if opts.get("signature_seeds", "all") == "all" else [case.seed]
    screen = bool(opts.get("screen", True))
    if candidates_fx and (not explained or opts.get("rank_within_noise", True)):
        base_sims = model1.simulate_many([theta1] * len(sig_seeds), list(sig_seeds))
        r_base = rg.residuals(rg.mean_features([block_features(case1, s) for s in base_sims]))
        for e in candidates_fx:
            probe = _effect_probe(e, case.card, measured, opts)
            log(f"[diagnose] signature of {e.name}: {', '.join(f'{k}={v}' for k, v in probe.items())} at seeds "
                f"{sig_seeds}")
            pt = dict(theta1, **probe)
            try:
                fe, _, sims_e = evaluate_at(model1, case1, pt, sig_seeds)
            except LabInputError as exc:
                candidates.append({"effect": e.name, "score": 0.0, "gap_after": None, "status": "failed",
                                   "note": f"the probe card is invalid: {exc}"})
                continue
            if not all(_ok(s) for s in sims_e):
                candidates.append({"effect": e.name, "score": 0.0, "gap_after": None, "status": "failed",
                                   "note": "a signature simulation failed"})
                continue
            s_vec = rg.residuals(fe) - r_base
            sc = score_candidate(r1, s_vec, J, u1, w)
            on = e.on_values(case.card, measured, alpha=sc["alpha"])
            candidates.append({
                "effect": e.name, "score": round(sc["score"], 4), "gap_after": round(sc["predicted_gap"], 4),
                "gap_after_kind": "predicted", "status": "ranked", "linear_score": round(sc["score"], 4),
                "alpha": round(sc["alpha"], 4), "probe": probe,
                "estimate": {k: v for k, v in on.items() if k in {p.name for p in e.parameters}},
                "signature": {f.key: float(x) for f, x in zip(feats1, s_vec)},
                "signature_regions": rg.gap_of(s_vec, [f.region for f in feats1])["regions"],
                "existing_step": dict(zip(space1.names, sc["beta"])),
            })
            log(f"[diagnose]   {e.name}: linear score {sc['score']:.3f}, step {sc['alpha']:.3g} probe(s), "
                f"predicted gap {sc['predicted_gap']:.3g}")
        if screen and not explained:
            # the signature is linear around the calibrated point, where the existing parameters may have
            # compensated for the missing effect: score each candidate by a short recalibration too
            g_main = rg.excess_gap(block_features(case1, sims1[0]), sigma, 1)["overall"]
            for cand in candidates:
                if cand["status"] != "ranked":
                    continue
                e = fx.get_effect(cand["effect"])
                res = _recalibrate_with(e, cand, case, existing, theta1, measured, opts, store, jobs, log, counter,
                                        out, [case.seed], factory, budget=_screen_budget(e, existing, opts),
                                        stage="2-screen", sigma_ref=sigma)
                g = res["gap"]["overall"]
                cand["screen"] = {"gap": round(g, 4), "gap_calibrated_main_seed": round(g_main, 4),
                                  "raw_gap": round(res["raw_gap"]["overall"], 4),
                                  "points": res["summary"]["points"], "parameters": res["params"]}
                cand["score"] = round(max(0.0, 1.0 - (g / g_main) ** 2) if g_main > 0 else 0.0, 4)
                if e.is_off_at(res["params"]):
                    # the recalibration switched the effect off: its gain is the existing parameters' own
                    cand["screen"]["gain_without_effect"] = cand["score"]
                    cand["score"] = 0.0
                    cand["note"] = ("its screening recalibration switched it off (the gap fell by recalibrating "
                                    "the existing parameters alone)")
                cand["gap_after"] = round(g, 4)
                cand["gap_after_kind"] = "screened"
                log(f"[diagnose]   {e.name}: screening recalibration gap {g:.3g} (calibrated {g_main:.3g}): "
                    f"score {cand['score']:.3f}")
    candidates.sort(key=lambda c: -c["score"])

    # 4. add the best effect and recalibrate
    missing, explanation = None, ""
    final = {"params": theta1, "card": card1, "feats": feats1, "sims": sims1, "effect": None, "case": case1}
    tried = []
    if explained:
        explanation = (f"Recalibrating the existing parameters ({', '.join(space1.names) or 'none'}) explains the data "
                       f"within the DEM noise: " + ("every region's gap is within its noise gap" if
                                                    noise_check["all_within_noise"] else
                                                    "no feature differs by more than its noise threshold")
                       + f" (raw gap {raw_before['overall']:.3g}, noise gap {noise_check['noise_gap']:.3g}, gap beyond "
                       f"noise {gap_before['overall']:.3g}). No effect is missing.")
    else:
        eligible = [c for c in candidates if c["status"] == "ranked" and c["score"] >= min_score]
        for cand in eligible[:max_tries]:
            e = fx.get_effect(cand["effect"])
            res = _recalibrate_with(e, cand, case, existing, theta1, measured, opts, store, jobs, log, counter, out,
                                    seeds, factory, sigma_ref=sigma)
            tried.append(cand["effect"])
            cand.update(gap_after=round(res["gap"]["overall"], 4), gap_after_kind="recalibrated",
                        recalibrated=res["summary"], status="recalibrated")
            stages[f"calibrate_{e.name}"] = res["summary"]
            chk = rg.within_noise(res["feats"], res["sigma"], len(seeds))
            cand["noise_gap_after"] = round(chk["noise_gap"], 4)
            cut = res["gap"]["overall"] <= (1.0 - min_reduction) * gap_before["overall"]
            # and the model left is near its own noise on the raw measure (not many noise gaps off)
            near_noise = res["raw_gap"]["overall"] <= max_noise_ratio * chk["noise_gap"]
            cand["raw_gap_after"] = round(res["raw_gap"]["overall"], 4)
            present = not e.is_off_at(res["params"])
            if cut and near_noise and present:
                missing = e.name
                final = res
                cand["status"] = "accepted"
                break
            cand["status"] = "rejected"
            cand["note"] = "; ".join(
                ([] if cut else [f"the gap fell by {1 - res['gap']['overall'] / gap_before['overall']:.0%} only, "
                                 f"under the {min_reduction:.0%} required"])
                + ([] if near_noise else [f"the raw gap left ({res['raw_gap']['overall']:.3g}) is "
                                          f"{res['raw_gap']['overall'] / chk['noise_gap']:.1f} noise gaps, more than "
                                          f"{max_noise_ratio:g}: it does not explain the disagreement"])
                + ([] if present else ["the recalibration switched the effect off"]))
        if missing:
            c = next(c for c in candidates if c["effect"] == missing)
            explanation = (f"The calibrated model without new physics misses the data by more than the DEM noise "
                           f"(gap beyond noise {gap_before['overall']:.3g}; raw gap {raw_before['overall']:.3g} against "
                           f"a noise gap of {noise_check['noise_gap']:.3g}). "
                           f"The simulated signature of {missing} explains {c['score']:.0%} of that residual beyond what the "
                           f"existing parameters can do; with it added and recalibrated the gap beyond noise falls to "
                           f"{final['gap']['overall']:.3g} (raw {final['raw_gap']['overall']:.3g}).")
        elif not candidates:
            explanation = ("The calibrated model misses the data by more than the DEM noise, but the lab has no further "
                           "effect to add to this card (every registered effect is already on or unavailable).")
        elif not eligible:
            best = candidates[0]
            explanation = (f"The calibrated model misses the data by more than the DEM noise (gap beyond noise "
                           f"{gap_before['overall']:.3g}), but no candidate's simulated signature explains at least "
                           f"{min_score:.0%} of the residual (best: {best['effect']}, {best['score']:.0%}): none of the "
                           f"lab's effects is the missing physics, so none is named.")
        else:
            explanation = (f"The calibrated model misses the data by more than the DEM noise (gap beyond noise "
                           f"{gap_before['overall']:.3g}); the candidates {', '.join(tried)} were added and recalibrated "
                           f"but none reduced the gap by at least {min_reduction:.0%} to within {max_noise_ratio:g} "
                           f"noise gaps ("
                           + "; ".join(f"{c['effect']}: {c.get('note', '')}" for c in candidates if c["effect"] in tried)
                           + "): none of the lab's effects explains the disagreement, so none is named.")
    log(f"[diagnose] {'missing effect: ' + missing if missing else 'no missing effect named'}")
    if final.get("effect") is None:
        gap_after, raw_after = gap_before, raw_before
    else:
        gap_after, raw_after = final["gap"], final["raw_gap"]

    result = {
        "case": case, "options": opts, "out": out, "measured": measured, "seeds": seeds,
        "existing": [p.to_dict() for p in existing], "dropped": dropped, "theta1": theta1, "card1": card1,
        "feats_before": feats1, "sigma": sigma, "noise_check": noise_check, "gap_before": gap_before,
        "raw_gap_before": raw_before, "raw_gap_after": raw_after,
        "sims_before": sims1, "candidates": candidates, "missing_effect": missing, "explanation": explanation,
        "final": final, "gap_after": gap_after, "stages": stages, "jacobian": J.tolist(),
        "thresholds": {"min_score": min_score, "min_reduction": min_reduction, "max_noise_ratio": max_noise_ratio,
                       "max_tries": max_tries,
                       "z_noise": rg.Z_NOISE, "noise_floor": rg.NOISE_FLOOR},
        "counts": counter.totals(), "wall_time_s": round(time.perf_counter() - t0, 1), "store": store,
        "candidate_effects": [e.to_dict(case.card, measured) for e in candidates_fx],
    }
    write_outputs(result)
    return result


def _screen_budget(effect, existing, opts) -> int:
    """Points of a screening recalibration: the optimiser's start design (2 d + 1) and one batch of 2, so
    that the full recalibration, from the same start, proposes the same points first (reused)."""
    d = len(existing) + sum(1 for p in effect.parameters if p.free)
    return int(opts.get("budget_screen") or max(2 * d + 1, 4) + 2)


def _recalibrate_with(effect, cand, case, existing, theta1, measured, opts, store, jobs, log, counter, out, seeds,
                      factory=None, budget=None, stage="3-calibrate-with", sigma_ref=None):
    """Step 4 for one effect: its free parameters and the existing ones calibrated together (also the
    short screening recalibration of step 3, with ``budget`` and ``stage`` '2-screen'). Its ``gap`` is the
    gap beyond noise on the ruler ``sigma_ref`` (the calibrated model's noise) over ``seeds``, ``raw_gap`` the raw."""
    t0 = time.perf_counter()
    on = effect.on_values(case.card, measured, alpha=cand["alpha"])
    for k, v in (opts.get("probe") or {}).items():
        p = next((p for p in effect.parameters if p.name == k and not p.free), None)
        if p is not None:
            on[k] = float(v)
    free_names = [p.name for p in effect.parameters if p.free]
    card_on = case.card.with_values(**{k: v for k, v in on.items() if k not in free_names})
    params = []
    # the start: the ranking's linear prediction, the effect at its estimate *and* the existing parameters
    # stepped as the linearised fit moved them (their compensation for the missing effect undone); the
    # calibrated values with the effect at its estimate are the design's second point
    step = cand.get("existing_step") or {}
    for p in existing:
        u = p.to_unit(min(p.upper, max(p.lower, float(theta1[p.name])))) + float(step.get(p.name, 0.0))
        params.append(dataclasses.replace(p, start=p.from_unit(min(1.0, max(0.0, u)))))
    for p in effect.parameters:
        if p.free:
            params.append(FreeParameter(p.name, p.lower, p.upper, p.scale, p.clip(float(on[p.name]))))
    unstepped = {p.name: p.start for p in params}
    unstepped.update({p.name: min(p.upper, max(p.lower, float(theta1[p.name]))) for p in existing})
    d = len(params)
    budget = int(budget or opts.get("budget_effect") or (6 + 4 * d))
    # the screening and the full recalibration share the start design: same initial_points
    # recalibration_replicates: each point on that many packings (seed, seed + 1000, ...), the features
    # averaged, so that the recalibration does not fit the main packing's own scatter
    reps = int(opts.get("recalibration_replicates") or 1)
    case_e = dataclasses.replace(case, card=card_on, parameters=params, store=store,
                                 seeds=[s for s in seeds if s != case.seed],
                                 initial_points=case.initial_points or max(2 * d + 1, 4), replicates=reps)
    model = counter.add((factory or RecordingModel)(case_e, store, jobs=jobs, log=log))
    log(f"[diagnose] adding {effect.name}: calibrating {', '.join(p.name for p in params)} together "
        f"(start {', '.join(f'{p.name}={p.start:.4g}' for p in params)}), budget {budget} points")
    objective = str(opts.get("recalibration_objective", "calibration"))
    cal = calibrate(case_e, os.path.join(out, f"{stage}-{effect.name}"), store=store, jobs=jobs,
                    budget=budget, log=log, model=model, design=[unstepped], design_radius=DESIGN_RADIUS,
                    restarts=0,  # a local recalibration around a trusted estimate
                    evaluator=gap_evaluator(case_e) if objective == "gap" else None)
    theta = {k: v["calibrated"] for k, v in cal["parameters"].items()}
    chosen_by = "the calibration's answer (its objective)"
    if reps > 1 and sigma_ref is not None:
        # on replicated packings the answer is the evaluated point with the smallest gap beyond noise over
        # them: the calibration objective weighs every feature, most of it packing scatter on small specimens
        pick = _smallest_gap_point(model, case_e, sigma_ref, theta)
        if pick is not None:
            theta = pick[1]
            chosen_by = (f"the smallest gap beyond noise over the {reps} packings of each point ({pick[0]:.4g}; "
                         f"ties to the smaller raw gap, {pick[2]:.4g})")
            log(f"[diagnose] {effect.name}: answer by the gap beyond noise over {reps} packings: "
                f"{', '.join(f'{k}={v:.4g}' for k, v in theta.items())} ({pick[0]:.4g})")
    feats, sigma, sims = evaluate_at(model, case_e, theta, seeds)
    raw = rg.gap(feats)
    g = rg.excess_gap(feats, sigma if sigma_ref is None else sigma_ref, len(seeds))
    added = {p.name: (theta[p.name] if p.free else float(card_on[p.name])) for p in effect.parameters}
    added.update({k: v for k, v in effect.switch.items()})
    summary = {"effect": effect.name, "parameters": cal["parameters"], "objective": cal["objective"],
               "points": cal["evaluations"]["points"], "budget": budget, "stop_reason": cal["evaluations"]["stop_reason"],
               "gap": g, "raw_gap": raw, "added_parameters": added, "chosen_by": chosen_by,
               "objective_kind": objective, "wall_time_s": round(time.perf_counter() - t0, 1),
               "fixed_effect_parameters": {p.name: float(card_on[p.name]) for p in effect.parameters if not p.free}}
    log(f"[diagnose] with {effect.name}: gap {g['overall']:.4g} beyond noise (raw {raw['overall']:.4g}); "
        f"{', '.join(f'{k}={v:.4g}' for k, v in theta.items())}")
    return {"params": theta, "card": case_e.start_card.with_values(**theta), "feats": feats, "sims": sims,
            "sigma": sigma, "effect": effect.name, "case": case_e, "gap": g, "raw_gap": raw, "summary": summary,
            "added": added}


def _smallest_gap_point(model, case_e, sigma_ref, theta):
    """(gap, params, raw gap) of the point the recalibration evaluated at every replicate packing with the smallest
    gap beyond noise of its mean features (ruler ``sigma_ref``), ties broken by the smaller raw gap; None when no
    point has all its packings."""
    from ..calibration.calibrate import replicate_seeds
    reps = replicate_seeds(case_e)
    per_point = {}
    for params, seed, curves in getattr(model, "record", []):
        if seed in reps and set(params) == set(theta):
            per_point.setdefault(tuple(sorted(params.items())), {})[seed] = curves
    best = None
    for key, runs in per_point.items():
        if len(runs) < len(reps) or not all(_ok(c) for c in runs.values()):
            continue
        feats = rg.mean_features([block_features(case_e, runs[s]) for s in reps])
        # ties (several points within the noise everywhere: gap beyond noise 0) go to the smaller raw gap
        rank = (rg.excess_gap(feats, sigma_ref, len(reps))["overall"], rg.gap(feats)["overall"])
        if best is None or rank < best[0]:
            best = (rank, {k: float(v) for k, v in key})
    return None if best is None else (best[0][0], best[1], best[0][1])


def copy_result(result):  # pragma: no cover - convenience for interactive use
    return copy.copy(result)


def gaps_at_points(case_path, points: list, store: str | None = None, jobs: int | None = None, log=print,
                   model_factory=None) -> list:
    """Raw gap and gap beyond noise of several parameter sets against a diagnosis case's data, all on the
    ruler (noise sigma) of the first. ``points``: dicts {name, params, seeds}. For a hidden-effect case, the
    true card among them gives the floor any diagnosis can reach on that specimen (docs/diagnosis.md)."""
    case, _opts, _raw = load_diagnosis_case(case_path)
    store = store or case.store
    if not store:
        raise LabInputError(str(case_path), "store", "gaps_at_points needs a store directory (the case's or given)")
    model = (model_factory or RecordingModel)(case, store, jobs=jobs, log=log)
    out, ruler = [], None
    for pt in points:
        feats, sigma, _ = evaluate_at(model, case, dict(pt["params"]), list(pt["seeds"]))
        ruler = sigma if ruler is None else ruler
        ex = rg.excess_gap(feats, ruler, len(pt["seeds"]))
        raw = rg.gap(feats)
        out.append({"name": pt["name"], "params": dict(pt["params"]), "seeds": list(pt["seeds"]),
                    "raw_gap": raw["overall"], "raw_gap_regions": raw["regions"],
                    "gap_beyond_noise": ex["overall"], "gap_beyond_noise_regions": ex["regions"]})
    return out
