"""Fabric anisotropy of contact normals (Rothenburg and Bathurst 1989; paper 002, Eq. 1).

E(theta) = (1 / 2 pi) [1 + alpha cos 2(theta - theta0)] describes the distribution of contact
orientations theta in a plane. For the normals of a 3-D packing we project each unit normal on
the plane (XY, YZ or ZX), take the angle of the projection and fit Eq. 1 by its exact Fourier
(least-squares) estimate: alpha cos(2 theta0) = 2 <cos 2theta>, alpha sin(2 theta0) = 2 <sin 2theta>.
Normals are directions (n and -n are the same contact), which the factor 2 handles. Normals
almost perpendicular to the plane (projected length < 1e-9) carry no angle and are dropped.
An isotropic sample of N normals gives alpha of order 2 / sqrt(N), not exactly 0.
"""
from __future__ import annotations

import numpy as np

from yade_lab.errors import LabInputError
from yade_lab.post._checks import ARRAY, as_array

PLANES = {"XY": (0, 1), "YZ": (1, 2), "ZX": (2, 0)}


def _normals(normals, file=ARRAY):
    n = as_array(normals, "normals", file, ndim=2)
    if n.shape[1] != 3:
        raise LabInputError(file, "normals", f"must have shape (N, 3), got {n.shape}")
    length = np.linalg.norm(n, axis=1)
    if np.any(length <= 0):
        raise LabInputError(file, "normals", "zero-length contact normal")
    return n / length[:, None]


def contact_angles(normals, plane="XY", file=ARRAY):
    """Angles (radians, in (-pi, pi]) of the normals projected on ``plane`` ('XY', 'YZ', 'ZX')."""
    if plane not in PLANES:
        raise LabInputError(file, "plane", f"must be one of {', '.join(PLANES)}, not '{plane}'")
    n = _normals(normals, file)
    i, j = PLANES[plane]
    keep = np.hypot(n[:, i], n[:, j]) > 1e-9
    return np.arctan2(n[keep, j], n[keep, i])


def anisotropy_from_angles(theta, file=ARRAY) -> dict:
    """alpha and theta0 (degrees) of Eq. 1 from contact angles (radians); needs 2 angles."""
    th = as_array(theta, "theta", file)
    if len(th) < 2:
        raise LabInputError(file, "normals", f"fabric anisotropy needs at least 2 contacts in the plane, got {len(th)}")
    c, s = np.mean(np.cos(2 * th)), np.mean(np.sin(2 * th))
    alpha = 2.0 * float(np.hypot(c, s))
    theta0 = 0.5 * float(np.degrees(np.arctan2(s, c)))
    return {"alpha": alpha, "theta0_deg": theta0, "n_contacts": int(len(th))}


def fabric_anisotropy(normals, plane="XY", file=ARRAY) -> dict:
    """{'alpha', 'theta0_deg', 'n_contacts'} of Eq. 1 in one plane from (N, 3) contact normals."""
    return anisotropy_from_angles(contact_angles(normals, plane, file), file)


def fabric_anisotropy_planes(normals, file=ARRAY) -> dict:
    """Eq. 1 in the XY, YZ and ZX planes: {'XY': {...}, 'YZ': {...}, 'ZX': {...}}."""
    return {plane: fabric_anisotropy(normals, plane, file) for plane in PLANES}


def orientation_density(theta, alpha, theta0_deg):
    """E(theta) of Eq. 1 (per radian)."""
    th = np.asarray(theta, float)
    return (1 + alpha * np.cos(2 * (th - np.radians(theta0_deg)))) / (2 * np.pi)


def sample_angles(n, alpha, theta0_deg=0.0, rng=None):
    """n angles drawn from Eq. 1 (rejection sampling); for tests and examples. |alpha| <= 1."""
    if not 0 <= alpha <= 1:
        raise LabInputError(ARRAY, "alpha", "must lie in [0, 1]")
    rng = np.random.default_rng(0) if rng is None else rng
    out = np.empty(0)
    while len(out) < n:
        th = rng.uniform(-np.pi, np.pi, 2 * n)
        u = rng.uniform(0, 1 + alpha, 2 * n)
        out = np.concatenate([out, th[u <= 1 + alpha * np.cos(2 * (th - np.radians(theta0_deg)))]])
    return out[:n]
