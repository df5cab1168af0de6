"""Synthetic contract curves with known parameters, for tests, examples and demos.

Every generator takes an explicit ``rng`` (numpy Generator) or a ``seed`` so the noise is
reproducible. Curves are returned as yade_lab.measured.Curve objects in contract units (kPa).
"""
from __future__ import annotations

import numpy as np

from yade_lab.measured import Curve
from yade_lab.post.criteria import fit_criterion, stress_state
from yade_lab.post.strains import deviatoric_ratio_e2, deviatoric_ratio_e3
from yade_lab.post.strength import M_from_friction_angle


def _rng(rng, seed):
    return rng if rng is not None else np.random.default_rng(seed)


def stress_ratio_path(strain, M_cs, M_peak, strain_peak, strain_0=0.004):
    """A mobilised stress ratio eta(strain) rising to a peak M_peak at about strain_peak and
    softening to M_cs at large strain (no peak when M_peak <= M_cs)."""
    e = np.asarray(strain, float)
    hump = max(M_peak - M_cs, 0.0) * (e / strain_peak) * np.exp(1.0 - e / strain_peak)
    return M_cs * (1.0 - np.exp(-e / strain_0)) + hump * (1.0 - np.exp(-e / strain_0))


def drained_triaxial(confining_kpa=100.0, phi_cs_deg=30.0, phi_peak_deg=36.0, strain_peak=0.03,
                     max_strain=0.25, n=400, M_dilatancy=None, lam=1.0, noise=0.005, seed=0, rng=None) -> Curve:
    """Drained triaxial compression at constant cell pressure: p = s3 + q/3.

    The stress ratio follows stress_ratio_path; the volumetric strain integrates Nova's Eq. 11
    d = lam (M - eta) with M = M_dilatancy (default M_cs) along eps_d = eps_a - eps_v/3.
    ``noise`` is the relative standard deviation of multiplicative noise on q.
    """
    rng = _rng(rng, seed)
    M_cs, M_pk = M_from_friction_angle(phi_cs_deg), M_from_friction_angle(phi_peak_deg)
    Md = M_cs if M_dilatancy is None else M_dilatancy
    eps_a = np.linspace(0.0, max_strain, n)
    eta = stress_ratio_path(eps_a, M_cs, M_pk, strain_peak)
    s3 = confining_kpa
    q = eta * s3 / (1.0 - eta / 3.0)
    p = s3 + q / 3.0
    eps_v = np.zeros(n)
    for i in range(1, n):
        d = lam * (Md - 0.5 * (eta[i] + eta[i - 1]))
        de_a = eps_a[i] - eps_a[i - 1]
        # d eps_v = d (d eps_a - d eps_v / 3)  ->  d eps_v = d de_a / (1 + d / 3)
        eps_v[i] = eps_v[i - 1] + d * de_a / (1.0 + d / 3.0)
    q_noisy = q * (1.0 + noise * rng.standard_normal(n))
    q_noisy[0] = 0.0
    return Curve("triaxial", {"drainage": "drained", "confining_stress_kpa": float(confining_kpa)},
                 {"axial_strain": eps_a, "q_kpa": q_noisy, "p_kpa": s3 + q_noisy / 3.0, "volumetric_strain": eps_v})


def undrained_triaxial(confining_kpa=100.0, phi_cs_deg=18.4, ocr=1.0, max_strain=0.2, n=300, noise=0.005,
                       seed=0, rng=None) -> Curve:
    """Undrained triaxial compression of a clay: p' falls from the confining stress to 0.6 of it and
    q rises to M_cs p' (critical state); ``p_kpa`` is the mean effective stress."""
    rng = _rng(rng, seed)
    M = M_from_friction_angle(phi_cs_deg)
    eps = np.linspace(0.0, max_strain, n)
    w = 1.0 - np.exp(-eps / 0.01)
    p = confining_kpa * (1.0 - 0.4 * w)
    q = M * p * w
    qn = q * (1.0 + noise * rng.standard_normal(n))
    return Curve("triaxial", {"drainage": "undrained", "confining_stress_kpa": float(confining_kpa), "ocr": float(ocr)},
                 {"axial_strain": eps, "q_kpa": qn, "p_kpa": p})


def direct_shear(normal_kpa=75.0, c_kpa=0.0, phi_deg=35.0, peak_factor=1.15, box_length_mm=600.0,
                 max_strain=0.1, n=300, noise=0.01, seed=0, rng=None) -> Curve:
    """Direct shear: tau rises to a peak (peak_factor x the end strength) and softens to
    c + sigma_n tan(phi); dilation follows the stress hump. Columns in mm and kPa."""
    rng = _rng(rng, seed)
    x = np.linspace(0.0, max_strain, n)
    tau_end = c_kpa + normal_kpa * np.tan(np.radians(phi_deg))
    rise = 1.0 - np.exp(-x / 0.004)
    hump = (peak_factor - 1.0) * (x / 0.02) * np.exp(1.0 - x / 0.02)
    tau = tau_end * (rise + hump * rise)
    taun = tau * (1.0 + noise * rng.standard_normal(n))
    taun[0] = 0.0
    disp = x * box_length_mm
    normal = 0.2 * disp * np.tanh(disp / 20.0) - 0.05 * disp * np.exp(-disp / 5.0)
    return Curve("direct_shear", {"normal_stress_kpa": float(normal_kpa), "box_length_mm": float(box_length_mm)},
                 {"shear_displacement_mm": disp, "shear_strain": x, "shear_stress_kpa": taun,
                  "normal_displacement_mm": normal})


def true_triaxial(b=0.0, mean_kpa=2400.0, phi_compression_deg=40.0, criterion="lade_duncan", M=1.2, lam=1.5,
                  A2=-3.05, C=-0.06, max_strain=0.12, n=300, noise=0.003, seed=0, rng=None) -> Curve:
    """Constant-p true triaxial test at ratio b whose failure state lies on ``criterion`` calibrated
    at phi_compression_deg; strains follow Eqs. 7-8 (A2, C) and Nova's dilatancy (M, lam) for eps_v."""
    rng = _rng(rng, seed)
    p = mean_kpa * 1e3
    s = np.sin(np.radians(phi_compression_deg))
    t0 = 2 * p * s / (1 - s / 3.0)  # MC state at b = 0 with this phi
    crit = fit_criterion(criterion, *[np.array([v]) for v in stress_state(p, 0.0, t0)])
    q_f = float(crit.q_at_failure(p, b))
    e1 = np.linspace(0.0, max_strain, n)
    q = q_f * np.tanh(e1 / 0.01)
    eta = q / p
    k2, k3 = float(deviatoric_ratio_e2(b, A2, C)), float(deviatoric_ratio_e3(b, A2, C))
    # deviatoric strains e1d, k2 e1d, k3 e1d; eps_d = sqrt(2)/3 sqrt(sum of squared differences) * e1d
    c_d = np.sqrt(2.0) / 3.0 * np.sqrt((1 - k2) ** 2 + (k2 - k3) ** 2 + (k3 - 1) ** 2)
    eps_v = np.zeros(n)
    e1d = np.zeros(n)
    for i in range(1, n):
        d = lam * (M - 0.5 * (eta[i] + eta[i - 1]))
        de1 = e1[i] - e1[i - 1]
        # de1 = de1d + d eps_v / 3 and d eps_v = d c_d de1d
        de1d = de1 / (1.0 + d * c_d / 3.0)
        e1d[i] = e1d[i - 1] + de1d
        eps_v[i] = eps_v[i - 1] + d * c_d * de1d
    eps2 = k2 * e1d + eps_v / 3.0
    eps3 = k3 * e1d + eps_v / 3.0
    qn = q * (1.0 + noise * rng.standard_normal(n))
    return Curve("true_triaxial", {"mean_stress_kpa": float(mean_kpa), "b": float(b)},
                 {"major_strain": e1, "q_kpa": qn / 1e3, "p_kpa": np.full(n, mean_kpa), "volumetric_strain": eps_v,
                  "strain_2": eps2, "strain_3": eps3})
