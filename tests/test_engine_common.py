"""Pure helpers of the engine layer that need no YADE."""
import pytest

from yade_lab.engine.common import interleaved_ratio


def test_interleaved_ratio_order_steps_and_ratio():
    """A B B A: the bare segments run the lab segment's steps, and the ratio is mean(lab) / mean(bare)."""
    lab_rates = iter([100.0, 140.0])
    bare_rates = iter([200.0, 160.0])
    calls = []

    def lab():
        calls.append("lab")
        return 1234, next(lab_rates)

    def bare(steps):
        calls.append(("bare", steps))
        return next(bare_rates)

    r = interleaved_ratio(lab, bare, repeats=2)
    assert r["order"] == ["lab", "bare", "bare", "lab"]
    assert calls == ["lab", ("bare", 1234), ("bare", 1234), "lab"]
    assert r["lab_particle_steps_per_s"] == pytest.approx(120.0)
    assert r["bare_particle_steps_per_s"] == pytest.approx(180.0)
    assert r["lab_over_bare"] == pytest.approx(120.0 / 180.0)
    assert [s["steps"] for s in r["segments"]] == [1234] * 4


@pytest.mark.yade
@pytest.mark.parametrize("card_name, changes", [("rockfill-seed000-table3.yaml", {}),
                                                 ("clay-seed000-table1.yaml", {"rolling_resistance": 0.3})])
def test_contact_law_without_precomputed_rotations_is_bitwise_the_same(card_name, changes):
    """interaction_loop switches off ScGeom6D's precomputed total rotations (updateRotations): the incremental
    moment law never reads them. A bonded and a rolling packing settling under gravity onto a box floor give
    bitwise the same positions, angular velocities, forces and moments either way."""
    import os
    import numpy as np
    from yade_lab.cards import load_card
    from yade_lab.engine import load_yade
    from yade_lab.engine.contact import interaction_loop, make_particle_material, make_wall_material
    Y = load_yade()
    O = Y.O
    card = load_card(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "materials",
                                  card_name)).with_values(**changes)
    assert card.has_rolling_resistance
    r = 0.5 * float(card["diameter"])

    def run(update_rotations):
        O.reset()
        rng = np.random.default_rng(3)
        mat, wall = make_particle_material(card, 2600.0, r), make_wall_material(card)
        O.materials.append(mat)
        for i in range(5):  # a column of spheres a little smaller than their lattice, in a box, spun at random
            for j in range(5):
                for k in range(6):
                    b = Y.utils.sphere((r + 2 * r * i, r + 2 * r * j, r + 2 * r * k),
                                       r * (1 - 0.04 * rng.uniform()), material=mat)
                    b.state.angVel = tuple(rng.normal(0.0, 20.0, 3))
                    O.bodies.append(b)
        for centre, half in (((5 * r, 5 * r, -r), (6 * r, 6 * r, r)), ((-r, 5 * r, 6 * r), (r, 6 * r, 7 * r)),
                             ((11 * r, 5 * r, 6 * r), (r, 6 * r, 7 * r)), ((5 * r, -r, 6 * r), (6 * r, r, 7 * r)),
                             ((5 * r, 11 * r, 6 * r), (6 * r, r, 7 * r))):
            O.bodies.append(Y.utils.box(centre, half, fixed=True, material=wall))
        loop = interaction_loop(card)
        sphere_sphere = [g for g in loop.geomDispatcher.functors if isinstance(g, Y.Ig2_Sphere_Sphere_ScGeom6D)]
        assert len(sphere_sphere) == 1 and not sphere_sphere[0].updateRotations
        sphere_sphere[0].updateRotations = update_rotations
        O.engines = [Y.ForceResetter(), Y.InsertionSortCollider([Y.Bo1_Sphere_Aabb(), Y.Bo1_Box_Aabb()]), loop,
                     Y.NewtonIntegrator(damping=0.2, gravity=(0, 0, -500.0))]
        O.dt = 0.3 * Y.utils.PWaveTimeStep()
        for _ in range(1500):
            O.step()
        state = np.array([list(b.state.pos) + list(b.state.angVel) for b in O.bodies])
        forces = np.array([list(O.forces.f(b.id)) + list(O.forces.t(b.id)) for b in O.bodies])
        contacts = O.interactions.countReal()
        return state, forces, contacts

    fast, slow = run(False), run(True)
    assert fast[2] > 150  # the packing is in contact with itself and the walls
    assert np.abs(fast[1][:, 3:]).max() > 0  # moments act
    assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1]) and fast[2] == slow[2]
