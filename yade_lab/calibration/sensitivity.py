"""Sensitivity of the simulated features to card parameters: one-at-a-time sweeps and Morris screening.

The quantities are the objective's features (objective.py) of every measured condition, each as
its simulated value divided by the feature's measured scale (so 1.0 = the measured value, and
effects read as fractions of the measured value), plus the objective J itself. Parameters move in
unit coordinates of their bounds (log10 for log-scaled ones), so effects of different parameters
compare directly: "the change of the feature over the parameter's whole range".

* ``oat`` (the papers' method): each parameter alone at ``levels`` (5) evenly spaced values of
  its range, the others at the card's value. Index per (parameter, quantity): ``effect`` = max - min
  over the sweep and ``slope`` = least-squares d quantity / d u.
* ``morris``: elementary effects of Morris (1991) by SALib (``SALib.sample.morris`` for the design,
  ``SALib.analyze.morris`` for the indices; installed by ``make setup`` without its dependencies, so
  Debian's numpy stays the only one: ``yade_lab/thirdparty.py``) on ``trajectories`` (r = 4) random
  one-at-a-time trajectories over a ``levels``-level grid (p = 4, jump Delta = p / (2 (p - 1))) of the
  unit box: EE_i = (y(x + Delta e_i) - y(x)) / Delta; indices mu (mean EE), mu* (mean |EE|, Campolongo
  et al. 2007), sigma (standard deviation: interaction / non-linearity) and mu*_conf (bootstrap 95 %
  half-width). Cost r (d + 1) points.

Outputs in ``out``: ``sensitivity.json`` (settings, points, the index table per condition feature
and aggregated per feature name), ``sensitivity.csv`` (the aggregated table), plots
(``oat.png`` and ``oat-curves-<parameter>.png`` or ``morris.png``).
"""
from __future__ import annotations

import csv
import os
import time

import numpy as np

from ..fileio import atomic_write_json
from . import defaults
from . import objective as obj
from .case import FreeParameter
from .model import LabModel
from .optimize import Space
from .plots import plot_fit, plot_morris, plot_oat
from ..thirdparty import salib


def sensitivity_space(case) -> Space:
    names = case.sensitivity.get("parameters") or [p.name for p in case.parameters]
    params = []
    by_name = {p.name: p for p in case.parameters}
    for n in names:
        if n in by_name:
            params.append(by_name[n])
            continue
        lo, hi, scale = defaults.DEFAULT_BOUNDS[n]
        v = float(case.start_card[n])
        params.append(FreeParameter(n, lo, hi, scale, min(hi, max(lo, v))))
    return Space(params)


def oat_design(space: Space, levels: int) -> list:
    base = space.to_unit({p.name: p.start for p in space.parameters})
    design = [("base", None, base)]
    for i, p in enumerate(space.parameters):
        for u in np.linspace(0.0, 1.0, levels):
            x = base.copy()
            x[i] = u
            design.append(("oat", p.name, space.round(x)))
    return design


def morris_design(d: int, trajectories: int, levels: int, seed: int) -> np.ndarray:
    """Morris one-at-a-time trajectories over the unit box by SALib (``SALib.sample.morris.sample``):
    an array (trajectories x (d + 1), d) of points on a ``levels``-level grid, each trajectory moving
    every parameter once by the jump levels / (2 (levels - 1))."""
    sample, _ = salib()
    return np.asarray(sample.sample(_unit_problem(d), trajectories, num_levels=levels, seed=seed), float)


def morris_indices(X: np.ndarray, Y: np.ndarray, levels: int, seed: int) -> dict:
    """SALib's Morris analysis (``SALib.analyze.morris.analyze``) of every column of ``Y`` (n_points x
    n_quantities) over the design ``X``: {'mu', 'mu_star', 'sigma', 'mu_star_conf'}, arrays (d, n_quantities),
    elementary effects per unit of the unit box; mu_star_conf is SALib's bootstrap 95 % half-width. A column
    with a failed point (NaN) gives NaN indices."""
    _, analyze = salib()
    X = np.asarray(X, float)
    Y = np.asarray(Y, float)
    d = X.shape[1]
    out = {k: np.full((d, Y.shape[1]), np.nan) for k in ("mu", "mu_star", "sigma", "mu_star_conf")}
    for m in range(Y.shape[1]):
        if not np.all(np.isfinite(Y[:, m])):
            continue
        res = analyze.analyze(_unit_problem(d), X, Y[:, m], num_levels=levels, conf_level=0.95, seed=seed,
                              print_to_console=False)
        for k in out:
            out[k][:, m] = np.asarray(res[k], float)
    return out


def _unit_problem(d: int) -> dict:
    return {"num_vars": d, "names": [f"u{i}" for i in range(d)], "bounds": [[0.0, 1.0]] * d}


def _quantities(ev: obj.Evaluation) -> dict:
    q = {}
    for f, key in zip(ev.features, ev.names):
        if not f.signed:
            q[key] = f.simulated
        else:
            q[key] = None if f.simulated is None else float(f.simulated) / f.scale
    q["objective"] = ev.value
    return q


def _feature_of(key):
    return "objective" if key == "objective" else key.split(":", 1)[1].split("@")[0]


def sensitivity(case, out: str, method: str | None = None, store: str | None = None, jobs: int | None = None,
                log=print, model=None) -> dict:
    t0 = time.perf_counter()
    method = method or case.sensitivity.get("method", "oat")
    os.makedirs(out, exist_ok=True)
    store = store or case.store or os.path.join(out, "points")
    model = model or LabModel(case, store, jobs=jobs, log=log)
    space = sensitivity_space(case)
    levels = case.sensitivity.get("levels", 5 if method == "oat" else 4)
    measured = case.measured
    if method == "oat":
        design = oat_design(space, levels)
        units = [u for _, _, u in design]
    else:
        X = morris_design(space.dim, case.sensitivity.get("trajectories", 4), levels, case.seed)
        units = [space.round(u) for u in X]
    points = [space.from_unit(u) for u in units]
    log(f"[sensitivity] {method}: {len(points)} points over {', '.join(space.names)} ({len(measured)} condition(s) "
        f"each); store {store}")
    sims = model.simulate_many(points)
    evs = [obj.evaluate(measured, s, case.weights, model.blocks) for s in sims]
    quants = [_quantities(e) for e in evs]
    keys = list(quants[0])
    wanted = case.sensitivity.get("features")
    if wanted:
        keys = [k for k in keys if _feature_of(k) in wanted or k == "objective"]
    Y = np.array([[np.nan if q.get(k) is None else q[k] for k in keys] for q in quants], float)
    table = []
    plots = []
    if method == "oat":
        rows = []
        for (kind, pname, u), q in zip(design, quants):
            if kind == "oat":
                rows.append({"parameter": pname, "u": float(u[space.names.index(pname)]),
                             "value": space.from_unit(u)[pname], "quantities": {k: q.get(k) for k in keys}})
        for p in space.names:
            sel = [r for r in rows if r["parameter"] == p]
            us = np.array([r["u"] for r in sel])
            for k in keys:
                ys = np.array([np.nan if r["quantities"][k] is None else r["quantities"][k] for r in sel], float)
                ok = np.isfinite(ys)
                eff = float(np.nanmax(ys) - np.nanmin(ys)) if ok.any() else None
                slope = float(np.polyfit(us[ok], ys[ok], 1)[0]) if ok.sum() >= 2 else None
                table.append({"parameter": p, "quantity": k, "feature": _feature_of(k), "effect": eff, "slope": slope})
        agg = _aggregate(table, ("effect", "slope"))
        feats = sorted({r["feature"] for r in agg})
        plot_rows = [{"parameter": r["parameter"], "u": r["u"],
                      "features": {f: _mean([v for k, v in r["quantities"].items() if _feature_of(k) == f])
                                   for f in feats}} for r in rows]
        plots.append(plot_oat(plot_rows, os.path.join(out, "oat.png"), feats))
        a, b, _ = model.blocks[0]
        for p in space.names:
            curves = {}
            for (kind, pname, u), s in zip(design, sims):
                if pname == p:
                    curves[f"{p}={space.from_unit(u)[p]:.3g}"] = s[a:b]
            plots.append(plot_fit(measured[a:b], curves, os.path.join(out, f"oat-curves-{p}.png"),
                                  title=f"one-at-a-time: {p}"))
        result_points = rows
    else:
        idx = morris_indices(np.array(units), Y, levels, case.seed)
        for j, p in enumerate(space.names):
            for m, k in enumerate(keys):
                table.append({"parameter": p, "quantity": k, "feature": _feature_of(k),
                              **{f: (None if not np.isfinite(idx[f][j, m]) else float(idx[f][j, m]))
                                 for f in ("mu", "mu_star", "sigma", "mu_star_conf")}})
        agg = _aggregate(table, ("mu", "mu_star", "sigma", "mu_star_conf"))
        feats = sorted({r["feature"] for r in agg})
        plots.append(plot_morris(agg, os.path.join(out, "morris.png"), feats))
        result_points = [{"u": [float(x) for x in u], "values": p, "quantities": q}
                         for u, p, q in zip(units, points, quants)]
    with open(os.path.join(out, "sensitivity.csv"), "w", newline="") as fh:
        cols = ["parameter", "feature"] + (["effect", "slope"] if method == "oat"
                                           else ["mu", "mu_star", "sigma", "mu_star_conf"])
        wr = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        wr.writeheader()
        for r in agg:
            wr.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    counts = model.counts() if hasattr(model, "counts") else {}
    summary = {"method": method, "parameters": [p.to_dict() for p in space.parameters], "levels": levels,
               "trajectories": case.sensitivity.get("trajectories", 4) if method == "morris" else None,
               "quantity_definition": "simulated feature / measured scale (1 = measured); 'objective' is J",
               "index_definition": ("effect = max - min over the sweep, slope = d quantity / d u (u: 0..1 over the bounds)"
                                    if method == "oat" else "Morris elementary effects per unit u (SALib 1.4.7, "
                                                            "SALib.sample.morris / SALib.analyze.morris): mu, mu* = "
                                                            "mean |EE|, sigma, mu*_conf = bootstrap 95 % half-width"),
               "table": agg, "table_per_condition": table, "points": result_points,
               "evaluations": {"points": len(points), **counts}, "plots": plots,
               "wall_time_s": round(time.perf_counter() - t0, 2)}
    from .calibrate import _clean
    atomic_write_json(os.path.join(out, "sensitivity.json"), _clean(summary))
    log(f"[sensitivity] {method}: {len(points)} points, {counts.get('points_simulated', '?')} simulated, "
        f"{counts.get('points_reused', '?')} reused, {summary['wall_time_s']:.0f} s")
    for r in agg:
        if r["feature"] != "objective":
            log("  " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()))
    log(f"[sensitivity] results: {os.path.abspath(out)} (sensitivity.json, sensitivity.csv, *.png)")
    return summary


def _mean(vals):
    v = [x for x in vals if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def _aggregate(table, fields):
    out = []
    for p in dict.fromkeys(r["parameter"] for r in table):
        for f in dict.fromkeys(r["feature"] for r in table):
            sel = [r for r in table if r["parameter"] == p and r["feature"] == f]
            if not sel:
                continue
            row = {"parameter": p, "feature": f}
            for k in fields:
                vals = [r[k] for r in sel if r[k] is not None]
                if k in ("effect", "mu_star", "sigma", "mu_star_conf"):
                    vals = [abs(v) for v in vals]
                row[k] = float(np.mean(vals)) if vals else None
            out.append(row)
    return out
