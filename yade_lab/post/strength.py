"""Friction angles from stress ratios and q-p' lines (critical state soil mechanics).

M = 6 sin(phi) / (3 - sin(phi)) in triaxial compression, M = 6 sin(phi) / (3 + sin(phi)) in
triaxial extension; inverses sin(phi) = 3M / (6 + M) and 3M / (6 - M). Angles in degrees,
stresses in Pa.
"""
from __future__ import annotations

import numpy as np

from yade_lab.errors import LabInputError
from yade_lab.post._checks import ARRAY, arrays, as_array
from yade_lab.post.fitting import line_through_origin

MODES = ("compression", "extension")


def _mode(mode):
    if mode not in MODES:
        raise LabInputError(ARRAY, "mode", f"must be 'compression' or 'extension', not '{mode}'")
    return mode


def M_from_friction_angle(phi_deg, mode="compression"):
    """Critical stress ratio M = q/p' for friction angle phi (degrees)."""
    phi = as_array(phi_deg, "phi_deg")
    if np.any((phi < 0) | (phi >= 90)):
        raise LabInputError(ARRAY, "phi_deg", "friction angle must lie in [0, 90) degrees")
    s = np.sin(np.radians(phi))
    out = 6 * s / (3 - s) if _mode(mode) == "compression" else 6 * s / (3 + s)
    return float(out[0]) if np.ndim(phi_deg) == 0 else out


def friction_angle_from_M(M, mode="compression"):
    """Friction angle in degrees for stress ratio M: asin(3M/(6+M)) compression, asin(3M/(6-M)) extension.

    Compression needs 0 <= M < 3, extension 0 <= M < 1.5 (sin(phi) < 1); otherwise LabInputError.
    """
    m = as_array(M, "M")
    if _mode(mode) == "compression":
        if np.any((m < 0) | (m >= 3)):
            raise LabInputError(ARRAY, "M", "compression needs 0 <= M < 3 (sin(phi) < 1)")
        s = 3 * m / (6 + m)
    else:
        if np.any((m < 0) | (m >= 1.5)):
            raise LabInputError(ARRAY, "M", "extension needs 0 <= M < 1.5 (sin(phi) < 1)")
        s = 3 * m / (6 - m)
    out = np.degrees(np.arcsin(s))
    return float(out[0]) if np.ndim(M) == 0 else out


def _dphi_dM(M, mode):
    """d(phi)/dM in degrees per unit M (for error propagation)."""
    if mode == "compression":
        s, ds = 3 * M / (6 + M), 18 / (6 + M) ** 2
    else:
        s, ds = 3 * M / (6 - M), 18 / (6 - M) ** 2
    return float(np.degrees(ds / np.sqrt(max(1 - s * s, 1e-300))))


def friction_angle_from_qp(p, q, mode="compression", file=ARRAY) -> dict:
    """Friction angle from a q-p' line through the origin, fitted by least squares.

    p, q: mean effective and deviator stresses (Pa) of the states (e.g. peaks or critical
    states of a test series). Returns {'M', 'M_se', 'phi_deg', 'phi_se_deg', 'n', 'rmse_pa'};
    the standard errors are NaN for a single point (documented: no scatter to estimate).
    """
    p, q = arrays(file, 1, "a q-p' line", p=p, q=q)
    if np.any(p <= 0):
        raise LabInputError(file, "p", "mean effective stress must be positive")
    M, se, rmse = line_through_origin(p, q)
    phi = friction_angle_from_M(M, mode)
    phi_se = se * _dphi_dM(M, mode) if np.isfinite(se) else float("nan")
    return {"M": M, "M_se": se, "phi_deg": phi, "phi_se_deg": phi_se, "n": len(p), "rmse_pa": rmse,
            "mode": mode}
