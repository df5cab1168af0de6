"""True-triaxial experiment (seed 002): stress-path arithmetic, size distribution, crushing strength, the
series report (no YADE), and tiny YADE cells: p and b held, axisymmetry at b = 0 and 1, crushing mass and
volume balance, clumps keeping mass and inertia."""
import json
import math
import os

import numpy as np
import pytest

from yade_lab.experiments import true_triaxial as tt

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CARD = os.path.join(REPO, "materials", "rockfill-seed002-table1.yaml")


# ---- stress path arithmetic (no YADE) -------------------------------------------------------------
@pytest.mark.parametrize("b", [0.0, 0.25, 0.355, 0.5, 0.75, 1.0])
def test_goals_keep_p_and_b(b):
    rng = np.random.default_rng(4)
    p = 2.4e6
    for s1 in p * (1 + rng.uniform(0.0, 1.2, 20)):
        s2, s3 = tt.stress_path_goals(s1, p, b)
        assert (s1 + s2 + s3) / 3 == pytest.approx(p, rel=1e-12)
        assert (s2 - s3) / (s1 - s3) == pytest.approx(b, abs=1e-12)
        assert s1 >= s2 - 1e-6 >= s3 - 2e-6


def test_goals_hand_values_and_bad_b():
    # b = 0: s2 = s3 = (3p - s1)/2; b = 1: s2 = s1, s3 = 3p - 2 s1; isotropic start stays isotropic
    assert tt.stress_path_goals(3.0, 2.0, 0.0) == pytest.approx((1.5, 1.5))
    assert tt.stress_path_goals(3.0, 2.0, 1.0) == pytest.approx((3.0, 0.0))
    assert tt.stress_path_goals(2.0, 2.0, 0.5) == pytest.approx((2.0, 2.0))
    with pytest.raises(ValueError):
        tt.stress_path_goals(3.0, 2.0, 1.5)


@pytest.mark.parametrize("b", [0.0, 0.3, 1.0])
def test_feed_forward_is_isochoric_and_parallel_to_the_stress_rate(b):
    r = np.array(tt.path_feed_forward(2.0, b))
    assert r[0] == 2.0 and r.sum() == pytest.approx(0.0, abs=1e-12)
    ds = np.array([2 - b, 2 * b - 1, -(1 + b)])
    assert np.cross(r, ds) == pytest.approx(np.zeros(3), abs=1e-12)


def test_stress_path_check_passes_and_fails():
    p = np.full(10, 2.4e6)
    q = np.linspace(0, 3e6, 10)
    ok = tt.check_stress_path(p * 1.01, np.full(10, 0.52), q, 2.4e6, 0.5, 0.04, 0.05, 0.3)
    assert ok["ok"] and ok["max_b_error"] == pytest.approx(0.02)
    bad_p = tt.check_stress_path(p * 1.06, np.full(10, 0.5), q, 2.4e6, 0.5, 0.04, 0.05, 0.3)
    assert not bad_p["ok"]
    b = np.full(10, 0.5)
    b[0] = 3.0  # b at q = 0 is not defined well: not checked
    assert tt.check_stress_path(p, b, q, 2.4e6, 0.5, 0.04, 0.05, 0.3)["ok"]
    b[-1] = 0.6
    assert not tt.check_stress_path(p, b, q, 2.4e6, 0.5, 0.04, 0.05, 0.3)["ok"]


def test_size_distribution_equal_volume_per_size_interval():
    d_min, d_max = tt.psd_bounds(0.014118, 2.4)
    assert d_min == pytest.approx(0.010, rel=1e-4) and d_max == pytest.approx(0.024, rel=1e-4)
    # Monte Carlo of n(d) ~ d^-3 on [10, 24] mm: number mean 14.1 mm, <d^3> as psd_mean_cube
    rng = np.random.default_rng(1)
    u = rng.uniform(size=400000)
    d = (d_min ** -2 - u * (d_min ** -2 - d_max ** -2)) ** -0.5
    assert d.mean() == pytest.approx(0.014118, rel=2e-3)
    assert np.mean(d ** 3) == pytest.approx(tt.psd_mean_cube(d_min, d_max), rel=5e-3)
    # equal solid volume in the lower and upper half of the size range (uniform by volume fraction)
    v = d ** 3
    mid = 0.5 * (d_min + d_max)
    assert v[d < mid].sum() / v.sum() == pytest.approx(0.5, abs=0.01)


def test_table1_stiffness_mapping_matches_the_card():
    from yade_lab.cards import load_card
    card = load_card(CARD)
    assert card["stiffness"] == pytest.approx(tt.contact_stiffness_from_table1(), rel=1e-3)
    assert card["friction"] == 0.40 and card["stiffness_ratio"] == 0.5 and card["wall_friction"] == 0.0
    assert card["density"] == 2600


def test_crushing_strength_size_effect_and_fragment_volume():
    params = {"crush_strength": 15e6, "crush_reference_diameter": 0.014, "crush_weibull_modulus": 3.0}
    u = math.exp(-1.0)  # (-ln u)^(1/m) = 1: the characteristic strength
    assert tt.crush_strength_of(0.014, params, u) == pytest.approx(15e6)
    assert tt.crush_strength_of(0.028, params, u) == pytest.approx(15e6 / 2)  # ~ d^(-3/m) = d^-1
    # the default: 4 x the Table 1 tensile strength, a survival probability exp(-(s / s0)^m (d / d0)^3)
    assert tt.PARAMS["crush_strength"].default == pytest.approx(4 * 15e6)
    r = 0.01
    assert 2 * tt.fragment_radius(r) ** 3 == pytest.approx(r ** 3, rel=1e-14)


def test_input_rules_and_series():
    from yade_lab.cards import load_card
    from yade_lab.errors import LabInputError
    from yade_lab.lab import build_specs
    from yade_lab.spec import validate_params
    card = load_card(CARD)
    with pytest.raises(LabInputError, match="crushing"):
        tt.validate(card.with_values(particle_shape="clump", clump_aspect_ratio=1.5),
                    validate_params(tt.PARAMS, {"crushing": True}))
    with pytest.raises(LabInputError, match="crush_min_diameter"):
        tt.validate(card, validate_params(tt.PARAMS, {"crushing": True, "crush_min_diameter": 0.02}))
    specs = build_specs("true-triaxial")
    assert len(specs) == 30 and {s.params["b"] for s in specs} == {0.0, 0.25, 0.5, 0.75, 1.0}
    quick = build_specs("true-triaxial", quick=True)
    assert [s.params["b"] for s in quick] == [0.0, 1.0] and quick[0].params["n_particles"] < 1000
    from yade_lab.batch_table import specs_from_table
    table = specs_from_table(os.path.join(REPO, "scripts", "true-triaxial-sweep.table"))
    assert sorted((s.params["mean_stress_kpa"], s.params["b"]) for s in table) == \
        sorted((s.params["mean_stress_kpa"], s.params["b"]) for s in specs)


def test_series_report_recovers_synthetic_lade_duncan_data(tmp_path):
    from yade_lab.measured import write_curve
    from yade_lab.post import cli
    from yade_lab.post.synthetic import true_triaxial
    files = []
    for p in (800.0, 2400.0, 8000.0):
        for b in (0.0, 0.25, 0.5, 0.75, 1.0):
            c = true_triaxial(b=b, mean_kpa=p, phi_compression_deg=46.0 - p / 2000.0, seed=int(10 * b + p))
            f = str(tmp_path / f"p{p:g}-b{b:g}.csv")
            write_curve(f, c)
            files.append(f)
    post = cli.main(files, str(tmp_path / "post"))
    rep = tt.series_summary(post, out=str(tmp_path / "post"))
    ref = rep["by_mean_stress_kpa"]["2400"]
    assert ref["closest_criterion"] == "lade_duncan"
    assert ref["principal_strains"]["eq7_8"]["A2"] == pytest.approx(-3.05, abs=0.05)
    assert ref["principal_strains"]["eq7_8"]["C"] == pytest.approx(-0.06, abs=0.05)
    assert rep["lade_k1_p"]["m"] > 0  # k1 falls with p: the curved meridian
    rows = {r["quantity"]: r for r in rep["table"]}
    assert rows["b_PS (eps2 = 0)"]["paper"] == 0.355
    for png in ("tt_p2400_curves.png", "tt_p2400_phi_b.png", "tt_p2400_pi_plane.png", "tt_lade_k1_p.png",
                "tt_meridian.png", "tt_p2400_M_lode.png"):
        assert (tmp_path / "post" / png).stat().st_size > 1000
    # every series number the regression compares (b_PS, Eqs. 7-8, criterion parameters) is found in the report
    from yade_lab import regression as reg
    q = reg.experiment_quantities({"series": rep, "all_checks_ok": True, "runs": []}, {},
                                  reg.tier_description(tt.REGRESSION, "full"))
    missing = [k for k, v in q.items() if v is None]
    assert not missing, missing
    assert q["series.by_mean_stress_kpa.2400.closest_criterion"] == "lade_duncan"
    assert q["series.by_mean_stress_kpa.2400.criteria.mohr_coulomb.params.phi_deg"] == pytest.approx(44.8, abs=0.5)


def test_regression_tiers_sweep_b_at_one_prepared_specimen():
    from yade_lab import regression as reg
    from yade_lab.lab import build_specs
    sub = reg.ExperimentSubject("true-triaxial")
    for tier, bs in (("quick", [0.0, 0.5, 1.0]), ("full", [0.0, 0.25, 0.5, 0.75, 1.0])):
        ref = sub.reference(tier)
        specs = build_specs("true-triaxial", sets=ref["sets"], quick=ref["quick"], seed=1,
                            series=ref["conditions"])
        assert [s.params["b"] for s in specs] == bs
        assert {s.params["mean_stress_kpa"] for s in specs} == {2400.0}
        assert len({json.dumps({k: s.params[k] for k in tt.PREPARATION_KEYS}, sort_keys=True) for s in specs}) == 1
        assert (specs[0].params["n_particles"] < 1000) == (tier == "quick")


def test_bare_replay_schedule_reproduces_the_lab_strains():
    """The bench's bare loop replays the lab test's cell deformation: per record interval the mean rates, so that
    the replayed log strains (constant rate per chunk) land on the recorded ones."""
    from yade_lab.bench import replay_schedule
    dt = 5e-6
    steps = np.array([0, 25, 50, 75, 75, 110])  # a repeated sample (0 steps) is skipped
    rng = np.random.default_rng(3)
    series = {"step": steps.astype(float)}
    for i in (1, 2, 3):
        series[f"strain_{i}"] = np.concatenate([[0.0], np.cumsum(rng.normal(0, 1e-3, len(steps) - 1))])
        series[f"strain_{i}"][4] = series[f"strain_{i}"][3]  # no steps, no deformation
    rows = replay_schedule(series, dt)
    assert [r[0] for r in rows] == [25, 25, 25, 35]
    for i in (1, 2, 3):
        replayed = np.cumsum([r[0] * r[i] * dt for r in rows])
        assert replayed == pytest.approx(np.delete(series[f"strain_{i}"], 4)[1:], rel=1e-12, abs=1e-15)


# ---- tiny YADE cells ----------------------------------------------------------------------------------
TINY = {"n_particles": 200, "records": 20, "major_strain_max": 0.02, "inertial_number": 2e-3,
        "mean_stress_kpa": 1600.0}


def _run(card, seed=2, **over):
    from yade_lab.spec import validate_params
    params = validate_params(tt.PARAMS, dict(TINY, **over))
    return tt.simulate(card, params, seed, cache_dir=os.environ["TT_TEST_CACHE"])


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("tt-cache"))
    os.environ["TT_TEST_CACHE"] = path
    return path


@pytest.mark.yade
def test_stress_path_held_and_axisymmetric_at_b0_and_b1(cache):
    from yade_lab.cards import load_card
    card = load_card(CARD)
    for b in (0.0, 1.0):
        r = _run(card, b=b)
        chk = r["checks"]["stress_path"]
        assert chk["ok"], chk
        assert chk["max_relative_p_error"] <= 0.04 and chk["max_b_error"] <= 0.05
        assert r["checks"]["quasi_static"]["ok"]
        s = r["series"]
        q = s["q"][1:]
        assert q.max() > 0.5 * 1.6e6  # it sheared
        if b == 0.0:  # triaxial compression: s2 = s3 (axisymmetric about axis 1)
            assert np.max(np.abs(s["sigma_2"][1:] - s["sigma_3"][1:]) / q) < 0.05
        else:  # triaxial extension: s1 = s2 (axisymmetric about axis 3)
            assert np.max(np.abs(s["sigma_1"][1:] - s["sigma_2"][1:]) / q) < 0.05
    # both tests started from the same cached specimen at p
    assert r["info"]["preparation"]["cached"]


@pytest.mark.yade
def test_crushing_conserves_mass_and_solid_volume(cache):
    from yade_lab.cards import load_card
    card = load_card(CARD)
    # a strength well below the grains' mean stress at 1.6 MPa so that particles break in a short shear
    r = _run(card, b=0.5, crushing=True, crush_strength=2e6, crush_checks=20, crush_growth_checks=3,
             crush_max_fraction=0.05)
    bal = r["checks"]["crushing_mass_balance"]
    assert bal["broken"] > 0 and bal["fragments"] == 2 * bal["broken"]
    assert abs(bal["mass_relative_change"]) < 1e-12
    assert abs(bal["solid_volume_relative_change_grown"]) < 1e-9
    assert bal["ok"]
    s = r["series"]
    assert s["particles"][-1] == 200 + bal["broken"]
    assert np.all(np.abs(s["mass_change"]) < 1e-12)
    # while fragments grow the geometric solid volume is short, never in excess
    assert np.all(s["solid_volume_change"] <= 1e-12)


@pytest.mark.yade
def test_walled_box_holds_p_and_b_and_wall_stress_matches_contact_stress(cache):
    from yade_lab.cards import load_card
    card = load_card(CARD)
    assert card["wall_friction"] == 0.0  # frictionless walls (Table 1)
    for b in (0.0, 1.0):
        r = _run(card, b=b, specimen="walls")
        chk = r["checks"]["stress_path"]
        assert chk["ok"], chk
        wall = r["checks"]["wall_vs_contact_stress"]
        assert wall["ok"] and wall["max_relative_difference"] <= 0.05, wall
        assert r["checks"]["quasi_static"]["ok"]
        assert r["info"]["boundary"] == "walls"
        s = r["series"]
        assert s["q"][1:].max() > 0.5 * 1.6e6
        other = s["sigma_2"] - s["sigma_3"] if b == 0.0 else s["sigma_1"] - s["sigma_2"]
        assert np.max(np.abs(other[1:]) / s["q"][1:]) < 0.08  # axisymmetric within the wall servo's noise


@pytest.mark.yade
def test_clumps_keep_mass_and_inertia(cache):
    from yade_lab.cards import load_card
    from yade_lab.engine import load_yade
    from yade_lab.engine.contact import dyad_geometry
    from yade_lab.engine.truetriax import _prepared
    from yade_lab.spec import validate_params
    Y = load_yade()
    O = Y.O
    card = load_card(CARD).with_values(particle_shape="clump", clump_aspect_ratio=1.5)
    params = validate_params(tt.PARAMS, dict(TINY, b=0.0))
    _prepared(card, params, 2, cache)

    def clumps():
        return {b.id: (b.state.mass, np.array(b.state.inertia)) for b in O.bodies if b.isClump}
    before = clumps()
    assert len(before) == 200
    # each clump has the mass of its equivalent sphere: rho V(r) with V the dyad's union volume
    r1 = dyad_geometry(1.0, 1.5)[0]
    for b in O.bodies:
        if b.isClump:
            member = O.bodies[list(b.shape.members.keys())[0]]
            vol = (member.shape.radius / r1) ** 3
            assert b.state.mass == pytest.approx(2600 * vol, rel=1e-9)
    r = tt.simulate(card, params, 2, cache_dir=cache)
    after = clumps()
    assert set(after) == set(before)
    for cid, (m, inertia) in before.items():
        assert after[cid][0] == m
        assert np.array_equal(after[cid][1], inertia)
    assert r["info"]["clumps"]["count"] == 200
    assert r["checks"]["stress_path"]["max_relative_p_error"] < 0.04


@pytest.mark.yade
def test_collider_schedule_misses_no_contact_and_matches_yades_trigger(cache):
    """The periodic cell's collider on the lab's displacement bound (ColliderSchedule) against YADE's own trigger,
    from the same prepared specimen: the same stress to round-off, no overlapping pair without an interaction
    (beyond those formed by the last step's motion, detected at the next step), far fewer collider runs; taking the
    schedule out gives the collider back its settings; clumps are refused."""
    from scipy.spatial import cKDTree
    from yade_lab.cards import load_card
    from yade_lab.engine import load_yade
    from yade_lab.engine import truetriax as engine
    from yade_lab.engine.common import ColliderSchedule, mat3_to_np, shear_rate_for_inertial_number
    from yade_lab.spec import validate_params
    Y = load_yade()
    O = Y.O
    card = load_card(CARD)
    params = validate_params(tt.PARAMS, dict(TINY, b=0.5))
    p0 = params["mean_stress_kpa"] * 1e3
    steps = 400

    def shear(scheduled):
        _, prep = engine._prepared(card, params, 2, cache)
        col = [e for e in O.engines if isinstance(e, Y.InsertionSortCollider)][0]
        saved = (col.verletDist, col.targetInterv)
        [e for e in O.engines if isinstance(e, Y.NewtonIntegrator)][0].damping = card["damping"]
        # four times the test's rate, so that one step moves the grains by more than in the test
        rate = 4 * shear_rate_for_inertial_number(params["inertial_number"], prep["d_mean_m"], prep["density"], p0)
        engine.start_shear(params, rate, p0, 0.5, card["stiffness"], 0.5 * prep["d_mean_m"], prep["density"],
                           collider_schedule=scheduled)
        assert any(e.label == ColliderSchedule.LABEL for e in O.engines) == scheduled
        runs0 = col.numAction
        max_step = 0.0
        for _ in range(steps):
            before = np.array([b.state.pos for b in O.bodies])
            O.step()
            after = np.array([b.state.pos for b in O.bodies])
            max_step = max(max_step, float(np.abs(after - before).max()))
        size = np.array(O.cell.size)
        pos = after % size
        radii = np.array([b.shape.radius for b in O.bodies])
        real = {(min(i.id1, i.id2), max(i.id1, i.id2)) for i in O.interactions if i.isReal}
        missed = []
        for a, b in cKDTree(pos, boxsize=size).query_pairs(2 * radii.max()):
            d = pos[a] - pos[b]
            d -= size * np.round(d / size)
            depth = radii[a] + radii[b] - np.linalg.norm(d)
            if depth > 0 and (min(a, b), max(a, b)) not in real:
                missed.append(depth)
        out = {"stress": mat3_to_np(Y.utils.getStress()), "runs": col.numAction - runs0, "missed": missed,
               "max_step": max_step}
        ColliderSchedule.remove()
        assert (col.verletDist, col.targetInterv, col.dead) == (saved[0], saved[1], False)
        return out

    yade_trigger, lab = shear(False), shear(True)
    assert lab["runs"] < 0.25 * steps
    # an overlap not yet an interaction can only be one formed by the last step (2 grains x 1 step's motion)
    assert max(lab["missed"], default=0.0) <= 2 * lab["max_step"] * (1 + 1e-9)
    assert len(lab["missed"]) == len(yade_trigger["missed"])
    s0 = yade_trigger["stress"]
    assert np.abs(lab["stress"] - s0).max() <= 1e-9 * np.abs(s0).max()
    # clumps: refused (their members turn with the clump, which the bound does not cover)
    clumpy = card.with_values(particle_shape="clump", clump_aspect_ratio=1.5)
    engine._prepared(clumpy, validate_params(tt.PARAMS, dict(TINY, b=0.0)), 2, cache)
    assert not engine.schedule_collider(O)
    with pytest.raises(ValueError, match="clumps"):
        ColliderSchedule().install()
