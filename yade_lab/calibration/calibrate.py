"""``calibrate(case, out)``: fit the case's free card parameters to its measured data.

Steps: the optimiser (optimize.py) on the objective (objective.py) of the lab model (model.py);
then the calibrated point again at the case's extra packing ``seeds`` (the noise estimate); then
the parameter uncertainty from the local curvature of the fitted response surfaces scaled by that
noise (``optimize.parameter_covariance``); then the outputs in ``out``:

* ``material-calibrated.yaml``: the calibrated card (``cards.dump_card``);
* ``calibration.json``: parameters (start, calibrated, standard deviation, 95 % interval, bounds),
  objective before (start point) and after (calibrated point: main seed, and mean / spread over
  the seeds), features before and after, evaluations spent and reused, wall time, stop reason;
* ``points.csv``: every evaluated point and its objective;
* ``fit-<experiment>.png`` (measured, before, after) and ``history.png``.
"""
from __future__ import annotations

import csv
import json
import math
import os
import time

import numpy as np

from ..cards import dump_card
from ..fileio import atomic_write_json
from . import objective as obj
from .model import LabModel
from .optimize import Space, optimize, parameter_covariance
from .plots import plot_fit, plot_history


def calibrate(case, out: str, store: str | None = None, jobs: int | None = None, budget: int | None = None,
              log=print, model=None, refine_model=None, design=None, design_radius: float | None = None,
              restarts: int | None = None, evaluator=None) -> dict:
    """``design`` (list of parameter dicts) and ``design_radius`` shape the optimiser's start design
    (``optimize.start_design``; default: the start point and a Latin hypercube over the whole box);
    ``restarts`` overrides the case's (``optimize``, step 5). ``evaluator(measured, sims) ->
    objective.Evaluation`` replaces the case's objective (``objective.evaluate`` with its weights):
    the diagnosis minimises its own gap this way (``diagnosis.workflow.gap_evaluator``)."""
    t0 = time.perf_counter()
    os.makedirs(out, exist_ok=True)
    store = store or case.store or os.path.join(out, "points")
    model = model or LabModel(case, store, jobs=jobs, log=log)
    space = Space(case.parameters)
    measured = case.measured
    cache = {}

    def evaluate_points(points, seeds=None):
        sims = model.simulate_many(points, seeds)
        if evaluator is not None:
            evs = [evaluator(measured, s) for s in sims]
        else:
            evs = [obj.evaluate(measured, s, case.weights, model.blocks) for s in sims]
        return sims, evs

    reps = replicate_seeds(case)

    def evaluate(us):
        points = [space.from_unit(u) for u in us]
        if len(reps) == 1:
            sims, evs = evaluate_points(points)
        else:  # every point at each replicate packing seed, features averaged over them
            allp = [p for p in points for _ in reps]
            sims_all, evs_all = evaluate_points(allp, [r for _ in points for r in reps])
            k = len(reps)
            sims = [sims_all[i * k] for i in range(len(points))]
            evs = [average_evaluations(evs_all[i * k:(i + 1) * k]) for i in range(len(points))]
        for u, s, e in zip(us, sims, evs):
            cache[tuple(np.round(u, 12))] = (s, e)
        return [(e.residuals, e.weights, any(c is None for c in sim)) for e, sim in zip(evs, sims)]

    budget = budget or case.budget
    log(f"[calibrate] case {case.path}: {len(measured)} condition(s), free {', '.join(space.names)}"
        f"{'; fixed ' + ', '.join(f'{k}={v:g}' for k, v in case.fixed.items()) if case.fixed else ''}; "
        f"budget {budget} points, {model.jobs if hasattr(model, 'jobs') else 1} parallel job(s); store {store}")
    start_u = space.to_unit(case.start_values)
    res = optimize(evaluate, space, start_u, budget=budget, batch=case.batch, initial_points=case.initial_points,
                   tolerance=case.tolerance, seed=case.seed, log=log,
                   design=[space.to_unit(p) for p in design or []], design_radius=design_radius,
                   restarts=case.restarts if restarts is None else restarts)
    first, best = res.history[0], res.best_point
    sim_before, ev_before = cache[tuple(np.round(first["u"], 12))]
    sim_after, ev_after = cache[tuple(np.round(best["u"], 12))]
    best_params = space.from_unit(best["u"])

    # noise: the calibrated point at the extra packing seeds
    noise = {"seeds": [case.seed] + list(case.seeds)}
    evs = [ev_after]
    if case.seeds:
        log(f"[calibrate] noise: calibrated point at packing seeds {case.seeds}")
        _, extra = evaluate_points([best_params] * len(case.seeds), list(case.seeds))
        evs += extra
    Js = np.array([e.value for e in evs])
    noise.update(objective=[float(j) for j in Js], objective_mean=float(Js.mean()),
                 objective_std=float(Js.std(ddof=1)) if len(Js) > 1 else None,
                 objective_min=float(Js.min()), objective_max=float(Js.max()))
    R = np.array([e.residuals for e in evs])
    if len(evs) > 1:
        # the optimiser's residuals average len(reps) packings: their noise is the single-seed one / sqrt(reps)
        sigma = R.std(axis=0, ddof=1) / math.sqrt(len(reps))
        noise["residual_std_source"] = (f"sample standard deviation over {len(evs)} packing seeds"
                                        + (f", divided by sqrt({len(reps)}) replicates" if len(reps) > 1 else ""))
    else:
        sigma = _fit_scatter(res, best["u"])
        noise["residual_std_source"] = "no extra seeds: scatter of the evaluated points about the fitted surfaces"
    noise["residual_std"] = {n: float(s) for n, s in zip(ev_after.names, sigma)}

    # uncertainty from the local curvature of the fitted response surfaces
    sur = res.surrogate
    jac = sur.jacobian(best["u"])
    cov_u, cov, ident = parameter_covariance(jac, ev_after.weights, sigma, space.scale(best["u"]))
    params_out = {}
    for i, p in enumerate(space.parameters):
        sd = float(math.sqrt(max(cov[i, i], 0.0))) if ident[i] else None
        sd_u = float(math.sqrt(max(cov_u[i, i], 0.0))) if ident[i] else None
        entry = {"start": p.start, "calibrated": best_params[p.name], "std": sd, "bounds": [p.lower, p.upper],
                 "scale": p.scale, "identifiable": bool(ident[i])}
        if sd_u is not None:
            u = best["u"][i]
            entry["interval_95"] = [p.from_unit(max(0.0, u - 1.96 * sd_u)), p.from_unit(min(1.0, u + 1.96 * sd_u))]
            entry["at_bound"] = bool(u <= 1e-6 or u >= 1 - 1e-6)
        params_out[p.name] = entry
    corr = None
    if all(ident) and space.dim > 1:
        sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
        corr = (cov / np.outer(sd, sd)).round(4).tolist()

    # can any parameter point reach the measured sparse points? (the envelope-shape floor, attainability.py)
    att_evs = [e for _, e in cache.values()] + evs[1:]
    att_units = [np.array(u) for u in cache] + [best["u"]] * (len(evs) - 1)
    attain = {"calibration": _attainability(measured, att_evs, att_units, log, "calibration specimens")}

    refined = None
    if case.refine is not None:
        refined = refine(case, space, best["u"], jac, store, jobs, log, out, refine_model)
        attain["refinement"] = refined.pop("attainability")
        final_params = space.from_unit(refined["u"])
        for name, entry in params_out.items():
            entry["refined"] = final_params[name]
        refined.pop("u")
        quick_card = case.start_card.with_values(**best_params)
        dump_card(quick_card, os.path.join(out, "material-calibrated-quick.yaml"),
                  header=f"calibrated by yade-lab calibrate from {case.card_path} (before the refinement stage)\n"
                         f"case: {case.path}")
        best_params = final_params

    # outputs
    card = case.start_card.with_values(**best_params)
    card_path = os.path.join(out, "material-calibrated.yaml")
    header = (f"calibrated by yade-lab calibrate from {case.card_path}\ncase: {case.path}\n"
              f"objective J {ev_before.value:.4g} -> {ev_after.value:.4g} (mean over seeds {noise['objective_mean']:.4g})"
              + ("" if refined is None else " on the calibration specimens; refined at the larger size: J "
                 f"{refined['objective_before']:.4g} -> {refined['objective_after']:.4g}"))
    dump_card(card, card_path, header=header)
    plots = []
    for k, (a, b, _) in enumerate(model.blocks):
        name = case.blocks[k].experiment
        path = os.path.join(out, f"fit-{name}{'' if len(model.blocks) == 1 else f'-{k}'}.png")
        plots.append(plot_fit(measured[a:b], {"before": sim_before[a:b], "after": sim_after[a:b]}, path,
                              title=f"{name}: J {ev_before.value:.3g} -> {ev_after.value:.3g}"))
    plots.append(plot_history([h["objective"] for h in res.history], os.path.join(out, "history.png")))
    _write_points(os.path.join(out, "points.csv"), res, space)
    if refined is not None:
        plots.append(refined.pop("plot"))
    counts = model.counts() if hasattr(model, "counts") else {}
    summary = {
        "case": case.summary(),
        "parameters": params_out,
        "parameter_correlation": corr,
        "uncertainty_method": "Gauss-Newton curvature of the fitted response surfaces of the residuals at the "
                              "calibrated point, scaled by the seed-to-seed residual noise (sandwich covariance, "
                              "docs/calibration.md)",
        "objective": {"definition": getattr(evaluator, "definition", None)
                      or "weighted RMS of the normalised feature residuals (docs/calibration.md)",
                      "before": ev_before.value, "after": ev_after.value,
                      "after_mean_over_seeds": noise["objective_mean"],
                      "surrogate_after": sur.objective(best["u"])},
        "noise": noise,
        "features_before": [f.to_dict() for f in ev_before.features],
        "features_after": [f.to_dict() for f in ev_after.features],
        "evaluations": {"budget": budget, "points": len(res.history), "best_index": res.best,
                        "best_observed_index": res.best_observed,
                        "stop_reason": res.stop_reason, "noise_points": len(case.seeds),
                        "restarts": res.restarts,
                        "basins": [{"parameters": space.from_unit(b["center"]), "objective": b["objective"],
                                    "index": b["index"]} for b in res.basins], **counts},
        "material_out": card_path,
        "refine": refined,
        "attainability": attain,
        "plots": plots,
        "store": os.path.abspath(store),
        "wall_time_s": round(time.perf_counter() - t0, 2),
    }
    atomic_write_json(os.path.join(out, "calibration.json"), _clean(summary))
    spread = "" if noise["objective_std"] is None else f" +- {noise['objective_std']:.2g}"
    fitted = ", ".join(f"{k}={v['calibrated']:.4g}" + ("" if v["std"] is None else f" +- {v['std']:.2g}")
                       for k, v in params_out.items())
    log(f"[calibrate] done: J {ev_before.value:.4g} -> {ev_after.value:.4g} (seeds mean {noise['objective_mean']:.4g}"
        f"{spread}); {fitted}; {counts.get('points_simulated', '?')} point(s) simulated, "
        f"{counts.get('points_reused', '?')} reused; {summary['wall_time_s']:.0f} s")
    log(f"[calibrate] results: {os.path.abspath(out)} (calibration.json, material-calibrated.yaml, *.png)")
    return summary


def refine(case, space, u0, jac, store, jobs, log, out, model_factory=None) -> dict:
    """Refinement at the ``refine`` specimen size (output space mapping).

    The quick calibration's response surfaces give the Jacobian ``J = dr/du`` of the residuals; the
    larger specimens give the residuals ``r_full`` themselves. Each step solves the bounded weighted
    least-squares problem ``min ||W^1/2 (r_full + J du)||`` with ``|du_i| <= step_limit`` (scipy's
    ``lsq_linear``) and simulates ``u + du`` at the larger size; a step that does not lower J there
    is refused and the step limit halved. Stops when J <= ``refine.tolerance`` or after ``steps``.
    Returns the history and the final point ``u`` (the lowest J observed at the larger size).
    ``model_factory(case) -> model`` replaces the lab model of the larger size (tests).
    """
    import dataclasses
    from scipy.optimize import lsq_linear
    ref = case.refine
    fcase = dataclasses.replace(case, blocks=ref["blocks"], refine=None)
    fmodel = (model_factory(fcase) if model_factory is not None
              else LabModel(fcase, os.path.join(store, "refine"), jobs=jobs, log=log))
    measured = fcase.measured

    reps = [case.seed + 1000 * k for k in range(ref.get("replicates", 1))]

    packing_evs, packing_units = [], []

    def run(u):
        """Simulated curves (of the first packing) and the evaluation, averaged over the replicate packings."""
        p = space.from_unit(u)
        sims = fmodel.simulate_many([p] * len(reps), reps if len(reps) > 1 else None)
        evs = [obj.evaluate(measured, s, case.weights, fmodel.blocks) for s in sims]
        packing_evs.extend(evs)
        packing_units.extend([np.array(u, float)] * len(evs))
        return sims[0], (evs[0] if len(evs) == 1 else average_evaluations(evs))

    log(f"[calibrate] refine: calibrated point on the refinement specimens (sets {ref['sets']}, "
        f"quick {ref['quick']}, {len(reps)} packing(s) per point), at most {ref['steps']} step(s)")
    u = np.asarray(u0, float)
    sim, ev = run(u)
    first_sim = sim
    hist = [{"step": 0, "parameters": space.from_unit(u), "objective": ev.value, "accepted": True,
             "features": [f.to_dict() for f in ev.features]}]
    log(f"[calibrate] refine step 0: J {ev.value:.4g} at the larger size")
    limit = ref["step_limit"]
    for k in range(1, ref["steps"] + 1):
        if ev.value <= ref["tolerance"]:
            break
        r, w = ev.residuals, ev.weights
        if r.shape[0] != jac.shape[0]:
            log("[calibrate] refine: the feature sets of the two sizes differ; stopping")
            break
        sw = np.sqrt(w)
        lo = np.maximum(-limit, -u)
        hi = np.minimum(limit, 1.0 - u)
        du = lsq_linear(sw[:, None] * jac, -sw * r, bounds=(lo, hi + 1e-15)).x
        u_new = np.clip(u + du, 0.0, 1.0)
        sim_new, ev_new = run(u_new)
        accepted = ev_new.value < ev.value
        hist.append({"step": k, "parameters": space.from_unit(u_new), "objective": ev_new.value,
                     "predicted_objective": obj.objective_value(r + jac @ (u_new - u), w),
                     "accepted": bool(accepted), "features": [f.to_dict() for f in ev_new.features]})
        log(f"[calibrate] refine step {k}: J {ev.value:.4g} -> {ev_new.value:.4g} "
            f"({'accepted' if accepted else 'refused, step limit halved'})")
        # Broyden's rank-one update: the Jacobian learns the larger size's response along the step taken
        step = u_new - u
        if float(step @ step) > 1e-12 and ev_new.residuals.shape == r.shape:
            jac = jac + np.outer(ev_new.residuals - r - jac @ step, step) / float(step @ step)
        if accepted:
            u, sim, ev = u_new, sim_new, ev_new
        else:
            limit /= 2.0
    plot = plot_fit(measured, {"quick-calibrated": first_sim, "refined": sim}, os.path.join(out, "fit-refine.png"),
                    title=f"refinement size: J {hist[0]['objective']:.3g} -> {ev.value:.3g}")
    return {"u": u, "sets": ref["sets"], "quick": ref["quick"], "replicate_seeds": reps, "history": hist,
            "objective_before": hist[0]["objective"], "objective_after": ev.value,
            "method": "output space mapping: Gauss-Newton steps with the quick response surfaces' Jacobian, "
                      "Broyden-updated after each step, on the residuals simulated at the refinement size", **fmodel.counts(), "plot": plot,
            "attainability": _attainability(measured, packing_evs, packing_units, log, "refinement specimens")}


def _attainability(measured, evaluations, units, log, where) -> list:
    """``attainability.attainability_of`` with a log line per group; [] without sparse point groups."""
    from .attainability import attainability_of
    try:
        groups = attainability_of(measured, evaluations, units=units)
    except (ValueError, RuntimeError) as exc:
        log(f"[calibrate] attainability ({where}): not computed ({exc})")
        return []
    for g in groups:
        lo, hi = g["floor_interval_95"]
        dep = g.get("shape_sensitivity", {}).get("depends_on_parameters")
        head = (f"[calibrate] attainability ({where}, {g['series']} series, points at {g['strain']:g}): an envelope "
                f"of the model's mean shape misses the measured points by at least {g['floor']:.2%} (95 % "
                f"{lo:.2%}-{hi:.2%}; a straight line: {g['straight_line_floor']:.2%}); ")
        if dep:
            tail = "the shape depends on the parameters, so this is no bound for other parameter values"
        elif dep is None:
            tail = "too few distinct points to test whether the shape depends on the parameters"
        else:
            tail = "the shape does not measurably depend on the parameters: a floor for any calibration of them"
        log(head + tail)
    return groups


def replicate_seeds(case) -> list:
    """Packing seeds each optimiser point runs at: seed, seed + 1000, ... (case key ``replicates``)."""
    return [case.seed + 1000 * k for k in range(getattr(case, "replicates", 1) or 1)]


def average_evaluations(evs: list) -> obj.Evaluation:
    """Features of several packings of one point, the simulated values averaged (None if any is None)."""
    import copy
    feats = []
    for group in zip(*[e.features for e in evs]):
        f = copy.copy(group[0])
        vals = [g.simulated for g in group]
        f.simulated = None if any(v is None for v in vals) else float(np.mean(vals))
        feats.append(f)
    return obj.Evaluation(feats)


def _fit_scatter(res, u_best):
    U = np.array([h["u"] for h in res.history])
    R = np.array([h["residuals"] for h in res.history])
    pred = np.array([res.surrogate.residuals(u) for u in U])
    w = np.exp(-0.5 * np.sum((U - u_best) ** 2, axis=1) / res.surrogate.bandwidth ** 2)
    n_par = res.surrogate.coef.shape[0]
    dof = max(1.0, w.sum() - n_par)
    return np.sqrt(np.sum(w[:, None] * (R - pred) ** 2, axis=0) / dof)


def _write_points(path, res, space):
    with open(path, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["index", "batch"] + space.names + ["objective", "smoothed_objective"])
        for h in res.history:
            vals = space.from_unit(h["u"])
            sm = h.get("smoothed")
            wr.writerow([h["index"], h["batch"]] + [vals[n] for n in space.names] + [f"{h['objective']:.6g}",
                                                                                     "" if sm is None else f"{sm:.6g}"])


def _clean(obj_):
    if isinstance(obj_, dict):
        return {str(k): _clean(v) for k, v in obj_.items()}
    if isinstance(obj_, (list, tuple)):
        return [_clean(v) for v in obj_]
    if isinstance(obj_, np.ndarray):
        return _clean(obj_.tolist())
    if isinstance(obj_, (np.floating, float)):
        v = float(obj_)
        return v if math.isfinite(v) else None
    if isinstance(obj_, np.integer):
        return int(obj_)
    if isinstance(obj_, np.bool_):
        return bool(obj_)
    return obj_


def load_json(path):
    with open(path) as fh:
        return json.load(fh)
