"""Stress and strain invariants (paper 002, Eqs. 2-6) and sign conventions.

Conventions: geotechnical signs (compression and contraction positive) everywhere in this
package; YADE reports tensors with compression negative, so convert them with
:func:`yade_to_geotechnical` first. Stresses in Pa, strains as fractions, the Lode angle in
radians. Principal values are ordered s1 >= s2 >= s3 (s1 the major compressive stress).
"""
from __future__ import annotations

import numpy as np

from yade_lab.errors import LabInputError
from yade_lab.post._checks import ARRAY, as_array, same_length

SQRT3 = np.sqrt(3.0)


def yade_to_geotechnical(values):
    """Flip the sign of a YADE stress/strain (scalar, vector or tensor): compression becomes positive."""
    return -np.asarray(values, dtype=float)


def geotechnical_to_yade(values):
    """Flip the sign of a geotechnical stress/strain back to YADE's (compression negative)."""
    return -np.asarray(values, dtype=float)


def principal_values(tensor, file=ARRAY):
    """Principal values of one (3, 3) or many (N, 3, 3) tensors, sorted descending (s1 >= s2 >= s3).

    The tensor is symmetrised first ((T + T^T) / 2). Apply to geotechnical-sign tensors so that s1
    is the major compression.
    """
    t = as_array(tensor, "tensor", file, ndim=None)
    if t.shape[-2:] != (3, 3) or t.ndim not in (2, 3):
        raise LabInputError(file, "tensor", f"must have shape (3, 3) or (N, 3, 3), got {t.shape}")
    sym = 0.5 * (t + np.swapaxes(t, -1, -2))
    vals = np.linalg.eigvalsh(sym)  # ascending
    return vals[..., ::-1].copy()


def principal_stresses_from_yade(tensor, file=ARRAY):
    """Geotechnical principal values (s1 >= s2 >= s3, compression positive) of YADE tensors."""
    return principal_values(yade_to_geotechnical(tensor), file)


def _three(s1, s2, s3, file=ARRAY, names=("s1", "s2", "s3")):
    a = [as_array(x, n, file) for x, n in zip((s1, s2, s3), names)]
    same_length(file, **dict(zip(names, a)))
    return a


def _sorted(s1, s2, s3, file=ARRAY, names=("s1", "s2", "s3")):
    a = np.sort(np.vstack(_three(s1, s2, s3, file, names)), axis=0)[::-1]
    return a[0], a[1], a[2]


def _scalar_like(result, *inputs):
    return float(result[0]) if all(np.ndim(x) == 0 for x in inputs) else result


def mean_stress(s1, s2, s3):
    """p = (s1 + s2 + s3) / 3 (Eq. 2), in the unit of the input (Pa)."""
    a, b, c = _three(s1, s2, s3)
    return _scalar_like((a + b + c) / 3.0, s1, s2, s3)


def deviator_stress(s1, s2, s3):
    """q = sqrt(((s1-s2)^2 + (s2-s3)^2 + (s3-s1)^2) / 2) (Eq. 3), in the unit of the input (Pa)."""
    a, b, c = _three(s1, s2, s3)
    return _scalar_like(np.sqrt(0.5 * ((a - b) ** 2 + (b - c) ** 2 + (c - a) ** 2)), s1, s2, s3)


def _degenerate(a, c):
    scale = np.maximum(np.abs(a), np.abs(c))
    return (a - c) <= 1e-12 * np.where(scale > 0, scale, 1.0)


def b_value(s1, s2, s3):
    """Intermediate principal stress ratio b = (s2 - s3) / (s1 - s3) (paper 002 with its typo fixed).

    The inputs are sorted first, so b lies in [0, 1]: 0 in triaxial compression, 1 in extension.
    Documented result: NaN for an isotropic state (s1 == s3), where b is undefined.
    """
    a, b, c = _sorted(s1, s2, s3)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(_degenerate(a, c), np.nan, (b - c) / np.where(_degenerate(a, c), 1.0, a - c))
    return _scalar_like(out, s1, s2, s3)


def lode_angle(s1, s2, s3):
    """Lode angle theta = atan(sqrt(3)(s2 - s3) / (2 s1 - s2 - s3)) in radians, in [0, pi/3].

    theta = 0 in triaxial compression (b = 0), pi/6 at b = 1/2, pi/3 in extension (b = 1); it
    equals atan(sqrt(3) b / (2 - b)) (below Eq. 15). NaN for an isotropic state.
    """
    a, b, c = _sorted(s1, s2, s3)
    out = np.arctan2(SQRT3 * (b - c), 2 * a - b - c)
    out = np.where(_degenerate(a, c), np.nan, out)
    return _scalar_like(out, s1, s2, s3)


def lode_angle_from_b(b):
    """theta = atan(sqrt(3) b / (2 - b)) in radians, for b in [0, 1]."""
    bb = as_array(b, "b")
    if np.any((bb < 0) | (bb > 1)):
        raise LabInputError(ARRAY, "b", "must lie in [0, 1]")
    return _scalar_like(np.arctan2(SQRT3 * bb, 2.0 - bb), b)


def b_from_lode_angle(theta):
    """b = 2 tan(theta) / (sqrt(3) + tan(theta)), for theta in [0, pi/3] radians."""
    th = as_array(theta, "theta")
    if np.any((th < -1e-12) | (th > np.pi / 3 + 1e-12)):
        raise LabInputError(ARRAY, "theta", "Lode angle must lie in [0, pi/3] radians")
    t = np.tan(th)
    return _scalar_like(2 * t / (SQRT3 + t), theta)


def principal_stresses_from_pqb(p, q, b):
    """Principal stresses (s1, s2, s3) with mean stress p, deviator q and ratio b (Pa).

    With t = s1 - s3 = q / sqrt(1 - b + b^2): s1 = p + t(2 - b)/3, s2 = p + t(2b - 1)/3,
    s3 = p - t(1 + b)/3.
    """
    p_, q_, b_ = (as_array(x, n) for x, n in ((p, "p"), (q, "q"), (b, "b")))
    if np.any((b_ < 0) | (b_ > 1)):
        raise LabInputError(ARRAY, "b", "must lie in [0, 1]")
    t = q_ / np.sqrt(1.0 - b_ + b_ ** 2)
    out = (p_ + t * (2 - b_) / 3, p_ + t * (2 * b_ - 1) / 3, p_ - t * (1 + b_) / 3)
    if all(np.ndim(x) == 0 for x in (p, q, b)):
        return tuple(float(x[0]) for x in out)
    return out


def stress_invariants(s1, s2, s3):
    """(I1, I2, I3) of the stress tensor from principal values: I1 = s1+s2+s3,
    I2 = s1 s2 + s2 s3 + s3 s1, I3 = s1 s2 s3 (used by Eqs. 16-17)."""
    a, b, c = _three(s1, s2, s3)
    out = (a + b + c, a * b + b * c + c * a, a * b * c)
    if all(np.ndim(x) == 0 for x in (s1, s2, s3)):
        return tuple(float(x[0]) for x in out)
    return out


def friction_angle_mobilised(s1, s2, s3):
    """Mobilised friction angle phi = asin((s1 - s3) / (s1 + s3)) in degrees (Sec. 4.3).

    NaN where s3 < 0 (tension), where the ratio exceeds 1.
    """
    a, _, c = _sorted(s1, s2, s3)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = (a - c) / (a + c)
        out = np.degrees(np.arcsin(np.where((c >= 0) & (a + c > 0), ratio, np.nan)))
    return _scalar_like(out, s1, s2, s3)


def volumetric_strain(e1, e2, e3):
    """eps_v = e1 + e2 + e3 (Eq. 4), contraction positive, fraction."""
    a, b, c = _three(e1, e2, e3, names=("e1", "e2", "e3"))
    return _scalar_like(a + b + c, e1, e2, e3)


def deviatoric_strain(e1, e2, e3):
    """Equivalent deviatoric strain eps_d = (sqrt(2)/3) sqrt((e1-e2)^2 + (e2-e3)^2 + (e3-e1)^2).

    This is the work-conjugate of q (p d eps_v + q d eps_d is the work per volume), which is
    what Eqs. 9-12 need; it equals 2/3 (e1 - e3) in triaxial compression. Eq. 5 as printed in
    paper 002 has the factor 2/3 inside the root, which would be sqrt(3) times larger and is not
    conjugate to q; see docs/post.md. Always >= 0.
    """
    a, b, c = _three(e1, e2, e3, names=("e1", "e2", "e3"))
    out = np.sqrt(2.0) / 3.0 * np.sqrt((a - b) ** 2 + (b - c) ** 2 + (c - a) ** 2)
    return _scalar_like(out, e1, e2, e3)


def deviatoric_principal_strains(e1, e2, e3):
    """Principal deviatoric strains e_i - eps_v / 3 (the e1, e2, e3 of Eqs. 7-8)."""
    a, b, c = _three(e1, e2, e3, names=("e1", "e2", "e3"))
    mean = (a + b + c) / 3.0
    out = (a - mean, b - mean, c - mean)
    if all(np.ndim(x) == 0 for x in (e1, e2, e3)):
        return tuple(float(x[0]) for x in out)
    return out


def octahedral_modulus(q, eps_d, window=5):
    """G = dq / d(eps_d) (Eq. 6), in Pa, along a loading path.

    The slope at each point is the least-squares slope over a centred window of ``window``
    points (shrunk at the ends); see dilatancy.local_slope. For isotropic elasticity G equals
    three times the shear modulus. NaN where the window has no spread in eps_d.
    """
    from yade_lab.post.dilatancy import local_slope
    return local_slope(eps_d, q, window=window)


def invariants_from_principal(s1, s2, s3, e1=None, e2=None, e3=None) -> dict:
    """All invariants of principal stresses (Pa) and, if given, principal strains (fractions).

    Returns arrays p, q, eta (= q / p), b, lode_angle (rad), phi_mobilised_deg and, with strains,
    eps_v and eps_d. Stresses may be given in any order per point.
    """
    out = {
        "p": np.atleast_1d(mean_stress(s1, s2, s3)),
        "q": np.atleast_1d(deviator_stress(s1, s2, s3)),
        "b": np.atleast_1d(b_value(s1, s2, s3)),
        "lode_angle": np.atleast_1d(lode_angle(s1, s2, s3)),
        "phi_mobilised_deg": np.atleast_1d(friction_angle_mobilised(s1, s2, s3)),
    }
    with np.errstate(invalid="ignore", divide="ignore"):
        out["eta"] = np.where(out["p"] != 0, out["q"] / np.where(out["p"] != 0, out["p"], 1), np.nan)
    if e1 is not None:
        out["eps_v"] = np.atleast_1d(volumetric_strain(e1, e2, e3))
        out["eps_d"] = np.atleast_1d(deviatoric_strain(e1, e2, e3))
    return out


def invariants_from_tensors(stress, strain=None, yade_signs=True) -> dict:
    """Invariants (see invariants_from_principal) of (N, 3, 3) stress (Pa) and strain tensors.

    With ``yade_signs`` (default) the tensors are in YADE's convention (compression negative)
    and are flipped first. Strain principal values are taken from the strain tensor itself.
    """
    s = yade_to_geotechnical(stress) if yade_signs else np.asarray(stress, dtype=float)
    sp = principal_values(s)
    if sp.ndim == 1:
        sp = sp[None, :]
    if strain is None:
        return invariants_from_principal(sp[:, 0], sp[:, 1], sp[:, 2])
    e = yade_to_geotechnical(strain) if yade_signs else np.asarray(strain, dtype=float)
    ep = principal_values(e)
    if ep.ndim == 1:
        ep = ep[None, :]
    if len(ep) != len(sp):
        raise LabInputError(ARRAY, "stress/strain", f"{len(sp)} stress tensors but {len(ep)} strain tensors")
    return invariants_from_principal(sp[:, 0], sp[:, 1], sp[:, 2], ep[:, 0], ep[:, 1], ep[:, 2])
