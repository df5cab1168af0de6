"""Least-squares helpers with standard errors, shared by the model and criterion fits."""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from yade_lab.errors import LabInputError
from yade_lab.post._checks import ARRAY


@dataclass
class FitResult:
    """Fitted parameters with standard errors (NaN when the data leave no degree of freedom).

    params / errors: name -> value; rmse: root-mean-square residual; n: number of points.
    """

    model: str
    params: dict
    errors: dict
    rmse: float
    n: int
    extra: dict = field(default_factory=dict)

    def __getitem__(self, name):
        return self.params[name]

    def to_dict(self) -> dict:
        out = {"model": self.model, "n": self.n, "rmse": self.rmse}
        for k, v in self.params.items():
            out[k] = v
            out[k + "_se"] = self.errors.get(k, float("nan"))
        out.update(self.extra)
        return out


def line_through_origin(x, y):
    """Slope k of y = k x by least squares; returns (k, standard error, rmse). SE is NaN for n = 1."""
    sxx = float(np.dot(x, x))
    if sxx <= 0:
        raise LabInputError(ARRAY, "x", "a line through the origin needs at least one x != 0")
    k = float(np.dot(x, y)) / sxx
    res = y - k * x
    n = len(x)
    rmse = float(np.sqrt(np.mean(res ** 2)))
    se = float(np.sqrt(np.dot(res, res) / (n - 1) / sxx)) if n > 1 else float("nan")
    return k, se, rmse


def straight_line(x, y):
    """Intercept a and slope k of y = a + k x; returns (a, k, se_a, se_k, rmse, r2).

    Standard errors are NaN for two points (no residual degree of freedom).
    """
    n = len(x)
    if n < 2:
        raise LabInputError(ARRAY, "points", f"a straight-line fit needs at least 2 points, got {n}")
    xm = float(np.mean(x))
    sxx = float(np.sum((x - xm) ** 2))
    if sxx <= 1e-300 or sxx <= 1e-24 * max(1.0, float(np.sum(x ** 2))):
        raise LabInputError(ARRAY, "x", "a straight-line fit needs at least two different x values")
    k = float(np.sum((x - xm) * (y - np.mean(y)))) / sxx
    a = float(np.mean(y)) - k * xm
    res = y - a - k * x
    rmse = float(np.sqrt(np.mean(res ** 2)))
    sst = float(np.sum((y - np.mean(y)) ** 2))
    r2 = 1.0 - float(np.dot(res, res)) / sst if sst > 0 else 1.0
    if n > 2:
        s2 = float(np.dot(res, res)) / (n - 2)
        se_k = float(np.sqrt(s2 / sxx))
        se_a = float(np.sqrt(s2 * (1.0 / n + xm ** 2 / sxx)))
    else:
        se_a = se_k = float("nan")
    return a, k, se_a, se_k, rmse, r2


def nonlinear(model_name, func, x, y, p0, names, bounds=(-np.inf, np.inf)) -> FitResult:
    """Least-squares fit of y = func(x, *params) starting from p0, with standard errors.

    Errors come from the Jacobian at the optimum scaled by the residual variance (NaN when
    n <= number of parameters). Raises LabInputError if the optimiser fails.
    """
    n, k = len(x), len(p0)
    if n < k:
        raise LabInputError(ARRAY, "points", f"the {model_name} fit has {k} parameters and needs at "
                            f"least {k} points, got {n}")

    def residual(params):
        return func(x, *params) - y

    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        try:
            sol = optimize.least_squares(residual, np.asarray(p0, float), bounds=bounds, method="trf",
                                         x_scale="jac", xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=20000)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise LabInputError(ARRAY, model_name, f"fit failed: {exc}") from None
    if not sol.success or not np.all(np.isfinite(sol.x)):
        raise LabInputError(ARRAY, model_name, f"fit did not converge: {sol.message}")
    res = sol.fun
    rmse = float(np.sqrt(np.mean(res ** 2)))
    errors = {nm: float("nan") for nm in names}
    if n > k:
        s2 = float(np.dot(res, res)) / (n - k)
        try:
            cov = np.linalg.pinv(sol.jac.T @ sol.jac) * s2
            errors = {nm: float(np.sqrt(max(cov[i, i], 0.0))) for i, nm in enumerate(names)}
        except np.linalg.LinAlgError:
            pass
    return FitResult(model_name, {nm: float(v) for nm, v in zip(names, sol.x)}, errors, rmse, n)
