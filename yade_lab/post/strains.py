"""Principal strain relations under constant mean stress (paper 002, Eqs. 7-8) and b_PS.

Principal deviatoric strains e_i = eps_i - eps_v / 3 (fractions, compression positive). For each
test the ratios k2 = e2 / e1 and k3 = e3 / e1 are least-squares slopes through the origin. Across
tests they follow Eqs. 7-8 in the form

    k2(b) = (A2 b + 1) / (C b - 2),    k3(b) = (A3 b + 1) / (C b - 2),   A3 = -A2 - C,

which gives k2 = k3 = -1/2 in triaxial compression and k2 + k3 = -1 (the e_i sum to zero);
the paper's values are A2 = -3.05, A3 = 3.11, C = -0.06.
The plane-strain ratio b_PS is the b at which the intermediate principal strain eps_2 (total,
not deviatoric) vanishes: the root of the per-test slope d(eps_2)/d(eps_1) against b, found by
linear interpolation between the two tests on either side of the sign change.
"""
from __future__ import annotations

import numpy as np

from yade_lab.errors import LabInputError
from yade_lab.post._checks import ARRAY, arrays
from yade_lab.post.fitting import FitResult, line_through_origin, nonlinear
from yade_lab.post.invariants import deviatoric_principal_strains


def strain_ratio(e1, e, file=ARRAY) -> dict:
    """Slope k of e = k e1 through the origin with its standard error: {'ratio', 'ratio_se', 'n'}."""
    e1, e = arrays(file, 1, "a strain ratio", e1=e1, e=e)
    k, se, rmse = line_through_origin(e1, e)
    return {"ratio": k, "ratio_se": se, "n": len(e1), "rmse": rmse}


def deviatoric_strain_ratios(eps1, eps2, eps3, file=ARRAY) -> dict:
    """k2 = e2/e1 and k3 = e3/e1 of one test from its principal strains (Eqs. 7-8 data)."""
    eps1, eps2, eps3 = arrays(file, 1, "deviatoric strain ratios", eps1=eps1, eps2=eps2, eps3=eps3)
    e1, e2, e3 = deviatoric_principal_strains(eps1, eps2, eps3)
    r2, r3 = strain_ratio(e1, e2, file), strain_ratio(e1, e3, file)
    return {"k2": r2["ratio"], "k2_se": r2["ratio_se"], "k3": r3["ratio"], "k3_se": r3["ratio_se"],
            "eps2_ratio": strain_ratio(eps1, eps2, file)["ratio"], "n": len(eps1)}


def deviatoric_ratio_e2(b, A2, C):
    """k2(b) = (A2 b + 1) / (C b - 2) (Eq. 7)."""
    b = np.asarray(b, float)
    return (A2 * b + 1.0) / (C * b - 2.0)


def deviatoric_ratio_e3(b, A2, C):
    """k3(b) = (A3 b + 1) / (C b - 2) with A3 = -A2 - C (Eq. 8)."""
    b = np.asarray(b, float)
    return ((-A2 - C) * b + 1.0) / (C * b - 2.0)


def fit_principal_strain_relations(b, k2) -> FitResult:
    """A2 and C of Eqs. 7-8 from per-test ratios k2 = e2/e1 at ratios b (needs 2 tests).

    Starting values from the linear form A2 b - C b k2 = -2 k2 - 1, then nonlinear least squares
    on k2. The result also carries A3 = -A2 - C and the isochoric b_PS = -1 / A2 (where e2 = 0).
    """
    b, k2 = arrays(ARRAY, 2, "the principal strain relation fit (Eqs. 7-8)", b=b, k2=k2)
    if len(np.unique(b)) < 2:
        raise LabInputError(ARRAY, "b", "Eqs. 7-8 need tests at two or more different b values")
    basis = np.column_stack([b, -b * k2])
    (A2, C), *_ = np.linalg.lstsq(basis, -2 * k2 - 1, rcond=None)
    fit = nonlinear("principal_strains", deviatoric_ratio_e2, b, k2, [A2, C], ["A2", "C"])
    A2, C = fit.params["A2"], fit.params["C"]
    fit.params["A3"] = -A2 - C
    fit.errors["A3"] = float("nan")
    fit.extra["b_ps_isochoric"] = float(-1.0 / A2) if A2 != 0 else float("nan")
    return fit


def plane_strain_b(b, eps2_ratio) -> float:
    """b_PS: the b where d(eps_2)/d(eps_1) changes sign, by linear interpolation (needs 2 tests).

    LabInputError when the ratio does not change sign over the tests given.
    """
    b, r = arrays(ARRAY, 2, "b_PS", b=b, eps2_ratio=eps2_ratio)
    order = np.argsort(b)
    b, r = b[order], r[order]
    zero = np.nonzero(r == 0)[0]
    if len(zero):
        return float(b[zero[0]])
    change = np.nonzero(np.sign(r[:-1]) != np.sign(r[1:]))[0]
    if not len(change):
        raise LabInputError(ARRAY, "eps2_ratio", "the intermediate strain does not change sign between "
                            "the tests: b_PS lies outside the b range tested")
    i = int(change[0])
    return float(b[i] - r[i] * (b[i + 1] - b[i]) / (r[i + 1] - r[i]))
