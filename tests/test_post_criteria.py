"""Failure criteria: exact calibration, known behaviour across b, traces, table, bad input."""
import math

import numpy as np
import pytest

from yade_lab.errors import LabInputError
from yade_lab.post import (CRITERIA, criteria_table, deviator_stress, fit_criterion, friction_angle_mobilised,
                           meridian_trace, pi_plane_coordinates, pi_plane_trace, principal_stresses_from_pqb,
                           stress_state)

P = 2.4e6  # Pa


def compression_point(phi_deg, p=P):
    """(s1, s2, s3) arrays of one triaxial compression state at mean stress p with friction angle phi."""
    s = math.sin(math.radians(phi_deg))
    t = 2 * p * s / (1 - s / 3.0)
    return [np.array([v]) for v in stress_state(p, 0.0, t)]


def two_pressures(phi_low, phi_high, p_low=0.8e6, p_high=4.8e6):
    pts = [compression_point(phi_low, p_low), compression_point(phi_high, p_high)]
    return [np.concatenate([pts[0][i], pts[1][i]]) for i in range(3)]


@pytest.mark.parametrize("name", ["drucker_prager", "mohr_coulomb", "matsuoka_nakai", "lade_duncan"])
@pytest.mark.parametrize("phi", [20.0, 35.0, 45.0])
def test_criterion_passes_exactly_through_its_calibration_point(name, phi):
    s1, s2, s3 = compression_point(phi)
    crit = fit_criterion(name, s1, s2, s3)
    assert crit.friction_angle(P, 0.0) == pytest.approx(phi, abs=1e-9)
    assert crit.q_at_failure(P, 0.0) == pytest.approx(float(deviator_stress(s1, s2, s3)[0]), rel=1e-12)
    assert crit.failure_ratio(s1[0], s2[0], s3[0]) == pytest.approx(0.0, abs=1e-12)


def test_lade_curved_passes_through_both_calibration_points_and_bends_down():
    s1, s2, s3 = two_pressures(44.0, 40.0)
    crit = fit_criterion("lade", s1, s2, s3)
    assert crit.params["m"] > 0  # k1 falls with the mean stress
    assert crit.friction_angle(0.8e6, 0.0) == pytest.approx(44.0, abs=1e-9)
    assert crit.friction_angle(4.8e6, 0.0) == pytest.approx(40.0, abs=1e-9)
    p = np.array([0.5e6, 1e6, 2e6, 4e6])
    _, q = meridian_trace(crit, p)
    assert np.all(np.diff(q / p) < 0)  # curved meridian: q/p falls with p


def test_lade_curved_recovers_m_and_eta1():
    m, eta1, pa = 0.25, 60.0, 101.325e3
    ps = np.array([0.8e6, 1.6e6, 3.2e6, 8.0e6])
    pts = []
    from yade_lab.post.criteria import Criterion
    truth = Criterion("lade", {"m": m, "eta1": eta1, "p_a": pa})
    for p in ps:
        pts.append(truth.failure_stresses(p, 0.0))
    s1, s2, s3 = (np.array([x[i] for x in pts]) for i in range(3))
    crit = fit_criterion("lade", s1, s2, s3)
    assert crit.params["m"] == pytest.approx(m, rel=1e-9)
    assert crit.params["eta1"] == pytest.approx(eta1, rel=1e-9)


def test_lade_curved_needs_two_mean_stresses():
    with pytest.raises(LabInputError):
        fit_criterion("lade", *compression_point(40.0))


@pytest.mark.parametrize("phi", [25.0, 35.0, 45.0])
def test_matsuoka_nakai_gives_the_same_phi_at_b_one(phi):
    crit = fit_criterion("matsuoka_nakai", *compression_point(phi))
    assert crit.friction_angle(P, 1.0) == pytest.approx(phi, abs=1e-9)
    assert crit.friction_angle(P, 0.5) > phi  # and a higher one in between


@pytest.mark.parametrize("phi", [25.0, 35.0, 45.0])
def test_lade_duncan_gives_a_higher_phi_at_b_one(phi):
    crit = fit_criterion("lade_duncan", *compression_point(phi))
    assert crit.friction_angle(P, 1.0) > phi + 1.0


@pytest.mark.parametrize("phi", [25.0, 30.0, 35.0])
def test_drucker_prager_matched_in_compression_overestimates_in_extension(phi):
    dp = fit_criterion("drucker_prager", *compression_point(phi))
    mn = fit_criterion("matsuoka_nakai", *compression_point(phi))
    ld = fit_criterion("lade_duncan", *compression_point(phi))
    phi_ext = dp.friction_angle(P, 1.0)
    assert phi_ext > phi + 10.0
    assert phi_ext > ld.friction_angle(P, 1.0) > mn.friction_angle(P, 1.0)
    # by hand for phi = 30: M = 1.2, t = 1.2 p at b = 1, phi = asin(1.2 / (2 - 0.4)) = 48.59 deg
    if phi == 30.0:
        assert phi_ext == pytest.approx(math.degrees(math.asin(0.75)), abs=1e-9)


def test_drucker_prager_without_compressive_failure_state_gives_documented_nan():
    dp = fit_criterion("drucker_prager", *compression_point(50.0))
    assert math.isnan(dp.friction_angle(P, 1.0))


def test_mohr_coulomb_phi_is_independent_of_b():
    mc = fit_criterion("mohr_coulomb", *compression_point(33.0))
    for b in (0.0, 0.2, 0.5, 0.8, 1.0):
        assert mc.friction_angle(P, b) == pytest.approx(33.0, abs=1e-9)


def test_criteria_table_on_points_from_lade_duncan():
    truth = fit_criterion("lade_duncan", *compression_point(40.0))
    bs = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    pts = [truth.failure_stresses(P, b) for b in bs]
    s1, s2, s3 = (np.array([x[i] for x in pts]) for i in range(3))
    table = criteria_table(s1, s2, s3)
    crits = table["criteria"]
    assert set(crits) == {"drucker_prager", "mohr_coulomb", "matsuoka_nakai", "lade_duncan"}
    assert "lade" in table["skipped"]
    assert crits["lade_duncan"]["rmse_phi_deg"] < 1e-8
    assert crits["matsuoka_nakai"]["rmse_phi_deg"] > 1.0  # MN underestimates LD-like data
    assert all(e < 1e-8 for e in crits["matsuoka_nakai"]["phi_error_deg"][:1])
    assert crits["mohr_coulomb"]["phi_error_deg"][-1] < -1.0  # too conservative
    assert [pt["b"] for pt in table["points"]] == pytest.approx(bs, abs=1e-12)


def test_criteria_table_needs_a_compression_point():
    s = principal_stresses_from_pqb(np.array([P, P]), np.array([2e6, 2e6]), np.array([0.5, 1.0]))
    with pytest.raises(LabInputError):
        criteria_table(*s)


def test_criteria_reject_bad_points():
    with pytest.raises(LabInputError):
        fit_criterion("lade_duncan", [1e5], [1e5], [1e5])  # isotropic
    with pytest.raises(LabInputError):
        fit_criterion("lade_duncan", [1e5], [0.0], [-1e4])  # tension
    with pytest.raises(LabInputError):
        fit_criterion("tresca", *compression_point(30.0))
    with pytest.raises(LabInputError):
        fit_criterion("mohr_coulomb", [3e5, np.nan], [1e5, 1e5], [1e5, 1e5])


def test_pi_plane_traces():
    s1, s2, s3 = compression_point(35.0)
    q0 = float(deviator_stress(s1, s2, s3)[0])
    dp = fit_criterion("drucker_prager", s1, s2, s3)
    x, y = pi_plane_trace(dp, P)
    assert np.hypot(x, y) == pytest.approx(np.full(x.size, math.sqrt(2 / 3) * q0), rel=1e-9)  # a circle
    assert (x[0], y[0]) == (x[-1], y[-1])  # closed
    for name in ("mohr_coulomb", "matsuoka_nakai", "lade_duncan"):
        crit = fit_criterion(name, s1, s2, s3)
        x, y = pi_plane_trace(crit, P)
        r = np.hypot(x, y)
        assert r.max() == pytest.approx(math.sqrt(2 / 3) * q0, rel=1e-9)  # compression corners
        # the compression corner lies on axis 1 (pointing up)
        cx, cy = pi_plane_coordinates(s1, s2, s3)
        assert (cx[0], cy[0]) == pytest.approx((0.0, math.sqrt(2 / 3) * q0), abs=1e-6 * q0)


def test_measured_phi_of_a_state_matches_prediction_formula():
    mc = fit_criterion("mohr_coulomb", *compression_point(30.0))
    s = mc.failure_stresses(P, 0.4)
    assert friction_angle_mobilised(*s) == pytest.approx(30.0, abs=1e-9)


def test_every_criterion_has_a_name_in_the_registry():
    assert set(CRITERIA) == {"drucker_prager", "mohr_coulomb", "matsuoka_nakai", "lade_duncan", "lade"}
