"""Incremental dilatancy, dilatancy angles and stress-dilatancy models (paper 002, Eqs. 9-15).

Signs: contraction positive, so d = d(eps_v)/d(eps_d) > 0 while the sample contracts and
d < 0 while it dilates; Roscoe's d = M - eta then has the usual meaning (M: stress ratio at
zero dilatancy, the phase transformation line).

Smoothing rule (the only one used for derivatives in this package): the derivative dy/dx at
point i is the least-squares slope of y against x over the centred window of ``window``
consecutive points around i (shrunk symmetrically-as-possible at the ends). The default window
is ``default_window(n)``: 5 % of the points, at least 5, odd, at most n. The stress ratio paired
with d is the moving average of eta over the same window. Windows without spread in x give NaN,
which the fits drop.
"""
from __future__ import annotations

import numpy as np

from yade_lab.errors import LabInputError
from yade_lab.post._checks import ARRAY, arrays, as_array, at_least
from yade_lab.post.fitting import FitResult, nonlinear, straight_line


def default_window(n, fraction=0.05, minimum=5) -> int:
    """Odd window length: round(fraction * n), at least ``minimum``, at most n."""
    w = max(int(minimum), int(round(fraction * n)))
    w = min(w, n)
    if w % 2 == 0:
        w = w - 1 if w == n else w + 1
    return max(w, 1)


def _window_bounds(n, window):
    h = window // 2
    i = np.arange(n)
    lo = np.clip(i - h, 0, None)
    hi = np.clip(i + h + 1, None, n)
    return lo, hi


def moving_average(y, window=None):
    """Centred moving average over ``window`` points (shrunk at the ends); window 1 returns y."""
    y = as_array(y, "y")
    n = len(y)
    window = default_window(n) if window is None else int(window)
    if window <= 1 or n < 2:
        return y.copy()
    lo, hi = _window_bounds(n, window)
    c = np.concatenate([[0.0], np.cumsum(y)])
    return (c[hi] - c[lo]) / (hi - lo)


def local_slope(x, y, window=None):
    """dy/dx at every point: least-squares slope over a centred window of ``window`` points.

    NaN where the window has no spread in x. Needs at least 2 points.
    """
    x, y = arrays(minimum=2, what="a derivative", x=x, y=y)
    n = len(x)
    window = default_window(n) if window is None else max(3, int(window))
    lo, hi = _window_bounds(n, window)
    xc, yc = x - x.mean(), y - y.mean()

    def csum(a):
        return np.concatenate([[0.0], np.cumsum(a)])

    m = (hi - lo).astype(float)
    sx, sy = csum(xc)[hi] - csum(xc)[lo], csum(yc)[hi] - csum(yc)[lo]
    sxx, sxy = csum(xc * xc)[hi] - csum(xc * xc)[lo], csum(xc * yc)[hi] - csum(xc * yc)[lo]
    den = m * sxx - sx * sx
    scale = m * csum(xc * xc)[-1] / n + 1e-300
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = np.where(den > 1e-12 * scale, (m * sxy - sx * sy) / np.where(den == 0, 1, den), np.nan)
    return slope


def incremental_dilatancy(eps_v, eps_d, window=None):
    """d = d(eps_v) / d(eps_d) at every point (contraction positive), smoothed as in the module doc."""
    return local_slope(eps_d, eps_v, window)


def stress_dilatancy_data(p, q, eps_v, eps_d, window=None, file=ARRAY):
    """(eta, d) pairs for the stress-dilatancy fits: eta = q/p averaged over the derivative window.

    Points where d is undefined (no spread of eps_d in the window) or p <= 0 are dropped.
    """
    p, q, eps_v, eps_d = arrays(file, 2, "stress-dilatancy data", p=p, q=q, eps_v=eps_v, eps_d=eps_d)
    if np.any(p <= 0):
        raise LabInputError(file, "p", "mean effective stress must be positive for eta = q / p")
    d = incremental_dilatancy(eps_v, eps_d, window)
    w = default_window(len(p)) if window is None else int(window)
    eta = moving_average(q / p, w)
    keep = np.isfinite(d)
    return eta[keep], d[keep]


def dilatancy_angle_triaxial(axial_strain, volumetric_strain, window=None):
    """Dilatancy angle psi (degrees) along a triaxial compression path, at every point.

    With r = d(eps_v)/d(eps_1) (contraction positive): sin(psi) = -r / (2 - r), the triaxial
    form of Vermeer and de Borst; psi > 0 while dilating. Use the maximum for 'the' angle.
    """
    r = local_slope(axial_strain, volumetric_strain, window)
    with np.errstate(invalid="ignore"):
        s = -r / (2.0 - r)
    return np.degrees(np.arcsin(np.clip(s, -1.0, 1.0)))


def dilatancy_angle_direct_shear(shear_displacement, normal_displacement, window=None):
    """Dilatancy angle psi = atan(d(normal)/d(shear)) in degrees (normal displacement dilation positive)."""
    r = local_slope(shear_displacement, normal_displacement, window)
    return np.degrees(np.arctan(r))


def max_dilatancy_angle(psi_deg) -> dict:
    """Largest finite dilatancy angle and its index: {'psi_max_deg', 'index'}; None if all NaN."""
    psi = np.asarray(psi_deg, float)
    if not np.any(np.isfinite(psi)):
        return {"psi_max_deg": None, "index": None}
    i = int(np.nanargmax(psi))
    return {"psi_max_deg": float(psi[i]), "index": i}


# --- stress-dilatancy models -------------------------------------------------------------------

def roscoe(eta, M):
    """Roscoe et al. (1963), Eq. 9: d = M - eta."""
    return M - np.asarray(eta, float)


def rowe(eta, M):
    """Rowe (1962), Eq. 10: d = 9 (M - eta) / (9 + 3 M - 2 M eta)."""
    eta = np.asarray(eta, float)
    return 9.0 * (M - eta) / (9.0 + 3.0 * M - 2.0 * M * eta)


def nova(eta, M, lam):
    """Nova (1982), Eq. 11: d = lambda (M - eta)."""
    return lam * (M - np.asarray(eta, float))


def lagioia(eta, M, lam, alpha):
    """Lagioia et al. (1996), Eq. 12: d = lambda (M - eta) (alpha M / eta + 1); eta > 0."""
    eta = np.asarray(eta, float)
    return lam * (M - eta) * (alpha * M / eta + 1.0)


STRESS_DILATANCY_MODELS = {"roscoe": roscoe, "rowe": rowe, "nova": nova, "lagioia": lagioia}


def _eta_d(eta, d, minimum, what):
    eta, d = arrays(ARRAY, minimum, what, eta=eta, d=d)
    return eta, d


def fit_roscoe(eta, d) -> FitResult:
    """M of Eq. 9: the mean of d + eta; standard error std / sqrt(n). Needs 1 point."""
    eta, d = _eta_d(eta, d, 1, "the Roscoe fit")
    v = d + eta
    n = len(v)
    M = float(np.mean(v))
    se = float(np.std(v, ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
    rmse = float(np.sqrt(np.mean((roscoe(eta, M) - d) ** 2)))
    return FitResult("roscoe", {"M": M}, {"M": se}, rmse, n)


def fit_rowe(eta, d) -> FitResult:
    """M of Eq. 10 by nonlinear least squares (start: the Roscoe M). Needs 1 point."""
    eta, d = _eta_d(eta, d, 1, "the Rowe fit")
    start = fit_roscoe(eta, d).params["M"]
    return nonlinear("rowe", rowe, eta, d, [start], ["M"])


def fit_nova(eta, d) -> FitResult:
    """M and lambda of Eq. 11 (start: straight line d = lambda M - lambda eta). Needs 2 points."""
    eta, d = _eta_d(eta, d, 2, "the Nova fit")
    a, k, *_ = straight_line(eta, d)
    if k == 0:
        raise LabInputError(ARRAY, "d", "dilatancy does not change with eta: lambda = 0, M undefined")
    lam = -k
    return nonlinear("nova", nova, eta, d, [a / lam, lam], ["M", "lambda"])


def fit_lagioia(eta, d) -> FitResult:
    """M, lambda and alpha of Eq. 12; eta must be > 0. Needs 3 points.

    Eq. 12 expands to d = lambda M (1 - alpha) - lambda eta + lambda alpha M^2 / eta, linear in
    the basis (1, eta, 1/eta); that linear fit gives the starting values, then a nonlinear fit
    gives the parameters with standard errors.
    """
    eta, d = _eta_d(eta, d, 3, "the Lagioia fit")
    if np.any(eta <= 0):
        raise LabInputError(ARRAY, "eta", "the Lagioia model needs eta > 0 (d is infinite at eta = 0)")
    basis = np.column_stack([np.ones_like(eta), eta, 1.0 / eta])
    (c0, c1, c2), *_ = np.linalg.lstsq(basis, d, rcond=None)
    lam = -c1 if c1 != 0 else 1.0
    A, B = c0 / lam, c2 / lam
    disc = A * A + 4 * B
    M = (A + np.sqrt(disc)) / 2 if disc >= 0 and (A + np.sqrt(disc)) > 0 else max(float(np.mean(eta)), 1e-3)
    alpha = B / (M * M) if M != 0 else 0.0
    return nonlinear("lagioia", lagioia, eta, d, [M, lam, alpha], ["M", "lambda", "alpha"])


_FITS = {"roscoe": fit_roscoe, "rowe": fit_rowe, "nova": fit_nova, "lagioia": fit_lagioia}


def fit_stress_dilatancy(eta, d, model="nova") -> FitResult:
    """Fit one stress-dilatancy model ('roscoe', 'rowe', 'nova', 'lagioia') to (eta, d) pairs."""
    if model not in _FITS:
        raise LabInputError(ARRAY, "model", f"unknown stress-dilatancy model '{model}'; "
                            f"expected one of {', '.join(_FITS)}")
    return _FITS[model](eta, d)


def fit_all_stress_dilatancy(eta, d) -> dict:
    """Every model that the data allow: name -> FitResult (models needing more points are left out)."""
    out = {}
    for name, fit in _FITS.items():
        try:
            out[name] = fit(eta, d)
        except LabInputError:
            continue
    return out


# --- Lode-angle dependence (Eqs. 13-15) --------------------------------------------------------

def shape_function(theta, K, a):
    """g(theta) of Eq. 15 (theta in radians, 0 = compression, pi/3 = extension).

    g = 2K / ((K + 1) - (K - 1) sin(3(theta - pi/6)) + a cos^2(3(theta - pi/6))); g(0) = 1 and
    g(pi/3) = K, a shapes the curve in between.
    """
    t = 3.0 * (np.asarray(theta, float) - np.pi / 6.0)
    return 2.0 * K / ((K + 1.0) - (K - 1.0) * np.sin(t) + a * np.cos(t) ** 2)


def fit_lode_dependence(theta, values, value0=None, name="value") -> FitResult:
    """Fit values(theta) = value0 g(theta; K, a) (Eqs. 13-15), e.g. M or lambda against Lode angle.

    Free parameters value0 (unless given), K and a; needs as many points as free parameters.
    Parameters: 'value0' (the value at theta = 0), 'K' (extension / compression ratio), 'a'.
    """
    theta, values = arrays(ARRAY, 2, "a Lode-angle fit", theta=theta, values=values)
    if np.any((theta < -1e-9) | (theta > np.pi / 3 + 1e-9)):
        raise LabInputError(ARRAY, "theta", "Lode angles must lie in [0, pi/3] radians")
    i0, i1 = int(np.argmin(theta)), int(np.argmax(theta))
    v0 = float(values[i0]) if value0 is None else float(value0)
    if v0 == 0:
        raise LabInputError(ARRAY, "values", f"{name} at theta = 0 must not be zero")
    g1 = shape_function(theta[i1], 1.0, 0.0)  # = 1
    K0 = float(values[i1] / v0 / g1) if theta[i1] > np.pi / 3 - 1e-6 else 1.0
    K0 = K0 if K0 > 0 else 1.0
    if value0 is None:
        at_least(len(theta), 3, "a Lode-angle fit with free value0, K and a")
        fit = nonlinear("lode_shape", lambda th, v, K, a: v * shape_function(th, K, a), theta, values,
                        [v0, K0, 0.0], ["value0", "K", "a"], bounds=([-np.inf, 1e-6, -np.inf], np.inf))
    else:
        fit = nonlinear("lode_shape", lambda th, K, a: v0 * shape_function(th, K, a), theta, values,
                        [K0, 0.0], ["K", "a"], bounds=([1e-6, -np.inf], np.inf))
        fit.params = {"value0": v0, **fit.params}
        fit.errors = {"value0": 0.0, **fit.errors}
    fit.extra["quantity"] = name
    return fit
