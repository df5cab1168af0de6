"""Hand-computed invariants, b and Lode angle limits, sign conventions, M-phi round trips."""
import math

import numpy as np
import pytest

from yade_lab.errors import LabInputError
from yade_lab.post import (M_from_friction_angle, b_from_lode_angle, b_value, deviator_stress,
                           deviatoric_principal_strains, deviatoric_strain, friction_angle_from_M,
                           friction_angle_mobilised, invariants_from_tensors, lode_angle, lode_angle_from_b,
                           mean_stress, octahedral_modulus, principal_stresses_from_pqb,
                           principal_stresses_from_yade, principal_values, stress_invariants,
                           volumetric_strain, yade_to_geotechnical)

TOL = 1e-12


def test_triaxial_compression_by_hand():
    s = (300.0, 100.0, 100.0)
    assert mean_stress(*s) == pytest.approx(500 / 3, rel=TOL)
    assert deviator_stress(*s) == pytest.approx(200.0, rel=TOL)
    assert b_value(*s) == pytest.approx(0.0, abs=TOL)
    assert lode_angle(*s) == pytest.approx(0.0, abs=TOL)
    assert friction_angle_mobilised(*s) == pytest.approx(30.0, rel=TOL)  # asin(200/400)


def test_triaxial_extension_by_hand():
    s = (300.0, 300.0, 100.0)
    assert mean_stress(*s) == pytest.approx(700 / 3, rel=TOL)
    assert deviator_stress(*s) == pytest.approx(200.0, rel=TOL)
    assert b_value(*s) == pytest.approx(1.0, rel=TOL)
    assert lode_angle(*s) == pytest.approx(math.pi / 3, rel=TOL)


def test_intermediate_b_half_by_hand():
    s = (300.0, 200.0, 100.0)
    assert deviator_stress(*s) == pytest.approx(math.sqrt(30000.0), rel=TOL)
    assert b_value(*s) == pytest.approx(0.5, rel=TOL)
    assert lode_angle(*s) == pytest.approx(math.pi / 6, rel=TOL)


def test_pure_shear_by_hand():
    s = (100.0, 0.0, -100.0)
    assert mean_stress(*s) == pytest.approx(0.0, abs=TOL)
    assert deviator_stress(*s) == pytest.approx(math.sqrt(30000.0), rel=TOL)
    assert b_value(*s) == pytest.approx(0.5, rel=TOL)
    assert lode_angle(*s) == pytest.approx(math.pi / 6, rel=TOL)


def test_order_of_principal_stresses_does_not_matter():
    assert b_value(100.0, 300.0, 200.0) == pytest.approx(0.5)
    assert lode_angle(100.0, 100.0, 300.0) == pytest.approx(0.0, abs=TOL)


def test_isotropic_state_gives_documented_nan():
    assert math.isnan(b_value(100.0, 100.0, 100.0))
    assert math.isnan(lode_angle(100.0, 100.0, 100.0))
    assert deviator_stress(100.0, 100.0, 100.0) == 0.0


def test_strain_invariants_by_hand():
    # isochoric triaxial compression: eps_d = 2/3 (e1 - e3) = e1
    assert volumetric_strain(0.01, -0.005, -0.005) == pytest.approx(0.0, abs=TOL)
    assert deviatoric_strain(0.01, -0.005, -0.005) == pytest.approx(0.01, rel=TOL)
    # drained triaxial: eps_d = e_a - eps_v / 3
    assert deviatoric_strain(0.02, -0.004, -0.004) == pytest.approx(0.02 - 0.012 / 3, rel=TOL)
    # isochoric plane strain: eps_d = 2 e1 / sqrt(3)
    assert deviatoric_strain(0.01, 0.0, -0.01) == pytest.approx(0.02 / math.sqrt(3), rel=TOL)
    e = deviatoric_principal_strains(0.03, 0.0, 0.0)
    assert e == pytest.approx((0.02, -0.01, -0.01), rel=TOL)


def test_work_conjugacy_of_q_and_eps_d_in_triaxial():
    # axisymmetric: s1 d e1 + 2 s3 d e3 == p d eps_v + q d eps_d
    s1, s3, de1, de3 = 300.0, 100.0, 0.002, -0.0004
    work = s1 * de1 + 2 * s3 * de3
    p, q = mean_stress(s1, s3, s3), deviator_stress(s1, s3, s3)
    assert p * volumetric_strain(de1, de3, de3) + q * deviatoric_strain(de1, de3, de3) == pytest.approx(work, rel=TOL)


def test_b_and_lode_angle_limits_and_round_trip():
    assert lode_angle_from_b(0.0) == pytest.approx(0.0, abs=TOL)
    assert lode_angle_from_b(1.0) == pytest.approx(math.pi / 3, rel=TOL)
    assert lode_angle_from_b(0.5) == pytest.approx(math.pi / 6, rel=TOL)
    b = np.linspace(0, 1, 11)
    assert b_from_lode_angle(lode_angle_from_b(b)) == pytest.approx(b, abs=1e-12)
    with pytest.raises(LabInputError):
        lode_angle_from_b(1.2)
    with pytest.raises(LabInputError):
        b_from_lode_angle(2.0)


def test_principal_stresses_from_p_q_b_round_trip():
    for b in (0.0, 0.3, 1.0):
        s = principal_stresses_from_pqb(200e3, 150e3, b)
        assert mean_stress(*s) == pytest.approx(200e3, rel=TOL)
        assert deviator_stress(*s) == pytest.approx(150e3, rel=TOL)
        assert b_value(*s) == pytest.approx(b, abs=1e-12)


def test_principal_values_of_rotated_tensor_and_yade_signs():
    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    geo = Q @ np.diag([300.0, 200.0, 100.0]) @ Q.T
    assert principal_values(geo) == pytest.approx([300.0, 200.0, 100.0], rel=1e-12)
    yade = -geo  # YADE: compression negative
    assert principal_stresses_from_yade(yade) == pytest.approx([300.0, 200.0, 100.0], rel=1e-12)
    assert yade_to_geotechnical(yade) == pytest.approx(geo)
    inv = invariants_from_tensors(np.stack([yade, yade]), np.stack([-0.01 * np.eye(3)] * 2))
    assert inv["p"] == pytest.approx([200.0, 200.0])
    assert inv["b"] == pytest.approx([0.5, 0.5])
    assert inv["eps_v"] == pytest.approx([0.03, 0.03])
    assert inv["eps_d"] == pytest.approx([0.0, 0.0], abs=1e-15)


def test_stress_invariants_match_tensor_formulas():
    rng = np.random.default_rng(5)
    A = rng.standard_normal((3, 3))
    T = A @ A.T
    s = principal_values(T)
    I1, I2, I3 = stress_invariants(*s)
    assert I1 == pytest.approx(np.trace(T))
    assert I2 == pytest.approx(0.5 * (np.trace(T) ** 2 - np.trace(T @ T)))
    assert I3 == pytest.approx(np.linalg.det(T))


def test_octahedral_modulus_of_linear_response():
    eps_d = np.linspace(0, 1e-3, 50)
    q = 3 * 40e6 * eps_d
    assert octahedral_modulus(q, eps_d) == pytest.approx(np.full(50, 120e6), rel=1e-9)


@pytest.mark.parametrize("phi", [0.0, 10.0, 25.0, 30.0, 44.0, 60.0])
def test_M_phi_round_trips(phi):
    for mode in ("compression", "extension"):
        assert friction_angle_from_M(M_from_friction_angle(phi, mode), mode) == pytest.approx(phi, abs=1e-10)


def test_M_of_30_degrees_by_hand():
    assert M_from_friction_angle(30.0) == pytest.approx(1.2, rel=TOL)
    assert M_from_friction_angle(30.0, "extension") == pytest.approx(6 / 7, rel=TOL)
    with pytest.raises(LabInputError):
        friction_angle_from_M(3.5)
    with pytest.raises(LabInputError):
        friction_angle_from_M(1.0, "sideways")


def test_bad_arrays_raise_lab_input_error():
    with pytest.raises(LabInputError) as err:
        mean_stress([1.0, 2.0], [1.0], [1.0, 2.0])
    assert err.value.file == "<array>"
    with pytest.raises(LabInputError):
        deviator_stress([1.0, np.nan], [1.0, 2.0], [0.0, 0.0])
    with pytest.raises(LabInputError):
        principal_values(np.eye(2))
    with pytest.raises(LabInputError):
        volumetric_strain(["a"], [1.0], [1.0])
