"""Direct-shear helpers: Mohr-Coulomb envelope, shear-box contact areas, shear strain.

Stresses in Pa, lengths in m, angles in degrees.
"""
from __future__ import annotations

import numpy as np

from yade_lab.errors import LabInputError
from yade_lab.post._checks import ARRAY, arrays, as_array
from yade_lab.post.fitting import line_through_origin, straight_line


def mohr_coulomb_envelope(normal_stress, shear_strength, through_origin=False, file=ARRAY) -> dict:
    """Mohr-Coulomb envelope tau = c + sigma_n tan(phi) from (normal, shear) strengths (Pa).

    Ordinary least squares; returns {'c_pa', 'phi_deg', 'c_se_pa', 'phi_se_deg', 'r2', 'n',
    'rmse_pa'}. Needs 2 different normal stresses (1 with ``through_origin``, where c = 0);
    standard errors are NaN when no degree of freedom is left (2 points, or 1 through the origin).
    A negative cohesion is reported as fitted (it flags curvature or scatter), not clipped.
    """
    sn, tau = arrays(file, 1 if through_origin else 2, "a Mohr-Coulomb envelope",
                     normal_stress=normal_stress, shear_strength=shear_strength)
    if np.any(sn < 0):
        raise LabInputError(file, "normal_stress", "normal stresses must be >= 0 (compression positive)")
    if through_origin:
        k, se_k, rmse = line_through_origin(sn, tau)
        c, se_c = 0.0, 0.0
        sst = float(np.sum(tau ** 2))
        r2 = 1 - float(np.sum((tau - k * sn) ** 2)) / sst if sst > 0 else 1.0
    else:
        c, k, se_c, se_k, rmse, r2 = straight_line(sn, tau)
    phi = float(np.degrees(np.arctan(k)))
    phi_se = float(np.degrees(se_k / (1 + k * k))) if np.isfinite(se_k) else float("nan")
    return {"c_pa": float(c), "phi_deg": phi, "c_se_pa": float(se_c), "phi_se_deg": phi_se,
            "tan_phi": float(k), "r2": float(r2), "n": len(sn), "rmse_pa": float(rmse),
            "through_origin": bool(through_origin)}


def circle_overlap_area(diameter, offset):
    """Area (m^2) common to two equal circles of ``diameter`` whose centres are ``offset`` apart.

    A = 2 R^2 acos(d / 2R) - (d / 2) sqrt(4 R^2 - d^2), R = diameter / 2; 0 when d >= 2R. This
    is the contact area of the two halves of a cylindrical shear box sheared by d.
    """
    D = float(diameter)
    if not np.isfinite(D) or D <= 0:
        raise LabInputError(ARRAY, "diameter", "must be a positive finite length")
    d = np.abs(as_array(offset, "offset"))
    R = D / 2.0
    dd = np.minimum(d, 2 * R)
    area = 2 * R * R * np.arccos(dd / (2 * R)) - dd / 2.0 * np.sqrt(np.maximum(4 * R * R - dd * dd, 0.0))
    area = np.where(d >= 2 * R, 0.0, area)
    return float(area[0]) if np.ndim(offset) == 0 else area


def rectangular_contact_area(width, length, offset):
    """Contact area W (L - |dh|) (m^2) of a rectangular shear box sheared by dh along L; 0 beyond L."""
    W, L = float(width), float(length)
    if not (np.isfinite(W) and np.isfinite(L)) or W <= 0 or L <= 0:
        raise LabInputError(ARRAY, "width/length", "must be positive finite lengths")
    d = np.abs(as_array(offset, "offset"))
    area = W * np.clip(L - d, 0.0, None)
    return float(area[0]) if np.ndim(offset) == 0 else area


def shear_stress_on_contact(shear_force, contact_area):
    """tau = F / A (Pa) with the current (reduced) contact area; LabInputError if any A <= 0."""
    F, A = arrays(ARRAY, 1, "a shear stress", shear_force=shear_force, contact_area=contact_area)
    if np.any(A <= 0):
        raise LabInputError(ARRAY, "contact_area", "must be positive (the halves no longer overlap)")
    return F / A


def shear_strain(shear_displacement, box_length):
    """Nominal shear strain = displacement / box length (diameter), the convention of paper 000
    (30 mm on a 600 mm box = 5 %)."""
    L = float(box_length)
    if not np.isfinite(L) or L <= 0:
        raise LabInputError(ARRAY, "box_length", "must be a positive finite length")
    return as_array(shear_displacement, "shear_displacement") / L
