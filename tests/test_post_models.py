"""Models recover their own parameters from self-generated data with seeded noise.

Stated tolerances (about 5-10 standard errors of the seeded noise, so the tests are not flaky
yet catch a wrong formula): stress-dilatancy M within 0.01, lambda within 2 %, alpha within
0.02; Lode shape K within 0.01 and a within 0.02; Eqs. 7-8 A2 and C within 0.06; fabric alpha
within 0.03 and theta0 within 3 degrees.
"""
import math

import numpy as np
import pytest

from yade_lab.errors import LabInputError
from yade_lab.post import (STRESS_DILATANCY_MODELS, circle_overlap_area, deviatoric_ratio_e2,
                           dilatancy_angle_direct_shear, dilatancy_angle_triaxial, end_state,
                           fabric_anisotropy, fabric_anisotropy_planes, find_peak, fit_lode_dependence,
                           fit_principal_strain_relations, fit_stress_dilatancy, friction_angle_from_qp,
                           incremental_dilatancy, lode_angle_from_b, M_from_friction_angle,
                           mohr_coulomb_envelope, moving_average, plane_strain_b, rectangular_contact_area,
                           shape_function, shear_strain, stress_dilatancy_data, value_at)
from yade_lab.post.fabric import sample_angles
from yade_lab.post.synthetic import drained_triaxial

ETA = np.linspace(0.2, 1.6, 200)
TRUE = {
    "roscoe": {"M": 1.25},
    "rowe": {"M": 1.25},
    "nova": {"M": 1.25, "lam": 1.6},
    "lagioia": {"M": 1.25, "lam": 1.4, "alpha": 0.3},
}


@pytest.mark.parametrize("model", list(TRUE))
def test_stress_dilatancy_models_recover_their_parameters(model):
    rng = np.random.default_rng(42)
    d = STRESS_DILATANCY_MODELS[model](ETA, **TRUE[model]) + 0.01 * rng.standard_normal(ETA.size)
    fit = fit_stress_dilatancy(ETA, d, model)
    assert fit.params["M"] == pytest.approx(TRUE[model]["M"], abs=0.01)
    if "lam" in TRUE[model]:
        assert fit.params["lambda"] == pytest.approx(TRUE[model]["lam"], rel=0.02)
    if "alpha" in TRUE[model]:
        assert fit.params["alpha"] == pytest.approx(TRUE[model]["alpha"], abs=0.02)
    assert fit.rmse == pytest.approx(0.01, rel=0.2)  # the residual is the noise
    assert all(np.isfinite(v) and v > 0 for v in fit.errors.values())


@pytest.mark.parametrize("model", list(TRUE))
def test_stress_dilatancy_models_are_exact_without_noise(model):
    d = STRESS_DILATANCY_MODELS[model](ETA, **TRUE[model])
    fit = fit_stress_dilatancy(ETA, d, model)
    assert fit.params["M"] == pytest.approx(TRUE[model]["M"], rel=1e-7)
    assert fit.rmse < 1e-9


def test_roscoe_and_rowe_limits():
    assert STRESS_DILATANCY_MODELS["roscoe"](1.25, 1.25) == 0.0
    assert STRESS_DILATANCY_MODELS["rowe"](1.25, 1.25) == pytest.approx(0.0)
    # Rowe's d = 9 M / (3M + 9) at eta = 0
    assert STRESS_DILATANCY_MODELS["rowe"](0.0, 1.2) == pytest.approx(9 * 1.2 / (3 * 1.2 + 9))


def test_stress_dilatancy_fits_reject_bad_input():
    with pytest.raises(LabInputError):
        fit_stress_dilatancy([0.5, 0.6], [0.1, 0.0], "lagioia")  # 3 parameters, 2 points
    with pytest.raises(LabInputError):
        fit_stress_dilatancy([0.5], [0.1], "nova")
    with pytest.raises(LabInputError):
        fit_stress_dilatancy([0.5, np.nan, 0.7], [0.1, 0.0, -0.1], "nova")
    with pytest.raises(LabInputError):
        fit_stress_dilatancy([0.5, 0.6, 0.7], [0.1, 0.0], "roscoe")
    with pytest.raises(LabInputError):
        fit_stress_dilatancy([0.0, 0.6, 0.7], [0.1, 0.0, 0.1], "lagioia")  # eta = 0
    with pytest.raises(LabInputError):
        fit_stress_dilatancy(ETA, ETA, "cam-clay")


def test_end_to_end_dilatancy_from_strains_recovers_nova():
    """A drained path integrated with Nova's Eq. 11 gives M and lambda back from strains alone."""
    curve = drained_triaxial(100.0, phi_cs_deg=30.0, phi_peak_deg=36.0, lam=1.3, M_dilatancy=1.1,
                             noise=0.0, n=2000)
    eps_a, eps_v = curve.columns["axial_strain"], curve.columns["volumetric_strain"]
    q, p = curve.columns["q_kpa"] * 1e3, curve.columns["p_kpa"] * 1e3
    eta, d = stress_dilatancy_data(p, q, eps_v, eps_a - eps_v / 3.0, window=5)
    fit = fit_stress_dilatancy(eta[5:], d[5:], "nova")  # past the first window
    assert fit.params["M"] == pytest.approx(1.1, abs=0.01)
    assert fit.params["lambda"] == pytest.approx(1.3, rel=0.02)


def test_incremental_dilatancy_smoothing_on_noisy_quadratic():
    rng = np.random.default_rng(7)
    eps_d = np.linspace(0, 0.2, 1001)
    eps_v = 0.5 * eps_d - 5.0 * eps_d ** 2 + 2e-5 * rng.standard_normal(eps_d.size)
    d = incremental_dilatancy(eps_v, eps_d, window=51)
    exact = 0.5 - 10.0 * eps_d
    interior = slice(30, -30)
    assert np.max(np.abs(d[interior] - exact[interior])) < 0.02


def test_lode_shape_function_limits():
    assert shape_function(0.0, 0.7, 0.3) == pytest.approx(1.0)
    assert shape_function(math.pi / 3, 0.7, 0.3) == pytest.approx(0.7)
    assert shape_function(math.pi / 6, 1.0, 0.0) == pytest.approx(1.0)


@pytest.mark.parametrize("K,a", [(0.75, 0.1), (0.8, -0.2), (1.3, 0.0)])
def test_lode_dependence_recovers_K_and_a(K, a):
    rng = np.random.default_rng(11)
    theta = lode_angle_from_b(np.linspace(0, 1, 9))
    values = 1.3 * shape_function(theta, K, a) * (1 + 0.002 * rng.standard_normal(theta.size))
    fit = fit_lode_dependence(theta, values, name="M")
    assert fit.params["value0"] == pytest.approx(1.3, abs=0.01)
    assert fit.params["K"] == pytest.approx(K, abs=0.01)
    assert fit.params["a"] == pytest.approx(a, abs=0.02)
    fixed = fit_lode_dependence(theta, values, value0=1.3)
    assert fixed.params["K"] == pytest.approx(K, abs=0.01)
    with pytest.raises(LabInputError):
        fit_lode_dependence(theta[:2], values[:2])


def test_principal_strain_relations_recover_paper_constants():
    rng = np.random.default_rng(13)
    b = np.linspace(0, 1, 5)
    k2 = deviatoric_ratio_e2(b, -3.05, -0.06) + 0.002 * rng.standard_normal(b.size)
    fit = fit_principal_strain_relations(b, k2)
    assert fit.params["A2"] == pytest.approx(-3.05, abs=0.06)
    assert fit.params["C"] == pytest.approx(-0.06, abs=0.06)
    assert fit.params["A3"] == pytest.approx(3.11, abs=0.06)
    assert fit.extra["b_ps_isochoric"] == pytest.approx(1 / 3.05, abs=0.01)
    assert deviatoric_ratio_e2(0.0, -3.05, -0.06) == pytest.approx(-0.5)  # e2 = e3 = -e1/2 at b = 0
    with pytest.raises(LabInputError):
        fit_principal_strain_relations([0.5, 0.5], [0.1, 0.1])


def test_plane_strain_b_by_interpolation():
    assert plane_strain_b([0.0, 0.25, 0.5, 0.75], [-0.5, -0.1, 0.3, 0.6]) == pytest.approx(0.3125)
    with pytest.raises(LabInputError):
        plane_strain_b([0.0, 0.5], [-0.5, -0.1])


def test_peak_detection_with_dem_noise():
    rng = np.random.default_rng(1)
    eps = np.linspace(0, 0.2, 800)
    q = 100 * (eps / 0.03) * np.exp(1 - eps / 0.03) + 60 * (1 - np.exp(-eps / 0.005))
    noisy = q * (1 + 0.03 * rng.standard_normal(eps.size))
    peak = find_peak(eps, noisy)
    assert peak.has_peak
    assert peak.strain == pytest.approx(eps[np.argmax(q)], abs=0.005)
    assert peak.value == pytest.approx(q.max(), rel=0.02)


def test_no_peak_when_maximum_at_end():
    rng = np.random.default_rng(2)
    eps = np.linspace(0, 0.2, 500)
    q = 100 * (1 - np.exp(-eps / 0.05)) * (1 + 0.01 * rng.standard_normal(eps.size))
    q[100] *= 1.08  # a single DEM spike early on is not a peak
    peak = find_peak(eps, q)
    assert not peak.has_peak
    assert "no peak" in peak.reason
    assert peak.index >= 450  # the maximum is still reported, at the end


def test_no_distinct_peak_when_drop_is_small():
    eps = np.linspace(0, 0.2, 500)
    q = 100 * (1 - np.exp(-eps / 0.01)) - 10 * eps  # maximum at 7 % strain, then about 1 % softening
    peak = find_peak(eps, q, min_drop=0.05)
    assert not peak.has_peak and "no distinct peak" in peak.reason


def test_single_point_and_sparse_curves():
    peak = find_peak([0.05], [100.0])
    assert not peak.has_peak and peak.value == 100.0
    st = end_state([0.05], q=[100.0])
    assert st.mean["q"] == 100.0 and st.std["q"] == 0.0 and not st.steady
    peak3 = find_peak([0.0, 0.01, 0.1], [0.0, 120.0, 80.0])
    assert peak3.has_peak and peak3.value == 120.0


def test_critical_state_mean_and_spread():
    rng = np.random.default_rng(3)
    eps = np.linspace(0, 0.3, 600)
    q = 200 * (1 - np.exp(-eps / 0.02)) + 2.0 * rng.standard_normal(eps.size)
    st = end_state(eps, q=q, p=q / 1.2)
    assert st.steady
    assert st.mean["q"] == pytest.approx(200.0, abs=1.0)
    assert st.std["q"] == pytest.approx(2.0, rel=0.3)
    assert st.strain_from >= 0.27 - 1e-12
    drifting = end_state(eps, q=100 + 1000 * eps)
    assert not drifting.steady


def test_peak_and_state_reject_bad_input():
    with pytest.raises(LabInputError):
        find_peak([0.0, 0.1], [1.0])
    with pytest.raises(LabInputError):
        find_peak([0.0, np.nan], [1.0, 2.0])
    with pytest.raises(LabInputError):
        find_peak([], [])
    with pytest.raises(LabInputError):
        value_at([0.0, 0.04], [0.0, 1.0], 0.05)  # no extrapolation


def test_friction_angle_from_qp_line():
    rng = np.random.default_rng(4)
    p = np.array([100e3, 200e3, 400e3])
    M = M_from_friction_angle(30.0)
    q = M * p * (1 + 0.01 * rng.standard_normal(3))
    fit = friction_angle_from_qp(p, q)
    assert fit["phi_deg"] == pytest.approx(30.0, abs=0.5)
    assert fit["phi_se_deg"] < 0.5
    one = friction_angle_from_qp([100e3], [M * 100e3])
    assert one["phi_deg"] == pytest.approx(30.0, abs=1e-9) and math.isnan(one["phi_se_deg"])
    with pytest.raises(LabInputError):
        friction_angle_from_qp([100e3, -1.0], [1.0, 1.0])


def test_mohr_coulomb_envelope_of_paper_000_table_4():
    env = mohr_coulomb_envelope([50e3, 75e3, 100e3], [61e3, 70.2e3, 87.6e3])
    assert env["tan_phi"] == pytest.approx(0.532, rel=1e-9)
    assert env["c_pa"] == pytest.approx(33033.33, rel=1e-5)
    assert env["phi_deg"] == pytest.approx(math.degrees(math.atan(0.532)), rel=1e-9)
    assert env["c_se_pa"] > 0 and env["phi_se_deg"] > 0


def test_mohr_coulomb_envelope_recovers_c_and_phi():
    rng = np.random.default_rng(5)
    sn = np.array([50e3, 100e3, 150e3, 200e3, 300e3])
    tau = 20e3 + sn * math.tan(math.radians(35)) + 0.5e3 * rng.standard_normal(sn.size)
    env = mohr_coulomb_envelope(sn, tau)
    assert env["phi_deg"] == pytest.approx(35.0, abs=0.5)
    assert env["c_pa"] == pytest.approx(20e3, abs=2e3)
    two = mohr_coulomb_envelope(sn[:2], tau[:2])
    assert math.isnan(two["c_se_pa"])  # documented: no degree of freedom left
    with pytest.raises(LabInputError):
        mohr_coulomb_envelope([50e3, 50e3], [30e3, 31e3])  # one normal stress only
    with pytest.raises(LabInputError):
        mohr_coulomb_envelope([50e3], [30e3])
    origin = mohr_coulomb_envelope([50e3], [35e3], through_origin=True)
    assert origin["tan_phi"] == pytest.approx(0.7)


def test_shear_box_areas():
    D, R = 0.6, 0.3
    assert circle_overlap_area(D, 0.0) == pytest.approx(math.pi * R * R)
    assert circle_overlap_area(D, R) == pytest.approx(2 * R * R * math.pi / 3 - math.sqrt(3) / 2 * R * R)
    assert circle_overlap_area(D, 2 * R) == pytest.approx(0.0, abs=1e-15)
    assert circle_overlap_area(D, 1.0) == 0.0
    # Monte-Carlo check at d = 0.1 m
    rng = np.random.default_rng(6)
    pts = rng.uniform(-R, R, (400000, 2))
    inside = (np.hypot(pts[:, 0], pts[:, 1]) < R) & (np.hypot(pts[:, 0] - 0.1, pts[:, 1]) < R)
    assert circle_overlap_area(D, 0.1) == pytest.approx(inside.mean() * (2 * R) ** 2, rel=0.01)
    assert rectangular_contact_area(0.3, 0.3, 0.03) == pytest.approx(0.3 * 0.27)
    assert rectangular_contact_area(0.3, 0.3, 0.5) == 0.0
    assert shear_strain(30.0, 600.0) == pytest.approx([0.05])
    with pytest.raises(LabInputError):
        circle_overlap_area(-1.0, 0.1)


def test_dilatancy_angles():
    eps_a = np.linspace(0, 0.1, 50)
    psi = dilatancy_angle_triaxial(eps_a, -0.5 * eps_a)  # r = -0.5: sin(psi) = 0.5 / 2.5
    assert psi == pytest.approx(np.full(50, math.degrees(math.asin(0.2))))
    assert dilatancy_angle_triaxial(eps_a, 0 * eps_a) == pytest.approx(np.zeros(50), abs=1e-12)
    dh = np.linspace(0, 30, 40)
    assert dilatancy_angle_direct_shear(dh, 0.2 * dh) == pytest.approx(np.full(40, math.degrees(math.atan(0.2))))


def test_fabric_anisotropy_recovers_alpha_and_direction():
    rng = np.random.default_rng(8)
    theta = sample_angles(20000, 0.4, 30.0, rng)
    normals = np.column_stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)])
    signs = rng.choice([-1.0, 1.0], size=(theta.size, 1))  # n and -n are the same contact
    res = fabric_anisotropy(normals * signs, "XY")
    assert res["alpha"] == pytest.approx(0.4, abs=0.03)
    assert res["theta0_deg"] == pytest.approx(30.0, abs=3.0)


def test_fabric_isotropic_normals_in_three_planes():
    rng = np.random.default_rng(9)
    normals = rng.standard_normal((20000, 3))
    planes = fabric_anisotropy_planes(normals)
    assert set(planes) == {"XY", "YZ", "ZX"}
    assert all(v["alpha"] < 0.04 for v in planes.values())
    with pytest.raises(LabInputError):
        fabric_anisotropy(np.ones((5, 2)))
    with pytest.raises(LabInputError):
        fabric_anisotropy(normals, "XX")


def test_moving_average_keeps_length_and_constant():
    y = np.full(20, 3.0)
    assert moving_average(y, 5) == pytest.approx(y)
