"""Irregular particles as two-sphere clumps (card: particle_shape: clump)."""
import math

import numpy as np
import pytest

from yade_lab.cards import validate_card
from yade_lab.engine.contact import dyad_geometry


@pytest.mark.parametrize("ar", [1.0, 1.2, 1.5, 2.0, 2.5])
def test_dyad_keeps_the_particle_volume(ar):
    vol = 4 / 3 * math.pi * 0.0025 ** 3
    r, s = dyad_geometry(vol, ar)
    assert (2 * r + s) / (2 * r) == pytest.approx(ar)
    lens = math.pi * (4 * r + s) * (2 * r - s) ** 2 / 12 if s < 2 * r else 0.0
    assert 2 * 4 / 3 * math.pi * r ** 3 - lens == pytest.approx(vol, rel=1e-12)


@pytest.mark.yade
def test_clump_specimen_mass_and_shape_effect(tmp_path):
    from yade_lab.engine import load_yade
    from yade_lab.engine.triaxial import run_triaxial
    from yade_lab.experiments import clay_triaxial as ct
    from yade_lab.spec import validate_params
    Y = load_yade()
    base = dict(stiffness=3.5e4, friction=0.3, diameter=0.005, bulk_density=1900, damping=0.0)
    params = validate_params(ct.PARAMS, dict(n_particles=200, confining_kpa=100, records=20, drainage="drained",
                                             axial_strain_max=0.06))
    spheres = run_triaxial(validate_card(base), params, seed=3)
    clumps = run_triaxial(validate_card(dict(base, particle_shape="clump", clump_aspect_ratio=1.5)), params, seed=3)
    O = Y.O
    rho = clumps["info"]["preparation"]["density"]
    target = rho * 4 / 3 * math.pi * 0.0025 ** 3
    masses = np.array([b.state.mass for b in O.bodies if b.isClump])
    assert len(masses) == 200
    # mass balance: each clump has the mass of the sphere it stands for
    assert np.allclose(masses, target, rtol=1e-9)
    assert clumps["info"]["void_ratio_at_shear_start"] > 0
    inertia = np.array([list(b.state.inertia) for b in O.bodies if b.isClump])
    assert np.all(inertia > 0)
    # a dyad is elongated: its principal inertia differs between the long axis and the two others
    ratio = inertia.max(axis=1) / inertia.min(axis=1)
    assert np.all(ratio > 1.2)
    for run in (spheres, clumps):
        assert run["checks"]["wall_vs_contact_stress"]["ok"]
        assert abs(run["checks"]["energy_balance"]["relative_residual"]) < 0.05
    qp = lambda r: np.mean(r["series"]["q"][-5:] / r["series"]["p"][-5:])
    assert qp(clumps) > qp(spheres) * 1.2  # shape adds strength
