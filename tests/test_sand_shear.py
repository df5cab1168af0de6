"""Sand direct shear (seed 001): area correction, sieve-table gradation, card, series, and a tiny YADE box."""
import math
import os

import numpy as np
import pytest

from yade_lab.errors import LabInputError
from yade_lab.post.shear import rectangular_contact_area, shear_stress_on_contact

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CARD = os.path.join(REPO, "materials", "sand-seed001-table3.yaml")


# ---- Eq. 13: shear stress on the shrinking contact area (no YADE) -----------------------------------
def test_area_correction_hand_values():
    # 60 x 60 mm box: A(0) = 3600 mm2, A(8 mm) = 60 x 52 = 3120 mm2, A(60 mm) = 0
    assert rectangular_contact_area(0.06, 0.06, 0.0) == pytest.approx(3.6e-3, rel=1e-12)
    assert rectangular_contact_area(0.06, 0.06, 0.008) == pytest.approx(3.12e-3, rel=1e-12)
    assert rectangular_contact_area(0.06, 0.06, -0.008) == pytest.approx(3.12e-3, rel=1e-12)
    assert rectangular_contact_area(0.06, 0.06, 0.07) == 0.0
    # T = 300 N: 83.33 kPa on the full area, 96.15 kPa at 8 mm (13.3 % more)
    tau = shear_stress_on_contact(np.array([300.0, 300.0]),
                                  rectangular_contact_area(0.06, 0.06, np.array([0.0, 0.008])))
    assert tau[0] == pytest.approx(300 / 3.6e-3, rel=1e-12)
    assert tau[1] == pytest.approx(96153.846, rel=1e-6)
    with pytest.raises(LabInputError):
        shear_stress_on_contact(np.array([1.0]), np.array([0.0]))


# ---- sieve table -> diameters (no YADE) ---------------------------------------------------------------
def test_card_sieve_table_reproduces_its_mass_fractions():
    from yade_lab import gradation as g
    from yade_lab.cards import load_card
    card = load_card(CARD)
    assert card["contact_model"] == "hertz_mindlin" and card["young_modulus"] == 5e9
    table = card["sieve_table"]
    want = g.modelled_fractions(table, card["max_diameter"], card["fines_diameter"])
    # fines (1 % in the pan) left out, their mass shared: 84 / 99 on No. 16
    assert want[1] == pytest.approx(84 / 99, rel=1e-12) and want[2] == pytest.approx(13 / 99, rel=1e-12)
    assert want.sum() == pytest.approx(1.0)
    classes = g.size_classes(table, card["max_diameter"], card["fines_diameter"])
    assert classes[-1][1] == pytest.approx(1.6e-3)  # coarsest capped at 1.6 mm
    vs = 0.06 * 0.06 * 0.024 / 1.679
    for scale, tol in ((1.0, 0.002), (4.0, 0.01)):
        cls = g.size_classes(table, card["max_diameter"], card["fines_diameter"], scale=scale)
        d = g.diameters_for_volume(cls, vs, np.random.default_rng(3))
        got = g.retained_fractions(d, table, scale=scale)
        assert np.max(np.abs(got - want)) < tol, (scale, got, want)
        assert d.max() <= 1.6e-3 * scale and d.min() >= 0.3e-3 * scale
        assert np.sum(d ** 3) * math.pi / 6 == pytest.approx(vs, rel=2 * tol)
    # full size: ~66,000 spheres, mean diameter ~1 mm (the paper: ~70,000, mean radius 0.5 mm)
    d1 = g.diameters_for_volume(classes, vs)
    assert 60000 < len(d1) < 72000 and d1.mean() == pytest.approx(1.0e-3, rel=0.05)
    # parallel gradation: x2 -> 1/8 of the spheres
    d2 = g.diameters_for_volume(g.size_classes(table, card["max_diameter"], card["fines_diameter"], scale=2.0), vs)
    assert len(d2) == pytest.approx(len(d1) / 8, rel=0.01)


def test_user_sieve_table_and_linear_diameters():
    from yade_lab import gradation as g
    table = [[4.75, 0], [2.0, 30], [0.85, 40], [0.425, 20], [0.075, 10]]
    cls = g.size_classes(table, fines_diameter=7.5e-5)
    assert [round(c[2], 6) for c in cls] == [0.1, 0.2, 0.4, 0.3]
    d = g.diameters_for_volume(cls, 2e-4, np.random.default_rng(0))
    got = g.retained_fractions(d, table)
    assert np.allclose(got[1:5], [0.3, 0.4, 0.2, 0.1], atol=0.01)
    # within a class the diameters are spread evenly (linearly) between the two openings
    sel = np.sort(d[(d >= 0.425e-3) & (d < 0.85e-3)])
    assert abs(np.median(sel) - 0.6375e-3) < 0.01e-3


@pytest.mark.parametrize("table, what", [
    ([[1.0, 0]], "at least two"),
    ([[1.0, 0], [2.0, 5]], "decrease"),
    ([[2.0, 1], [1.0, 5]], "top sieve"),
    ([[2.0, 0], [1.0, -5]], ">= 0"),
    ([[2.0, 0], [1.0, "a"]], "finite number"),
    ([[2.0, 0], [0.05, 5]], "fines"),
    ("sand", "at least two"),
])
def test_bad_sieve_tables(table, what):
    from yade_lab.cards import load_card, validate_card
    raw = load_card(CARD).to_dict()
    raw["sieve_table"] = table
    with pytest.raises(LabInputError, match=what) as exc:
        validate_card(raw, source="sand.yaml")
    assert exc.value.file == "sand.yaml" and exc.value.key.startswith("sieve_table")


def test_hertz_card_rules():
    from yade_lab.cards import load_card, validate_card
    raw = load_card(CARD).to_dict()
    bad = dict(raw)
    del bad["young_modulus"]
    with pytest.raises(LabInputError, match="young_modulus"):
        validate_card(bad)
    with pytest.raises(LabInputError, match="max_diameter"):
        validate_card(dict(raw, max_diameter=5e-4))  # mass on the 0.6 mm sieve above the cap
    # linear cards keep exactly their keys (their run ids do not change)
    lin = load_card(os.path.join(REPO, "materials", "rockfill-seed000-table3.yaml")).to_dict()
    assert "sieve_table" not in lin and "young_modulus" not in lin


def test_series_and_summary():
    from yade_lab.experiments import get_experiment
    from yade_lab.lab import build_specs
    exp = get_experiment("sand-shear")
    specs = build_specs("sand-shear", quick=True)
    assert [s.params["normal_stress_kpa"] for s in specs] == [40.0, 80.0, 160.0]
    assert all(s.params["upscale"] == 4.0 for s in specs)
    assert exp.label(specs[0].params) == "shear-40kpa-x4"
    post = {"series": {"direct_shear": {"peak": {"normal_stress_kpa": [40.0, 80.0, 160.0],
                                                 "shear_strength_kpa": [40.0, 70.0, 130.0],
                                                 "envelope": {"c_kpa": 10.0, "phi_deg": 36.9, "r2": 0.99}}}}}
    out = exp.series_summary(post)
    assert out["mohr_coulomb_peak"]["phi_deg"] == 36.9
    assert out["mohr_coulomb_peak"]["laboratory_strength_kpa"][2] == pytest.approx(8 + 160 * math.tan(math.radians(35)))


# ---- a tiny box in YADE: servo and density -> peak -------------------------------------------------
# 36 x 36 mm box, four times upscaled grains (~370 spheres), 3 mm of shear at 160 kPa
TINY = {"upscale": 4.0, "box_scale": 0.6, "shear_displacement_mm": 3.0, "inertial_number": 1e-2,
        "records": 30, "normal_stress_kpa": 160.0, "normal_stress_max_error": 0.35}


@pytest.fixture(scope="module")
def dense_and_loose(tmp_path_factory):
    from yade_lab.cards import load_card
    from yade_lab.experiments import sand_shear as exp
    from yade_lab.spec import validate_params
    try:
        from yade_lab.engine import load_yade
        load_yade()
    except Exception as exc:  # pragma: no cover
        pytest.skip(f"YADE not available: {exc}")
    from yade_lab.engine.sandshear import run_sand_shear
    card = load_card(CARD)
    cache = str(tmp_path_factory.mktemp("sand-cache"))
    out = {}
    for name, mu_i in (("dense", 0.0), ("loose", 0.5)):
        p = validate_params(exp.PARAMS, dict(TINY, generation_friction=mu_i))
        out[name] = run_sand_shear(card, p, 5, cache_dir=cache)
    return out


@pytest.mark.yade
def test_servo_holds_normal_stress(dense_and_loose):
    for name, r in dense_and_loose.items():
        c = r["checks"]
        assert c["servo"]["ok"], (name, c["servo"])
        sn = r["series"]["normal_stress"][1:] / 160e3
        assert abs(np.mean(sn) - 1.0) < 0.02, (name, np.mean(sn))
        assert c["normal_stress_held"]["ok"], (name, c["normal_stress_held"])
        assert c["particles_contained"]["ok"] and c["force_balance"]["ok"]


@pytest.mark.yade
def test_denser_specimen_has_higher_peak(dense_and_loose):
    d, lo = dense_and_loose["dense"], dense_and_loose["loose"]
    assert d["info"]["particles"] == lo["info"]["particles"]  # the same generator and grains
    assert d["info"]["void_ratio_at_shear_start"] < lo["info"]["void_ratio_at_shear_start"] - 0.02
    peak_d = float(np.max(d["series"]["shear_stress"]))
    peak_l = float(np.max(lo["series"]["shear_stress"]))
    assert peak_d > peak_l, (peak_d, peak_l)


@pytest.mark.yade
def test_stiffness_time_step_is_larger_and_sees_every_stiffness(dense_and_loose):
    """The shear steps at 0.7 x YADE's stiffness-based critical step, never above the Rayleigh
    step; that step accounts for the normal, tangential and rolling stiffness of every contact (computed here
    independently on the final scene), and is larger than the former fixed 0.3 x Rayleigh step."""
    from yade_lab.engine import load_yade
    Y = load_yade()
    O = Y.O
    for name, r in dense_and_loose.items():
        ts = r["info"]["time_step"]
        assert ts["stiffness_based_in_shear"] and ts["stiffness_timestep_safety"] == 0.7
        assert ts["shear_max_s"] <= ts["rayleigh_s"] * (1 + 1e-12)
        assert ts["shear_mean_s"] > 1.2 * 0.3 * ts["rayleigh_s"], (name, ts)
        assert r["info"]["rolling"]["refreshes"] >= 2
    # the loose run's final scene is still loaded: per-body critical steps sqrt(2 m / K) with K the largest
    # diagonal term of the translational and of the rotational stiffness (k_s R^2 + k_r) of its contacts,
    # computed in Python from every contact's kn, ks and kr (YADE's stepper does it in C++)
    from yade_lab.engine.sandshear import per_body_critical_steps
    for i in O.interactions:
        if i.isReal and i.phys.normalForce.norm() > 0:
            assert i.phys.kr > 0
    steps = per_body_critical_steps()
    both = np.minimum(steps["translation"], steps["rotation"])
    crit = both[np.isfinite(both)]
    # the step of the last update (<= 50 steps ago, contacts change little) within 5 %
    assert O.dt <= 0.7 * min(crit) * 1.05, (O.dt, min(crit))
    assert O.dt >= 0.7 * min(crit) * 0.8, (O.dt, min(crit))


@pytest.mark.yade
def test_rolling_stiffness_is_ai_type_c_on_every_contact(dense_and_loose):
    """After a refresh every contact has k_r = 2.25 k_n mu_r^2 R*^2 and the plastic limit mu_r R*; contacts formed
    before the next refresh get the 5th percentile of those k_r."""
    from yade_lab.engine import load_yade
    from yade_lab.engine import sandshear
    Y = load_yade()
    O = Y.O
    rad = np.zeros(len(O.bodies))
    for b in O.bodies:
        if isinstance(b.shape, Y.Sphere):
            rad[b.id] = b.shape.radius

    class Box:
        radius_by_id = rad
        ip2 = O.engines[2].physDispatcher.functors[0]

    krot, _ = sandshear._refresh_rolling(Box, 0.4)
    seen = []
    for i in O.interactions:
        if not i.isReal:
            continue
        r1, r2 = rad[i.id1], rad[i.id2]
        rs = r1 * r2 / (r1 + r2) if r1 > 0 and r2 > 0 else max(r1, r2)
        assert i.phys.kr == pytest.approx(2.25 * i.phys.kn * 0.16 * rs * rs, rel=1e-12)
        assert i.phys.maxBendPl == pytest.approx(0.4 * rs, rel=1e-12)
        seen.append(i.phys.kr)
    assert len(seen) > 100
    assert krot == pytest.approx(np.percentile(seen, 5.0)) and Box.ip2.krot == krot


@pytest.mark.yade
def test_mass_scaling_lifts_the_time_step_of_the_few_fastest_spheres(dense_and_loose, tmp_path):
    """mass_scaling_quantile 5: the spheres whose critical step is below the 5th percentile get heavier (mass and
    inertia by one factor <= mass_scaling_max) and the shear steps faster; the rest keep their true mass, and the
    same packing's shear stress stays close to the unscaled run's (paired)."""
    from yade_lab.cards import load_card
    from yade_lab.engine import load_yade
    from yade_lab.engine.sandshear import run_sand_shear
    from yade_lab.experiments import sand_shear as exp
    from yade_lab.spec import validate_params
    Y = load_yade()
    O = Y.O
    card = load_card(CARD)
    p = validate_params(exp.PARAMS, dict(TINY, generation_friction=0.0, mass_scaling_quantile=5.0,
                                         mass_scaling_max=4.0, mass_scaling_refresh=2))
    base = dense_and_loose["dense"]
    r = run_sand_shear(card, p, 5, cache_dir=str(tmp_path))
    ms = r["info"]["mass_scaling"]
    assert ms["rescales"] >= 2
    for key in ("start", "last"):
        assert 0.0 < ms[key]["scaled_fraction"] <= 0.08, ms
        assert 1.0 < ms[key]["max_factor"] <= 4.0 + 1e-12, ms
        assert ms[key]["added_mass_fraction"] < 0.02, ms
    # the scene at the end: every sphere between its true mass and 4 times it, a few percent above
    rho = card["density"]
    f = np.array([b.state.mass / (rho * 4.0 / 3.0 * math.pi * b.shape.radius ** 3) for b in O.bodies
                  if isinstance(b.shape, Y.Sphere) and b.dynamic])
    i_ratio = np.array([b.state.inertia[0] / (0.4 * b.state.mass * b.shape.radius ** 2) for b in O.bodies
                        if isinstance(b.shape, Y.Sphere) and b.dynamic])
    assert f.min() == pytest.approx(1.0, rel=1e-9) and f.max() <= 4.0 * (1 + 1e-9)
    assert 0.0 < np.mean(f > 1 + 1e-9) <= 0.08
    assert np.allclose(i_ratio, 1.0, rtol=1e-9)   # inertia scaled with the mass
    # faster: fewer shear steps for the same travel (the unscaled run is the dense one of the fixture)
    assert r["info"]["stage_steps"]["shear"] < 0.95 * base["info"]["stage_steps"]["shear"], (
        r["info"]["stage_steps"], base["info"]["stage_steps"])
    peak, peak0 = float(np.max(r["series"]["shear_stress"])), float(np.max(base["series"]["shear_stress"]))
    assert abs(peak / peak0 - 1.0) < 0.15, (peak, peak0)
    assert r["checks"]["quasi_static"]["ok"] and r["checks"]["normal_stress_held"]["ok"]


# ---- micromechanics post-processing on synthetic data (no YADE) -----------------------------------------
def test_polar_distribution_and_shear_band_on_synthetic_data():
    from yade_lab.post.sand_micro import orientation_distribution, shear_band
    rng = np.random.default_rng(2)
    th = rng.uniform(0, np.pi, 2000)
    n = np.zeros((2000, 3))
    n[:, 0], n[:, 2] = np.cos(th), np.sin(th)
    fn = 1.0 + np.sin(th) ** 2  # vertical contacts carry twice the force of horizontal ones
    c = np.zeros((2000, 13))
    c[:, 6:9], c[:, 9] = n, fn
    p = orientation_distribution(c)
    assert p["major_force_direction_deg"] == pytest.approx(90.0, abs=5.0)
    assert 1.6 < p["vertical_over_horizontal_mean_force"] < 2.0
    # a strut at 20 deg: forces concentrated on that direction
    c[:, 9] = np.exp(4 * np.cos(2 * (th - np.radians(20.0))))
    assert orientation_distribution(c)["major_force_direction_deg"] == pytest.approx(20.0, abs=3.0)
    # velocity profile: 1 below z = 10 mm, 0 above 14 mm, linear between: the 90-10 % band is 0.8 x 4 mm
    z = rng.uniform(0, 0.024, 20000)
    pos = np.zeros((20000, 3))
    pos[:, 2] = z
    vel = np.zeros((20000, 3))
    vel[:, 0] = np.clip((0.014 - z) / 0.004, 0, 1) * 0.2
    b = shear_band(pos, vel, 0.2, 1e-3, 0.024)
    assert b["thickness_m"] == pytest.approx(3.2e-3, rel=0.1)
    assert b["thickness_in_mean_diameters"] == pytest.approx(3.2, rel=0.1)


# ---- the cost probe of sizes too large to run (scripts/sand_throughput_probe.py) --------------------------------
def test_tile_packing_is_finer_in_the_same_box_without_overlap():
    from yade_lab.gradation import tile_packing
    rng = np.random.default_rng(3)
    # a non-overlapping source inside a 10 x 8 mm box, 0.5-1 mm radii on a loose lattice
    xs, ys, zs = np.meshgrid(np.arange(1, 10, 2.0), np.arange(1, 8, 2.0), np.arange(1, 6, 2.0), indexing="ij")
    c = np.column_stack([xs.ravel(), ys.ravel(), zs.ravel()]) * 1e-3
    r = rng.uniform(0.5e-3, 1.0e-3, len(c))
    t, rt = tile_packing(c, r, 0.010, 0.008, 2)
    assert len(t) == 8 * len(c) and len(rt) == 8 * len(r)
    assert np.allclose(np.sort(rt), np.sort(np.tile(r / 2, 8)))
    assert np.all(t[:, 0] - rt >= -1e-15) and np.all(t[:, 0] + rt <= 0.010 + 1e-15)
    assert np.all(t[:, 1] - rt >= -1e-15) and np.all(t[:, 1] + rt <= 0.008 + 1e-15)
    height = float(np.max(c[:, 2] + r))  # z: two copies of the source's height, each half as high
    assert np.max(t[:, 2] + rt) == pytest.approx(height, rel=1e-12)
    d = np.linalg.norm(t[:, None, :] - t[None, :, :], axis=2) - (rt[:, None] + rt[None, :])
    np.fill_diagonal(d, np.inf)
    assert d.min() >= -1e-15
    same, same_r = tile_packing(c, r, 0.010, 0.008, 1)
    assert np.array_equal(same, c) and np.array_equal(same_r, r)
    with pytest.raises(ValueError):
        tile_packing(c, r, 0.010, 0.008, 0)


@pytest.mark.yade
def test_throughput_probe_runs_the_lab_scenes(tmp_path):
    """The probe confines with the servo and shears with the lab's shear scene: the plate loads the specimen to
    the target, the shear step is the stiffness-based one (<= Rayleigh), the counts are the steps asked for. It
    replaces the loaded scene, so it runs after the tests that read the fixture's last scene."""
    from yade_lab.cards import load_card
    from yade_lab.experiments import sand_shear as exp
    from yade_lab.spec import validate_params
    try:
        from yade_lab.engine import load_yade
        load_yade()
    except Exception as exc:  # pragma: no cover
        pytest.skip(f"YADE not available: {exc}")
    from yade_lab.engine.sandshear import prepare, throughput_probe
    card = load_card(CARD)
    p = validate_params(exp.PARAMS, TINY)
    c, r, _ = prepare(card, p, 5, str(tmp_path))
    out = throughput_probe(card, p, c, r, confine_steps=20000, shear_steps=200, warmup_steps=100)
    assert out["particles"] == len(r)
    assert out["confine"]["steps"] == 20000 and out["shear"]["steps"] == 200
    # the plate's free travel to the surface, then 20,000 servo steps (~6 s): at the target
    assert out["confine"]["approach_steps"] > 0 and out["confine"]["contacts"] > len(r)
    assert out["confine"]["normal_stress_kpa"] == pytest.approx(160.0, rel=0.05)
    assert out["confine"]["dt_s"] == pytest.approx(0.3 * out["rayleigh_dt_s"], rel=1e-12)
    assert 0.3 * out["rayleigh_dt_s"] * 0.5 < out["shear"]["dt_s"] <= out["rayleigh_dt_s"] * (1 + 1e-12)
    for k in ("confine", "shear"):
        assert out[k]["particle_steps_per_s"] == pytest.approx(
            len(r) * out[k]["steps"] / out[k]["wall_time_s"], rel=1e-12)
