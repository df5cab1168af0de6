"""An optimiser for noisy, expensive least-squares objectives: response surfaces in a trust region.

Why not a library optimiser: scipy's optimisers assume a smooth, cheap function (a finite-difference
gradient of a DEM objective measures its noise), and GrainLearning's iterative Bayesian filter spends
tens of samples per iteration, more than the lab's budgets of 12-40 points (the sensitivity's Morris
screening does use SALib, installed without its dependencies: ``yade_lab/thirdparty.py``). So this
module follows the response-surface methodology of DEM calibration, built on scipy and numpy:

1. **Design.** The starting point and a Latin hypercube (``scipy.stats.qmc.LatinHypercube``,
   seeded) of ``initial_points - 1`` points over the whole parameter box, in unit coordinates
   (log10 of the value for log-scaled parameters), evaluated together. A caller that trusts its
   start (the diagnosis' recalibration with an effect) may add given points and confine the
   hypercube to start +- ``design_radius`` (``start_design``).
2. **Response surfaces.** Every normalised residual r_k of the objective (objective.py) gets its
   own surface: a quadratic (linear while too few points are near) in the parameters, fitted by
   kernel-weighted least squares to all evaluated points, the kernel a Gaussian of width 2*Delta
   around the current best point (so the fit is local, and averages the DEM noise of nearby
   points instead of interpolating it). Residuals, not the objective, are modelled: each feature
   is close to linear in the parameters, where J^2 = sum w r^2 is not.
3. **Trust region.** The predicted objective sum_k w_k r_k(u)^2 / sum w is minimised (L-BFGS-B,
   several starts) inside the box ``center +- Delta``; a batch of ``batch`` points is evaluated
   together (in parallel through the runner): that minimiser, plus points scattered around it
   within Delta/2 that keep the local fit well posed. The ratio of actual to predicted improvement
   grows Delta (x2, at most 0.5, when > 0.75 and the step reached the border) or shrinks it (/2,
   when < 0.25).
4. **Stop** when the budget of points is spent, the best objective is at or below ``tolerance``,
   or Delta sits at its floor ``min_delta`` (0.04: below it DEM noise swamps the differences) for
   three batches without improvement.
5. **Restart.** A local search that converges (step 4's floor) with its best objective still above
   ``restart_above`` has found a basin that does not fit the data: while ``restarts`` remain and the
   budget allows a batch, the trust region restarts at Delta0 from a point outside every converged
   basin (farther than ``RESTART_EXCLUSION`` = 0.25 of the unit box from its centre): the batch holds
   the best evaluated point out there (its neighbourhood, if that point is already evaluated) and the
   minimiser of one quadratic surface fitted to all points (a global view, no kernel). The new local
   search centres on its own best point; the answer is chosen over all points as below.

The kernel width never falls below ``min_bandwidth`` (0.15 of the unit box), so the surfaces
always average several points' noise. The result is the evaluated point with the lowest mean
of its observed and its *smoothed* objective (the final fitted surfaces evaluated there) among the
points within two kernel widths of the best observation: the lowest observation alone favours a
lucky noise draw, the surfaces alone a point they happen to flatter. ``Surrogate.jacobian`` gives d r_k / d u at any point,
from which calibrate.py derives the parameter uncertainty (Gauss-Newton curvature of the fitted
surface scaled by the seed-to-seed noise of the residuals).

A point whose simulation failed (evaluate returns ``(residuals, weights, True)``) keeps its
penalty objective but is left out of the surfaces and of the choice of the result.

The optimiser sees only ``evaluate(list of unit points) -> list of (residuals, weights[, failed])``, so it
runs on any model; points are rounded by ``space.round`` before evaluation (stable spec hashes),
and the whole sequence is deterministic given the evaluations: a resumed run proposes the same
points again and finds them stored.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc


class Space:
    """Unit box of the free parameters (``case.FreeParameter``)."""

    def __init__(self, parameters: list):
        self.parameters = list(parameters)

    @property
    def names(self):
        return [p.name for p in self.parameters]

    @property
    def dim(self):
        return len(self.parameters)

    def to_unit(self, values: dict) -> np.ndarray:
        return np.array([p.to_unit(values[p.name]) for p in self.parameters], float)

    def from_unit(self, u) -> dict:
        return {p.name: p.from_unit(x) for p, x in zip(self.parameters, np.asarray(u, float))}

    def round(self, u) -> np.ndarray:
        return self.to_unit(self.from_unit(u))

    def scale(self, u) -> np.ndarray:
        """d(value)/du per parameter at u."""
        return np.array([p.dvalue_du(x) for p, x in zip(self.parameters, np.asarray(u, float))], float)


def _basis(U, center, quadratic):
    U = np.atleast_2d(U) - center
    cols = [np.ones(len(U))] + [U[:, i] for i in range(U.shape[1])]
    if quadratic:
        d = U.shape[1]
        cols += [U[:, i] * U[:, j] for i in range(d) for j in range(i, d)]
    return np.column_stack(cols)


def _basis_grad(u, center, quadratic):
    """d basis / d u: array (n_basis, d)."""
    x = np.asarray(u, float) - center
    d = len(x)
    rows = [np.zeros(d)] + [np.eye(d)[i] for i in range(d)]
    if quadratic:
        for i in range(d):
            for j in range(i, d):
                g = np.zeros(d)
                g[i] += x[j]
                g[j] += x[i]
                rows.append(g)
    return np.array(rows)


@dataclass
class Surrogate:
    """Kernel-weighted least-squares response surfaces of every residual."""

    center: np.ndarray
    coef: np.ndarray            # (n_basis, n_residuals)
    quadratic: bool
    weights: np.ndarray         # feature weights w_k
    n_points: int
    bandwidth: float

    def residuals(self, u) -> np.ndarray:
        return (_basis(u, self.center, self.quadratic) @ self.coef)[0]

    def objective(self, u) -> float:
        r = self.residuals(u)
        return float(math.sqrt(max(0.0, np.sum(self.weights * r * r) / self.weights.sum())))

    def f2(self, u) -> float:
        r = self.residuals(u)
        return float(np.sum(self.weights * r * r) / self.weights.sum())

    def jacobian(self, u) -> np.ndarray:
        """d r_k / d u_j, shape (n_residuals, d)."""
        return (_basis_grad(u, self.center, self.quadratic).T @ self.coef).T


def fit_surrogate(U, R, weights, center, bandwidth, ridge=1e-6) -> Surrogate:
    U, R = np.atleast_2d(np.asarray(U, float)), np.atleast_2d(np.asarray(R, float))
    d = U.shape[1]
    dist2 = np.sum((U - center) ** 2, axis=1)
    omega = np.exp(-0.5 * dist2 / bandwidth ** 2)
    near = int(np.sum(omega > 0.1))
    n_quad = 1 + d + d * (d + 1) // 2
    quadratic = near >= n_quad + 1
    A = _basis(U, center, quadratic)
    sw = np.sqrt(omega)[:, None]
    reg = ridge * np.eye(A.shape[1])
    reg[0, 0] = 0.0
    lhs = np.vstack([A * sw, reg])
    rhs = np.vstack([R * sw, np.zeros((A.shape[1], R.shape[1]))])
    coef, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    return Surrogate(np.asarray(center, float), coef, quadratic, np.asarray(weights, float), len(U), bandwidth)


@dataclass
class Result:
    history: list = field(default_factory=list)   # dicts: index, batch, u, residuals, objective
    best: int = 0
    best_observed: int = 0
    surrogate: Surrogate | None = None
    deltas: list = field(default_factory=list)
    stop_reason: str = ""
    basins: list = field(default_factory=list)    # converged local searches: center (u), objective, index
    restarts: int = 0                              # local searches started again elsewhere (step 5)

    @property
    def best_point(self) -> dict:
        return self.history[self.best]


def start_design(space: Space, start_u, n0: int, seed: int = 1, design=None, design_radius: float | None = None) -> list:
    """The optimiser's first batch: the start point, then the given ``design`` points (unit
    coordinates; duplicates dropped), then a Latin hypercube filling it up to ``n0`` points, over the
    whole unit box, or (``design_radius``) over the box start +- radius cut to [0, 1], for a
    recalibration that starts from an estimate it trusts."""
    d = space.dim
    pts = [space.round(start_u)]
    for u in design or []:
        u = space.round(np.clip(np.asarray(u, float), 0.0, 1.0))
        if len(pts) < n0 and all(np.max(np.abs(u - p)) >= 1e-6 for p in pts):
            pts.append(u)
    n_lhs = n0 - len(pts)
    if n_lhs > 0:
        lhs = qmc.LatinHypercube(d=d, seed=seed).random(n_lhs)
        if design_radius is not None:
            c = np.asarray(pts[0], float)
            lo, hi = np.maximum(0.0, c - design_radius), np.minimum(1.0, c + design_radius)
            lhs = lo + lhs * (hi - lo)
        pts += [space.round(u) for u in lhs]
    return pts


def optimize(evaluate, space: Space, start_u, budget: int, batch: int = 2, initial_points: int | None = None,
             tolerance: float = 0.0, seed: int = 1, delta0: float = 0.25, min_delta: float = 0.04,
             min_bandwidth: float = 0.15, log=print, design=None, design_radius: float | None = None,
             restarts: int = 0, restart_above: float | None = None) -> Result:
    """Minimise J over the unit box (see the module docstring); ``evaluate(list of u) -> list of
    (residuals array, weights array)``. ``design``, ``design_radius``: see ``start_design`` (default:
    the start point and a Latin hypercube over the whole box). ``restarts``: how many times a converged
    local search may restart elsewhere while its best objective exceeds ``restart_above`` (default
    4 x ``tolerance``); step 5 of the module docstring."""
    d = space.dim
    restart_above = 4.0 * tolerance if restart_above is None else restart_above
    rng = np.random.default_rng(seed)
    res = Result()
    n0 = initial_points or max(2 * d + 1, 4)
    n0 = max(1, min(n0, budget))
    design = start_design(space, start_u, n0, seed, design, design_radius)
    weights = None

    def run(points, batch_no):
        nonlocal weights
        out = evaluate(points)
        for u, item in zip(points, out):
            r, w = np.asarray(item[0], float), np.asarray(item[1], float)
            failed = bool(item[2]) if len(item) > 2 else False
            if weights is None:
                weights = w
            J = float(math.sqrt(np.sum(w * r * r) / w.sum())) if w.sum() > 0 else 0.0
            res.history.append({"index": len(res.history), "batch": batch_no, "u": np.asarray(u, float),
                                "residuals": r, "objective": J, "failed": failed})
        return [h["objective"] for h in res.history[-len(points):]]

    run(design, 0)
    res.best = int(np.argmin([h["objective"] for h in res.history]))
    delta = delta0
    res.deltas.append(delta)
    log(f"[calibrate] design: {len(design)} points, best J = {res.history[res.best]['objective']:.4g} at "
        f"{_fmt(space.from_unit(res.history[res.best]['u']))}")
    batch_no = 0
    stalls = 0
    local_start = 0  # history index where the current local search began (restarts move it)
    anchor = res.best  # the current local search's best point: the trust region's centre
    explored = [np.asarray(res.history[0]["u"], float)]  # points of the local searches (not the hypercube)
    walk_start = len(res.history)

    local_extra = []  # an evaluated point a restart starts from (it joins the new local search)

    def local_best():
        idx = list(range(local_start, len(res.history))) + local_extra
        return min(idx, key=lambda i: res.history[i]["objective"])

    while True:
        if res.history[res.best]["objective"] <= tolerance:
            res.stop_reason = f"objective {res.history[res.best]['objective']:.4g} <= tolerance {tolerance:g}"
            break
        if len(res.history) >= budget:
            res.stop_reason = f"budget of {budget} points spent"
            break
        best = res.history[anchor]
        fell_back = any(np.linalg.norm(best["u"] - b["center"]) <= RESTART_EXCLUSION for b in res.basins)
        if (delta <= min_delta and stalls >= 3) or fell_back:
            floor = (f"trust radius at its floor {min_delta:g} and {stalls} batches without improvement "
                     "(converged within the noise)")
            if fell_back:
                floor = "the restarted local search fell back into a converged basin"
            explored += [np.asarray(h["u"], float) for h in res.history[walk_start:]]
            res.basins.append({"center": np.asarray(best["u"], float), "objective": best["objective"],
                               "index": anchor, "delta": delta,
                               "members": sorted(set(range(local_start, len(res.history))) | set(local_extra))})
            n_new = min(batch, budget - len(res.history))
            if (len(res.basins) > restarts or res.history[res.best]["objective"] <= restart_above
                    or n_new < 1):
                res.stop_reason = floor + (f" after {len(res.basins) - 1} restart(s)" if len(res.basins) > 1 else "")
                break
            pts, seed_index = _restart_points(res, space, weights, n_new, rng, explored)
            if not pts:
                res.stop_reason = floor + "; no point left outside the converged basins to restart from"
                break
            batch_no += 1
            res.restarts += 1
            log(f"[calibrate] restart {len(res.basins)}/{restarts}: best J = {best['objective']:.4g} in a converged "
                f"basin above {restart_above:.4g}; new local search from {len(pts)} point(s) outside it")
            local_start = walk_start = len(res.history)
            local_extra = [] if seed_index is None else [seed_index]
            js = run(pts, batch_no)
            res.best = int(np.argmin([h["objective"] for h in res.history]))
            anchor = local_best()
            log(f"[calibrate] restart batch: J = {', '.join(f'{j:.4g}' for j in js)}; local best J = "
                f"{res.history[anchor]['objective']:.4g} at {_fmt(space.from_unit(res.history[anchor]['u']))}")
            delta, stalls = delta0, 0
            res.deltas.append(delta)
            continue
        batch_no += 1
        center = best["u"]
        sur = _fit(res, weights, center, delta, min_bandwidth)
        lo, hi = np.maximum(0.0, center - delta), np.minimum(1.0, center + delta)
        u_star = _minimise(sur, center, lo, hi, rng)
        u_star = space.round(u_star)
        n_new = min(batch, budget - len(res.history))
        pts = []
        if _fresh(u_star, res, pts):
            pts.append(u_star)
        tries = 0
        while len(pts) < n_new and tries < 50:
            tries += 1
            cand = space.round(np.clip(u_star + rng.uniform(-0.5, 0.5, d) * delta, 0.0, 1.0))
            if _fresh(cand, res, pts):
                pts.append(cand)
        if not pts:
            stalls += 1
            if delta <= min_delta:
                res.stop_reason = "no new point to evaluate near the optimum"
                break
            delta = max(min_delta, delta / 2)
            res.deltas.append(delta)
            continue
        predicted_c, predicted_s = sur.f2(center), sur.f2(u_star)
        old = best["objective"]
        run(pts, batch_no)
        res.best = int(np.argmin([h["objective"] for h in res.history]))
        anchor = local_best()
        new = res.history[anchor]["objective"]
        actual = old ** 2 - new ** 2
        pred = predicted_c - predicted_s
        rho = actual / pred if pred > 1e-15 else (1.0 if actual > 0 else 0.0)
        on_border = bool(np.any(np.abs(u_star - center) > 0.9 * delta))
        if rho > 0.75 and on_border:
            delta = min(0.5, 2 * delta)
        elif rho < 0.25:
            delta = max(delta / 2, min_delta)
        stalls = 0 if new < old else stalls + 1
        res.deltas.append(delta)
        log(f"[calibrate] batch {batch_no}: {len(pts)} point(s), J = "
            f"{', '.join(f'{h:.4g}' for h in (x['objective'] for x in res.history[-len(pts):]))}; best J = {new:.4g} "
            f"at {_fmt(space.from_unit(res.history[anchor]['u']))}; trust radius {delta:.3g}; "
            f"{len(res.history)}/{budget} points")
    res.best_observed = res.best
    # the final surfaces use the trust radius of the local search that found the best point (a converged
    # basin's floor, not the Delta0 a later restart began with)
    delta_best = next((b["delta"] for b in res.basins if res.best in b["members"]), delta)
    res.surrogate = _fit(res, weights, res.history[res.best]["u"], delta_best, min_bandwidth)
    # the answer: the evaluated point with the lowest mean of its observed and smoothed objective (the
    # fitted surfaces), among the points the local fit covers; the lowest observation alone would
    # favour a lucky noise draw, the surfaces alone a point they flatter
    U = np.array([h["u"] for h in res.history])
    near = np.sum((U - res.history[res.best]["u"]) ** 2, axis=1) <= (2.0 * res.surrogate.bandwidth) ** 2
    near &= np.array([not h.get("failed") for h in res.history]) | (not any(not h.get("failed") for h in res.history))
    smooth = [res.surrogate.objective(u) if ok else np.inf for u, ok in zip(U, near)]
    score = [0.5 * (h["objective"] + v) for h, v in zip(res.history, smooth)]
    res.best = int(np.argmin(score))
    for h, v in zip(res.history, smooth):
        h["smoothed"] = float(v) if np.isfinite(v) else None
    return res


#: a restart starts farther than this (Euclidean, unit box) from the centre of every converged basin
RESTART_EXCLUSION = 0.25


def _restart_points(res, space, weights, n_new, rng, explored) -> tuple:
    """Step 5's restart batch: the best evaluated point outside the converged basins (or, if it cannot be
    evaluated again, a fresh point near it), the minimiser of a global quadratic surface outside them,
    then fresh points near the first to fill ``n_new``. Outside: farther than ``RESTART_EXCLUSION`` from
    each basin's centre and than half of it from every point the local searches evaluated (their walks).
    Returns (points, history index of the best point outside or None)."""
    d = space.dim
    centers = [b["center"] for b in res.basins]

    def outside(u):
        u = np.asarray(u, float)
        return (all(np.linalg.norm(u - c) > RESTART_EXCLUSION for c in centers)
                and all(np.linalg.norm(u - e) > 0.5 * RESTART_EXCLUSION for e in explored))

    pts = []
    ok = [h for h in res.history if not h.get("failed") and outside(h["u"])]
    seed = min(ok, key=lambda h: h["objective"]) if ok else None
    seed_u = seed["u"] if seed is not None else None
    # the global view: one quadratic (or linear) surface of every point, no kernel, minimised over the box
    good = [h for h in res.history if not h.get("failed")] or res.history
    U = np.array([h["u"] for h in good])
    R = np.array([h["residuals"] for h in good])
    sur = fit_surrogate(U, R, weights, np.full(d, 0.5), bandwidth=1e3)
    cand = qmc.LatinHypercube(d=d, seed=int(rng.integers(1 << 31))).random(256)
    cand = [u for u in cand if outside(u)]
    if cand:
        x0 = min(cand, key=sur.f2)
        try:
            r = minimize(sur.f2, x0, method="L-BFGS-B", bounds=[(0.0, 1.0)] * d)
            u_g = np.asarray(r.x, float) if outside(r.x) else np.asarray(x0, float)
        except (ValueError, np.linalg.LinAlgError):
            u_g = np.asarray(x0, float)
        u_g = space.round(u_g)
        if len(pts) < n_new and _fresh(u_g, res, pts):
            pts.append(u_g)
    base = seed_u if seed_u is not None else (pts[0] if pts else None)
    tries = 0
    while base is not None and len(pts) < n_new and tries < 50:
        tries += 1
        u = space.round(np.clip(np.asarray(base) + rng.uniform(-0.5, 0.5, d) * 0.125, 0.0, 1.0))
        if outside(u) and _fresh(u, res, pts):
            pts.append(u)
    return pts[:n_new], (seed["index"] if seed is not None else None)


def _fit(res, weights, center, delta, min_bandwidth=0.1):
    # a point whose simulation failed says nothing about the response: leave it out of the surfaces
    ok = [h for h in res.history if not h.get("failed")] or res.history
    U = np.array([h["u"] for h in ok])
    R = np.array([h["residuals"] for h in ok])
    return fit_surrogate(U, R, weights, center, bandwidth=max(2 * delta, min_bandwidth))


def _minimise(sur, center, lo, hi, rng):
    starts = [np.clip(center, lo, hi)] + [rng.uniform(lo, hi) for _ in range(4)]
    best_u, best_f = np.clip(center, lo, hi), sur.f2(np.clip(center, lo, hi))
    for x0 in starts:
        try:
            r = minimize(sur.f2, x0, method="L-BFGS-B", bounds=list(zip(lo, hi)))
        except (ValueError, np.linalg.LinAlgError):
            continue
        if r.fun < best_f - 1e-15:
            best_u, best_f = np.asarray(r.x, float), float(r.fun)
    return best_u


def _fresh(u, res, pending, tol=1e-6):
    for h in res.history:
        if np.max(np.abs(h["u"] - u)) < tol:
            return False
    return all(np.max(np.abs(p - u)) >= tol for p in pending)


def _fmt(values: dict) -> str:
    return ", ".join(f"{k}={v:.4g}" for k, v in values.items())


def parameter_covariance(jac_u, weights, sigma, scale) -> tuple:
    """Covariance of the calibrated parameters (physical units) from the local curvature.

    jac_u: d r_k / d u (n_residuals x d) of the fitted surfaces at the optimum; weights: w_k;
    sigma: seed-to-seed standard deviation of each residual; scale: d value / d u per parameter.
    The weighted least-squares estimate u* = argmin sum w r^2 moves, to first order, by
    du = -(J^T W J)^-1 J^T W dr for a residual perturbation dr, so with independent residual noise
    Sigma = diag(sigma^2) its covariance is the sandwich (J^T W J)^-1 J^T W Sigma W J (J^T W J)^-1.
    Returns (cov_u, cov_values, identifiable flags).
    """
    J = np.atleast_2d(np.asarray(jac_u, float))
    W = np.diag(np.asarray(weights, float))
    S = np.diag(np.asarray(sigma, float) ** 2)
    H = J.T @ W @ J
    d = H.shape[0]
    ident = np.ones(d, bool)
    try:
        ev = np.linalg.eigvalsh(H)
        if ev.min() <= 1e-12 * max(ev.max(), 1e-300):
            raise np.linalg.LinAlgError
        Hi = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        Hi = np.linalg.pinv(H)
        ident = np.abs(np.diag(H)) > 1e-12 * max(float(np.max(np.abs(np.diag(H)))), 1e-300)
    cov_u = Hi @ J.T @ W @ S @ W @ J @ Hi
    D = np.diag(np.asarray(scale, float))
    return cov_u, D @ cov_u @ D, ident
