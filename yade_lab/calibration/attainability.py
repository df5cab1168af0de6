"""Can any parameter point reach the measured points? The strength-envelope shape bound.

Pure functions on arrays and ``objective.Evaluation`` objects; no YADE.

A case that gives one strength per test condition (the rockfill strengths at 5 % shear strain of seed 000
Table 4, at 50, 75 and 100 kPa) asks the model for a strength *envelope* s(sigma) through the measured points.
The calibrated parameters move the envelope's level and slope. Whether they can also bend it is a question
the evaluated points answer: each simulated series (one card, one packing, every condition) has a *shape*,
its relative deviation from its own least-squares straight line in sigma,

    delta_i = s_i / (a + b sigma_i) - 1,

and the measured points have theirs. If the model's shape does not depend on the parameters (tested by a
linear regression of delta on the unit parameters over all series), the best any parameter point can do is
the best envelope of the model's shape with a free level and slope, i.e. the smallest possible largest
relative error (a Chebyshev fit, a linear programme in (a, b, h)):

    h* = min_{a, b} max_i |(a + b sigma_i)(1 + delta_i) - m_i| / m_i.

``h*`` is a floor for the largest relative error of any calibration of these parameters (at the size and
noise of the series it is measured from); its uncertainty comes from a bootstrap over the series. With three
conditions the shape has one degree of freedom, the midpoint's bend: concave (delta at the middle > 0) or
convex. docs/calibration.md ("Attainability") gives the rockfill numbers.
"""
from __future__ import annotations

import math

import numpy as np

#: metadata key of each curve kind's condition stress (kPa)
STRESS_KEYS = ("normal_stress_kpa", "confining_stress_kpa", "mean_stress_kpa")


def condition_stress(curve) -> float | None:
    """The condition's stress (kPa) from a measured curve's metadata, or None."""
    for k in STRESS_KEYS:
        v = curve.metadata.get(k)
        if v is not None:
            return float(v)
    return None


def line_shape(stress, values) -> np.ndarray:
    """Relative deviations of ``values`` from their own least-squares straight line in ``stress``."""
    s = np.asarray(stress, float)
    v = np.asarray(values, float)
    if s.shape != v.shape or s.size < 3 or np.unique(s).size < 3:
        raise ValueError("a shape needs at least three distinct stresses and one value per stress")
    b, a = np.polyfit(s, v, 1)
    return v / (a + b * s) - 1.0


def minimax_line_error(stress, measured, shape=None) -> dict:
    """Smallest largest relative error ``h`` of any envelope (a + b sigma)(1 + shape) to ``measured``.

    ``shape`` None: a straight line. Returns h, the envelope's values, a and b. Linear programme
    (scipy's HiGHS): minimise h subject to |(a + b sigma_i)(1 + delta_i) - m_i| <= h |m_i|."""
    from scipy.optimize import linprog
    s = np.asarray(stress, float)
    m = np.asarray(measured, float)
    d = np.zeros_like(s) if shape is None else np.asarray(shape, float)
    if not (s.shape == m.shape == d.shape) or s.size < 2:
        raise ValueError("stress, measured and shape need one value per condition, at least two")
    g = 1.0 + d
    am = np.abs(m)
    # variables x = (a, b, h); rows: +(a g + b s g) - h |m| <= m and -(a g + b s g) - h |m| <= -m
    A = np.vstack([np.column_stack([g, s * g, -am]), np.column_stack([-g, -s * g, -am])])
    ub = np.concatenate([m, -m])
    res = linprog(c=[0.0, 0.0, 1.0], A_ub=A, b_ub=ub, bounds=[(None, None), (None, None), (0, None)],
                  method="highs")
    if not res.success:
        raise RuntimeError(f"minimax fit failed: {res.message}")
    a, b, h = (float(x) for x in res.x)
    return {"max_relative_error": h, "values": ((a + b * s) * g).tolist(), "a": a, "b": b}


def envelope_attainability(stress, measured, simulated, units=None, target: float | None = None,
                           n_boot: int = 2000, seed: int = 0) -> dict:
    """The envelope-shape floor of the largest relative error, from simulated series.

    ``stress`` (n,) the conditions' stresses (kPa), ``measured`` (n,) the measured values, ``simulated``
    (k, n) one row per simulated series (one card and packing); ``units`` (k, d) optional, the series'
    parameters in the unit box, for the shape's sensitivity (regression of the shape at the middle
    condition on the parameters; only with at least 2 (d + 1) distinct parameter points). ``target``: an
    optional largest relative error to judge against the floor's 95 % interval.
    """
    s = np.asarray(stress, float)
    m = np.asarray(measured, float)
    S = np.atleast_2d(np.asarray(simulated, float))
    order = np.argsort(s)
    s, m, S = s[order], m[order], S[:, order]
    ok = np.all(np.isfinite(S), axis=1)
    S = S[ok]
    k = S.shape[0]
    if k < 2:
        raise ValueError("the shape study needs at least two complete simulated series")
    shapes = np.array([line_shape(s, row) for row in S])
    mean = shapes.mean(axis=0)
    sem = shapes.std(axis=0, ddof=1) / math.sqrt(k)
    floor = minimax_line_error(s, m, mean)
    rng = np.random.default_rng(seed)
    boot = np.array([minimax_line_error(s, m, shapes[rng.integers(0, k, k)].mean(axis=0))["max_relative_error"]
                     for _ in range(n_boot)])
    mid = int(np.argmin(np.abs(s - np.median(s))))
    out = {
        "stresses_kpa": s.tolist(),
        "measured": m.tolist(),
        "measured_shape": line_shape(s, m).tolist(),
        "series": int(k),
        "model_shape_mean": mean.tolist(),
        "model_shape_sem": sem.tolist(),
        "model_shape_std": shapes.std(axis=0, ddof=1).tolist(),
        "straight_line_floor": minimax_line_error(s, m)["max_relative_error"],
        "floor": floor["max_relative_error"],
        "floor_envelope": floor["values"],
        "floor_interval_95": [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))],
        "method": "Chebyshev (minimax) fit of (a + b sigma)(1 + model shape) to the measured points; shape = "
                  "relative deviation from each series' own least-squares line, mean over the series; "
                  f"95 % interval by bootstrap over the series ({n_boot} resamples)",
    }
    if units is not None:
        U = np.asarray(units, float)[ok]
        distinct = len({tuple(np.round(row, 9)) for row in U})
        if U.shape[0] == k and distinct >= 2 * (U.shape[1] + 1):   # else too few cards to regress on
            A = np.column_stack([np.ones(k), U - U.mean(axis=0)])
            y = shapes[:, mid]
            coef, *_ = np.linalg.lstsq(A, y, rcond=None)
            resid = y - A @ coef
            dof = k - A.shape[1]
            cov = np.linalg.pinv(A.T @ A) * float(resid @ resid) / dof
            se = np.sqrt(np.maximum(np.diag(cov), 0.0))
            # change of the middle shape across each parameter's whole range, and its standard error
            out["shape_sensitivity"] = {"condition_stress_kpa": float(s[mid]),
                                        "per_unit_range": coef[1:].tolist(), "std_error": se[1:].tolist(),
                                        "depends_on_parameters": bool(np.any(np.abs(coef[1:]) > 2 * se[1:]))}
    if target is not None:
        lo = out["floor_interval_95"][0]
        out["target"] = float(target)
        out["target_attainable"] = bool(lo <= target)
    return out


def point_groups(measured: list, evaluations: list) -> list:
    """Group the sparse ``points`` features of several evaluations by strain: one group per strain that
    three or more conditions with distinct stresses share. Returns [(x, stresses, measured values, simulated
    rows, evaluation indices)]: one row (n values) per evaluation whose features at that strain are all
    simulated, and the index of that evaluation."""
    stress_of = {}
    from .objective import condition_label
    for c in measured:
        st = condition_stress(c)
        if st is not None:
            stress_of[condition_label(c)] = st
    groups = {}
    for i, ev in enumerate(evaluations):
        for f in ev.features:
            if f.name != "points" or f.x is None or f.condition not in stress_of:
                continue
            g = groups.setdefault(round(f.x, 12), {})
            g.setdefault(f.condition, {})[i] = (f.measured, f.simulated)
    out = []
    for x, conds in sorted(groups.items()):
        labels = sorted(conds, key=lambda c: stress_of[c])
        st = [stress_of[c] for c in labels]
        if len(set(st)) < 3:
            continue
        meas = [next(iter(conds[c].values()))[0] for c in labels]
        rows = []
        for i in range(len(evaluations)):
            vals = [conds[c].get(i, (None, None))[1] for c in labels]
            if all(v is not None and math.isfinite(v) for v in vals):
                rows.append((i, vals))
        out.append((x, st, meas, [r[1] for r in rows], [r[0] for r in rows]))
    return out


def attainability_of(measured: list, evaluations: list, units=None, target: float | None = None) -> list:
    """``envelope_attainability`` of every strain group of sparse points (``point_groups``); [] if none."""
    res = []
    for x, st, meas, rows, idx in point_groups(measured, evaluations):
        if len(rows) < 2:
            continue
        U = None if units is None else np.asarray(units, float)[idx]
        r = envelope_attainability(st, meas, rows, units=U, target=target)
        r["strain"] = x
        res.append(r)
    return res
