"""Calibration without YADE: case validation, objective features, optimiser, uncertainty, Morris, outputs."""
import json
import math
import os

import numpy as np
import pytest
import yaml

from yade_lab.calibration import objective as obj
from yade_lab.calibration.calibrate import calibrate
from yade_lab.calibration.case import FreeParameter, load_case
from yade_lab.calibration.optimize import Space, fit_surrogate, optimize, parameter_covariance
from yade_lab.calibration.sensitivity import morris_design, morris_indices, oat_design, sensitivity
from yade_lab.errors import LabInputError
from yade_lab.measured import Curve, write_curve
from yade_lab.post.strength import M_from_friction_angle
from yade_lab.post.synthetic import direct_shear, drained_triaxial, undrained_triaxial

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLAY = os.path.join(ROOT, "materials", "clay-seed000-table1.yaml")


# --- case validation ------------------------------------------------------------------------------------

@pytest.fixture
def clay_case(tmp_path):
    """A valid clay case in tmp_path: writes the files, returns (case path, raw dict, writer)."""
    c = drained_triaxial(confining_kpa=100.0, max_strain=0.1, n=50, seed=1)
    write_curve(tmp_path / "d100.csv", c)
    raw = {"experiment": "clay-triaxial", "material": CLAY, "measured": ["d100.csv"], "quick": True, "seed": 1,
           "parameters": {"friction": [0.05, 1.0]}, "sets": {"axial_strain_max": 0.1}}

    def write(r):
        p = tmp_path / "case.yaml"
        p.write_text(yaml.safe_dump(r))
        return str(p)
    return write(raw), raw, write


def test_valid_case_loads(clay_case):
    path, raw, _ = clay_case
    case = load_case(path)
    assert [p.name for p in case.parameters] == ["friction"]
    assert case.parameters[0].start == 0.15
    assert case.seeds == [2, 3]
    cond = case.blocks[0].conditions[0]
    assert cond["drainage"] == "drained" and cond["confining_kpa"] == 100.0
    assert cond["n_particles"] == 500  # the experiment's QUICK
    assert cond["axial_strain_max"] == 0.1


def test_default_parameters_per_contact_model(clay_case):
    path, raw, write = clay_case
    raw = dict(raw)
    del raw["parameters"]
    case = load_case(write(raw))
    assert [p.name for p in case.parameters] == ["friction", "bond_strength"]
    assert case.parameters[1].scale == "log"


@pytest.mark.parametrize("change, key, words", [
    ({"material": "nope.yaml"}, "material", "does not exist"),
    ({"measured": ["missing.csv"]}, "measured[0]", "does not exist"),
    ({"parameters": {"frictoin": [0.1, 0.5]}}, "parameters.frictoin", "unknown parameter"),
    ({"parameters": {"diameter": [0.001, 0.01]}}, "parameters.diameter", "cannot vary"),
    ({"parameters": {"friction": [0.8, 0.2]}}, "parameters.friction", "bounds reversed"),
    ({"parameters": {"friction": [0.3, 0.5]}}, "parameters.friction", "outside the bounds"),
    ({"parameters": {"bond_strength": {"bounds": [0, 1e6], "scale": "log"}}}, "parameters.bond_strength", "> 0"),
    ({"parameters": {"friction": [0.05, 200.0]}}, "parameters.friction", "not a valid card value"),
    ({"budget": 0}, "budget", ">= 1"),
    ({"bogus": 1}, "bogus", "unknown case key"),
    ({"weights": {"peek": 1}}, "weights.peek", "unknown feature"),
    ({"seeds": [1, 2]}, "seeds", "differ from seed"),
    ({"experiment": "sand-pile"}, "experiment", "unknown experiment"),
    ({"sets": {"axial_strain_max": 0.05}}, "sets.axial_strain_max", "set axial_strain_max"),
    ({"sets": {"n_particles": 3}}, "sets.n_particles", ">= 20"),
])
def test_bad_cases_fail_with_file_key_rule(clay_case, change, key, words):
    path, raw, write = clay_case
    r = dict(raw)
    r.update(change)
    with pytest.raises(LabInputError) as e:
        load_case(write(r))
    assert e.value.key == key
    assert words in e.value.rule
    assert e.value.file.endswith(".yaml")


def test_measured_file_in_wrong_format(tmp_path, clay_case):
    path, raw, write = clay_case
    (tmp_path / "bad.csv").write_text("# drainage: drained\naxial_strain;q_kpa\n0;0\n")
    with pytest.raises(LabInputError) as e:
        load_case(write(dict(raw, measured=["bad.csv"])))
    assert e.value.file.endswith("bad.csv") and "comma" in e.value.rule
    write_curve(tmp_path / "shear.csv", direct_shear(n=20))
    with pytest.raises(LabInputError) as e:
        load_case(write(dict(raw, measured=["shear.csv"])))
    assert e.value.key == "kind" and "triaxial" in e.value.rule


def test_case_file_missing_or_not_yaml(tmp_path):
    with pytest.raises(LabInputError) as e:
        load_case(tmp_path / "none.yaml")
    assert e.value.key == "<file>"
    (tmp_path / "x.yaml").write_text("a: [1, 2\n")
    with pytest.raises(LabInputError) as e:
        load_case(tmp_path / "x.yaml")
    assert e.value.key == "<yaml>"


def test_fixed_parameters_and_multi_experiment(tmp_path, clay_case):
    path, raw, write = clay_case
    r = dict(raw, parameters={"friction": {"bounds": [0.05, 1.0], "start": 0.3}, "stiffness": 5e4},
             experiments=[{"experiment": "clay-triaxial", "measured": ["d100.csv"], "weight": 0.5,
                           "sets": {"n_particles": 300}}])
    case = load_case(write(r))
    assert case.fixed == {"stiffness": 5e4} and case.parameters[0].start == 0.3
    assert len(case.blocks) == 2 and case.blocks[1].weight == 0.5
    assert case.blocks[1].conditions[0]["n_particles"] == 300
    assert case.start_card["stiffness"] == 5e4


def test_shipped_cases_validate():
    case = load_case(os.path.join(ROOT, "cases", "clay-seed000.yaml"))
    assert len(case.measured) == 3 and case.weights["points"] == 0.0
    ev = obj.evaluate(case.measured, [None] * 3, case.weights)
    phis = {f.name: f.measured for f in ev.features if f.name.startswith("phi")}
    assert phis["phi_peak"] == pytest.approx(24.0, abs=1e-3)
    assert phis["phi_cs"] == pytest.approx(18.4, abs=1e-3)
    rock = os.path.join(ROOT, "cases", "rockfill-seed000.yaml")
    if os.path.exists(rock):
        case = load_case(rock)
        vals = sorted(f.measured for f in obj.evaluate(case.measured, [None] * 3, case.weights).features
                      if f.name == "points")
        assert vals == pytest.approx([61.0, 70.2, 87.6])


# --- objective features ------------------------------------------------------------------------------------

def _scaled(c: Curve, factor, column="q_kpa"):
    cols = {k: np.array(v, float) for k, v in c.columns.items()}
    cols[column] = cols[column] * factor
    return Curve(c.kind, dict(c.metadata), cols)


def test_identical_curves_give_zero_objective():
    m = drained_triaxial(confining_kpa=100.0, n=200, seed=3)
    ev = obj.evaluate([m], [m])
    names = {f.name for f in ev.features}
    assert {"stiffness", "peak", "strain_at_peak", "end", "volumetric", "curve", "phi_peak", "phi_cs"} <= names
    assert ev.value == pytest.approx(0.0, abs=1e-12)


def test_scaled_stress_gives_relative_errors():
    m = drained_triaxial(confining_kpa=100.0, n=200, noise=0.0, seed=3)
    s = _scaled(m, 1.1)
    feats = {f.name: f for f in obj.curve_features(m, s)}
    for name in ("stiffness", "peak", "end"):
        assert feats[name].residual == pytest.approx(0.1, rel=1e-6)
        assert feats[name].relative_error == pytest.approx(0.1, rel=1e-6)
    assert feats["strain_at_peak"].residual == pytest.approx(0.0, abs=1e-12)
    q = m.columns["q_kpa"]
    assert feats["curve"].residual == pytest.approx(0.1 * np.sqrt(np.mean(q ** 2)) / q.max(), rel=1e-6)
    assert feats["peak"].region == "peak" and feats["stiffness"].region == "small-strain stiffness"


def test_simulated_curve_is_cut_to_the_measured_range():
    long = drained_triaxial(confining_kpa=100.0, max_strain=0.3, n=601, noise=0.0, seed=0)
    keep = long.columns["axial_strain"] <= 0.15 + 1e-12
    short = Curve("triaxial", dict(long.metadata), {k: v[keep] for k, v in long.columns.items()})
    ev = obj.evaluate([short], [long])
    assert ev.value == pytest.approx(0.0, abs=1e-9)


def test_sparse_points_interpolate_the_simulated_curve():
    sim = direct_shear(normal_kpa=75.0, phi_deg=40.0, noise=0.0, max_strain=0.06, n=121)
    t5 = float(np.interp(0.05, sim.columns["shear_strain"], sim.columns["shear_stress_kpa"]))
    meas = Curve("direct_shear", {"normal_stress_kpa": 75.0}, {"shear_strain": [0.05], "shear_stress_kpa": [70.2]})
    feats = obj.curve_features(meas, sim)
    assert [f.name for f in feats] == ["points"]
    assert feats[0].simulated == pytest.approx(t5)
    assert feats[0].residual == pytest.approx((t5 - 70.2) / 70.2)
    # a simulation that does not reach the measured strain, or failed, costs FAILED_RESIDUAL
    short = Curve("direct_shear", {"normal_stress_kpa": 75.0},
                  {k: v[:40] for k, v in sim.columns.items()})
    assert obj.curve_features(meas, short)[0].residual == obj.FAILED_RESIDUAL
    assert obj.curve_features(meas, None)[0].residual == obj.FAILED_RESIDUAL


def test_undrained_volumetric_feature_is_p_prime():
    m = undrained_triaxial(confining_kpa=200.0, n=200, noise=0.0)
    s = _scaled(m, 0.9, column="p_kpa")
    f = {f.name: f for f in obj.curve_features(m, s)}["volumetric"]
    assert f.residual == pytest.approx(-0.1, rel=1e-6)
    assert "excess pore pressure" in f.note


def test_series_friction_angles_of_triaxial_states():
    curves = [undrained_triaxial(confining_kpa=c, phi_cs_deg=18.4, n=200, noise=0.0) for c in (100.0, 200.0, 400.0)]
    feats = {f.name: f for f in obj.series_features(curves, curves)}
    assert feats["phi_cs"].measured == pytest.approx(18.4, abs=0.05)
    assert feats["phi_cs"].residual == pytest.approx(0.0, abs=1e-12)
    # q-p' points on lines of known angles
    Mp, Mc = M_from_friction_angle(24.0), M_from_friction_angle(18.4)
    sparse = [Curve("triaxial", {"drainage": "undrained", "confining_stress_kpa": c},
                    {"axial_strain": [0.05, 0.15], "q_kpa": [Mp * p1, Mc * p2], "p_kpa": [p1, p2]})
              for c, p1, p2 in ((100.0, 120.0, 110.0), (400.0, 300.0, 260.0))]
    feats = {f.name: f for f in obj.series_features(sparse, sparse)}
    assert feats["phi_peak"].measured == pytest.approx(24.0, abs=1e-9)
    assert feats["phi_cs"].measured == pytest.approx(18.4, abs=1e-9)


def test_direct_shear_mohr_coulomb_features():
    meas = [direct_shear(normal_kpa=s, c_kpa=5.0, phi_deg=35.0, noise=0.0, max_strain=0.3, n=300) for s in (50, 75, 100)]
    sim = [direct_shear(normal_kpa=s, c_kpa=5.0, phi_deg=38.5, noise=0.0, max_strain=0.3, n=300) for s in (50, 75, 100)]
    feats = {f.name: f for f in obj.series_features(meas, sim)}
    assert feats["mc_c"].measured == pytest.approx(5.0, rel=0.05)
    assert feats["mc_phi"].measured == pytest.approx(35.0, abs=0.2)
    assert feats["mc_phi"].residual == pytest.approx((38.5 - 35.0) / 35.0, abs=0.01)


def test_weights_are_shared_among_conditions_and_overridable():
    meas = [Curve("direct_shear", {"normal_stress_kpa": s}, {"shear_strain": [0.05], "shear_stress_kpa": [t]})
            for s, t in ((50, 61.0), (75, 70.2), (100, 87.6))]
    ev = obj.evaluate(meas, [None] * 3, weights={"mc_c": 0.0})
    w = {(f.condition, f.name): f.weight for f in ev.features}
    assert sum(v for (c, n), v in w.items() if n == "points") == pytest.approx(1.0)
    assert w[("series", "mc_phi")] == 0.5 and w[("series", "mc_c")] == 0.0
    assert obj.objective_value([0.1, 0.2], [1.0, 3.0]) == pytest.approx(math.sqrt((0.01 + 3 * 0.04) / 4))


# --- optimiser ----------------------------------------------------------------------------------------------

def _space():
    return Space([FreeParameter("a", 0.0, 1.0, "linear", 0.9), FreeParameter("b", 1e3, 1e5, "log", 1e3)])


def _toy(target, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    space = _space()
    calls = []

    def evaluate(us):
        out = []
        for u in us:
            calls.append(tuple(u))
            v = space.from_unit(u)
            r = np.array([v["a"] - target[0], (math.log10(v["b"]) - math.log10(target[1])) / 2,
                          0.5 * (v["a"] - target[0]) + 0.1 * (math.log10(v["b"]) - math.log10(target[1]))])
            out.append((r + noise * rng.standard_normal(3), np.array([1.0, 1.0, 0.5])))
        return out
    return space, evaluate, calls


def test_optimizer_finds_minimum_and_is_deterministic():
    space, ev, calls = _toy((0.3, 2e4))
    res = optimize(ev, space, space.to_unit({"a": 0.9, "b": 1e3}), budget=20, seed=5, log=lambda *_: None)
    best = space.from_unit(res.best_point["u"])
    assert best["a"] == pytest.approx(0.3, abs=0.01)
    assert best["b"] == pytest.approx(2e4, rel=0.05)
    space2, ev2, calls2 = _toy((0.3, 2e4))
    optimize(ev2, space2, space2.to_unit({"a": 0.9, "b": 1e3}), budget=20, seed=5, log=lambda *_: None)
    assert calls == calls2  # a resumed run proposes the same points in the same order


def test_optimizer_with_noise_and_tolerance():
    space, ev, _ = _toy((0.6, 5e3), noise=0.01, seed=2)
    res = optimize(ev, space, space.to_unit({"a": 0.9, "b": 1e3}), budget=30, seed=1, log=lambda *_: None)
    best = space.from_unit(res.best_point["u"])
    assert abs(best["a"] - 0.6) < 0.05 and abs(math.log10(best["b"] / 5e3)) < 0.1
    space, ev, calls = _toy((0.6, 5e3))
    res = optimize(ev, space, space.to_unit({"a": 0.9, "b": 1e3}), budget=30, tolerance=0.2, seed=1,
                   log=lambda *_: None)
    assert "tolerance" in res.stop_reason and len(calls) < 30


def _two_basins():
    """Residuals (0, 2 (u - g)) or (0.3, 2 (u - l)), whichever is smaller, in the unit square: a global
    minimum J = 0 at g = (0.2, 0.2) and a local one, J = 0.3 / sqrt(3), at l = (0.8, 0.8), near the start."""
    space = Space([FreeParameter("a", 0.0, 1.0, "linear", 0.9), FreeParameter("c", 0.0, 1.0, "linear", 0.9)])
    g, l = np.array([0.2, 0.2]), np.array([0.8, 0.8])

    def residuals(u):
        a, b = np.concatenate([[0.0], 2 * (u - g)]), np.concatenate([[0.3], 2 * (u - l)])
        return a if a @ a < b @ b else b

    def evaluate(us):
        return [(residuals(np.asarray(u, float)), np.ones(3)) for u in us]
    # the start design holds one point on the far side (J = 0.29 there, worse than the near basin)
    kw = dict(budget=40, seed=3, initial_points=2, design=[[0.2, 0.45]], tolerance=0.01)
    return space, evaluate, g, kw


def test_optimizer_restarts_from_a_basin_that_does_not_fit():
    space, ev, g, kw = _two_basins()
    start = np.array([0.9, 0.9])
    stuck = optimize(ev, space, start, restarts=0, log=lambda *_: None, **kw)
    assert stuck.best_point["objective"] > 0.2 and "floor" in stuck.stop_reason and stuck.restarts == 0
    assert np.linalg.norm(stuck.best_point["u"] - g) > 0.4
    lines = []
    res = optimize(ev, space, start, restarts=2, log=lines.append, **kw)
    assert res.restarts == 1 and any(x.startswith("[calibrate] restart 1/2") for x in lines)
    assert np.linalg.norm(res.basins[0]["center"] - stuck.best_point["u"]) < 1e-9  # the same first search
    assert res.best_point["objective"] < 0.01 and np.linalg.norm(res.best_point["u"] - g) < 0.02
    assert len(res.history) <= kw["budget"] and "tolerance" in res.stop_reason
    # a basin that fits well enough (J below restart_above) is not left
    calm = optimize(ev, space, start, restarts=2, restart_above=0.5, log=lambda *_: None, **kw)
    assert calm.restarts == 0 and [h["u"].tolist() for h in calm.history] == [h["u"].tolist() for h in stuck.history]


def test_optimizer_answer_from_an_earlier_basin_uses_that_basins_trust_radius():
    """A restart that finds nothing better leaves the answer in the first basin, chosen with the surfaces of
    that basin's converged trust radius (not the restarted search's wider one)."""
    space, ev, g, kw = _two_basins()
    kw = {**kw, "tolerance": -1.0, "budget": 60, "design": [[0.8, 0.75]]}  # no stop by tolerance
    first = optimize(ev, space, np.array([0.25, 0.3]), restarts=0, log=lambda *_: None, **kw)
    # the budget ends with the restart batch, while the restarted search's trust radius is still Delta0
    kw["budget"] = len(first.history) + 2
    res = optimize(ev, space, np.array([0.25, 0.3]), restarts=1, restart_above=-1.0, log=lambda *_: None, **kw)
    assert res.restarts == 1 and res.best in res.basins[0]["members"] and res.deltas[-1] == 0.25
    assert np.linalg.norm(res.best_point["u"] - g) < 0.03
    assert res.surrogate.bandwidth == pytest.approx(max(2 * res.basins[0]["delta"], 0.15))


def test_start_design_default_local_and_given_points():
    from scipy.stats import qmc
    from yade_lab.calibration.optimize import start_design
    space = _space()
    start = space.to_unit({"a": 0.9, "b": 1e3})
    default = start_design(space, start, 5, seed=3)
    lhs = qmc.LatinHypercube(d=2, seed=3).random(4)
    assert np.allclose(default[0], space.round(start))   # unchanged: the start and a hypercube of the box
    assert np.allclose(default[1:], [space.round(u) for u in lhs])
    extra = space.to_unit({"a": 0.5, "b": 2e3})
    local = start_design(space, start, 5, seed=3, design=[extra, start], design_radius=0.1)
    assert len(local) == 5 and np.allclose(local[1], space.round(extra))   # the start is not repeated
    c = space.round(start)
    for u in local[2:]:
        assert np.all(u >= np.maximum(0, c - 0.1) - 1e-6) and np.all(u <= np.minimum(1, c + 0.1) + 1e-6)


def test_surrogate_recovers_a_quadratic_and_its_jacobian():
    rng = np.random.default_rng(0)
    U = rng.uniform(0, 1, (30, 2))
    R = np.column_stack([1 + 2 * U[:, 0] - U[:, 1] + 0.5 * U[:, 0] * U[:, 1], U[:, 1] ** 2])
    s = fit_surrogate(U, R, np.ones(2), center=np.array([0.5, 0.5]), bandwidth=10.0)
    assert s.quadratic
    assert s.residuals(np.array([0.2, 0.7])) == pytest.approx([1 + 0.4 - 0.7 + 0.07, 0.49], abs=1e-4)
    assert s.jacobian(np.array([0.2, 0.7])) == pytest.approx(np.array([[2 + 0.35, -1 + 0.1], [0.0, 1.4]]), abs=1e-4)


def test_parameter_covariance_of_a_linear_model():
    J = np.array([[2.0, 0.0], [0.0, 0.5], [1.0, 1.0]])
    w, sigma = np.array([1.0, 1.0, 1.0]), np.array([0.1, 0.1, 0.1])
    cov_u, cov, ident = parameter_covariance(J, w, sigma, scale=np.array([1.0, 10.0]))
    expect = 0.01 * np.linalg.inv(J.T @ J)   # equal weights and noise: sigma^2 (J^T J)^-1
    assert cov_u == pytest.approx(expect)
    assert cov[1, 1] == pytest.approx(100 * expect[1, 1])
    assert ident.all()
    _, _, ident = parameter_covariance(np.array([[1.0, 0.0]]), [1.0], [0.1], [1.0, 1.0])
    assert ident.tolist() == [True, False]  # the second parameter does not move any feature


# --- sensitivity ------------------------------------------------------------------------------------------

def test_morris_of_a_known_function():
    """SALib's Morris on y = 2 u0 + u1^2 (u2 inert): mu* of u0 exactly 2 with no spread, u2 exactly 0, u1
    non-linear (sigma > 0, mu* between the smallest and largest slope 2 u1 + Delta over the grid)."""
    X = morris_design(3, trajectories=6, levels=4, seed=3)
    assert X.shape == (6 * 4, 3) and X.min() >= 0 and X.max() <= 1
    assert set(np.round(X.ravel(), 12)) <= {0.0, round(1 / 3, 12), round(2 / 3, 12), 1.0}
    for t in range(6):   # each trajectory moves every parameter once, by the jump 2/3
        steps = np.diff(X[4 * t:4 * t + 4], axis=0)
        assert (np.count_nonzero(np.abs(steps) > 1e-12, axis=1) == 1).all()
        assert np.allclose(np.abs(steps).sum(axis=0), 2 / 3)
    Y = np.column_stack([2 * X[:, 0] + X[:, 1] ** 2, np.zeros(len(X))])
    idx = morris_indices(X, Y, levels=4, seed=3)
    assert idx["mu_star"][0, 0] == pytest.approx(2.0) and idx["mu"][0, 0] == pytest.approx(2.0)
    assert idx["sigma"][0, 0] == pytest.approx(0.0, abs=1e-12)
    assert idx["mu_star"][2, 0] == pytest.approx(0.0, abs=1e-12)
    assert idx["sigma"][1, 0] > 0  # non-linear in u1
    assert 2 / 3 - 1e-9 <= idx["mu_star"][1, 0] <= 4 / 3 + 1e-9
    assert np.all(idx["mu_star"][:, 1] == 0)
    Y[0, 0] = np.nan      # a failed point: that quantity's indices are NaN, the others are kept
    assert np.isnan(morris_indices(X, Y, levels=4, seed=3)["mu"][0, 0])


def test_oat_design_moves_one_parameter_at_a_time():
    space = _space()
    design = oat_design(space, 3)
    base = design[0][2]
    assert len(design) == 1 + 2 * 3
    for kind, name, u in design[1:]:
        i = space.names.index(name)
        assert np.allclose(np.delete(u, i), np.delete(base, i))


# --- the whole workflow on a stand-in model --------------------------------------------------------------

class ToyModel:
    """Direct shear whose strength follows tan(phi) = 0.6 friction + rolling_resistance (no YADE)."""

    def __init__(self, case):
        self.case, self.jobs, self.n = case, 1, 0
        self.blocks = [(0, len(case.measured), 1.0)]

    def simulate_many(self, points, seeds=None):
        seeds = seeds or [None] * len(points)
        out = []
        for p, s in zip(points, seeds):
            self.n += 1
            phi = math.degrees(math.atan(0.6 * p["friction"] + p.get("rolling_resistance", 0.2)))
            out.append([direct_shear(normal_kpa=m.metadata["normal_stress_kpa"], phi_deg=phi, noise=0.005,
                                     seed=(s or 1) * 10 + i, max_strain=0.05, n=60)
                        for i, m in enumerate(self.case.measured)])
        return out

    def counts(self):
        return {"points_simulated": self.n, "points_reused": 0}


def _toy_shear_case_files(tmp_path) -> dict:
    """Measured curves (tan phi = 0.6 x 0.7 + 0.2 at 50, 75, 100 kPa) and a start card in ``tmp_path``; returns the
    raw case dict of the toy direct-shear calibration (friction free in [0.05, 1.5])."""
    phi = math.degrees(math.atan(0.6 * 0.7 + 0.2))
    for s in (50, 75, 100):
        write_curve(tmp_path / f"s{s}.csv", direct_shear(normal_kpa=s, phi_deg=phi, noise=0.005, seed=99,
                                                          max_strain=0.05, n=60))
    card = yaml.safe_load(open(os.path.join(ROOT, "materials", "clay-seed000-table1.yaml")))
    card.update(friction=0.3, rolling_resistance=0.2, bond_strength=0.0)
    (tmp_path / "card.yaml").write_text(yaml.safe_dump(card))
    return {"experiment": "rockfill-shear", "material": "card.yaml", "measured": [f"s{s}.csv" for s in (50, 75, 100)],
            "parameters": {"friction": [0.05, 1.5]}, "budget": 12, "seed": 1, "sets": {"shear_strain_max": 0.05}}


def test_calibrate_and_sensitivity_outputs_on_a_toy_model(tmp_path):
    raw = _toy_shear_case_files(tmp_path)
    (tmp_path / "case.yaml").write_text(yaml.safe_dump(raw))
    case = load_case(tmp_path / "case.yaml")
    out = tmp_path / "out"
    lines = []
    s = calibrate(case, str(out), model=ToyModel(case), log=lines.append)
    assert s["parameters"]["friction"]["calibrated"] == pytest.approx(0.7, abs=0.02)
    assert s["parameters"]["friction"]["std"] is not None and s["parameters"]["friction"]["std"] < 0.05
    assert s["objective"]["after"] < s["objective"]["before"]
    assert len(s["noise"]["objective"]) == 3
    written = json.loads((out / "calibration.json").read_text())
    assert written["evaluations"]["points"] == 12
    from yade_lab.cards import load_card
    assert load_card(out / "material-calibrated.yaml")["friction"] == s["parameters"]["friction"]["calibrated"]
    assert (out / "fit-rockfill-shear.png").stat().st_size > 0 and (out / "points.csv").exists()
    assert any("[calibrate] batch" in ln for ln in lines)
    case.sensitivity = {"parameters": ["friction", "rolling_resistance"], "trajectories": 3}
    m = sensitivity(case, str(tmp_path / "m"), method="morris", model=ToyModel(case), log=lambda *_: None)
    rows = {(r["parameter"], r["feature"]): r for r in m["table"]}
    assert rows[("friction", "end")]["mu_star"] > 0 and rows[("rolling_resistance", "end")]["mu_star"] > 0
    assert (tmp_path / "m" / "sensitivity.csv").exists() and (tmp_path / "m" / "morris.png").exists()
    o = sensitivity(case, str(tmp_path / "o"), method="oat", model=ToyModel(case), log=lambda *_: None)
    assert o["evaluations"]["points"] == 1 + 2 * 5
    assert (tmp_path / "o" / "oat.png").exists()


def test_cli_reports_bad_case(tmp_path, capsys):
    from yade_lab.cli import main
    (tmp_path / "case.yaml").write_text("experiment: clay-triaxial\nmaterial: nope.yaml\nmeasured: [a.csv]\n")
    assert main(["calibrate", str(tmp_path / "case.yaml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "material" in err and "does not exist" in err


def test_replicates_average_the_packings(tmp_path):
    for s in (50, 75):
        write_curve(tmp_path / f"s{s}.csv", direct_shear(normal_kpa=s, phi_deg=35.0, noise=0.005, seed=9,
                                                          max_strain=0.05, n=60))
    card = yaml.safe_load(open(os.path.join(ROOT, "materials", "clay-seed000-table1.yaml")))
    card.update(friction=0.3, rolling_resistance=0.2)
    (tmp_path / "card.yaml").write_text(yaml.safe_dump(card))
    raw = {"experiment": "rockfill-shear", "material": "card.yaml", "measured": ["s50.csv", "s75.csv"],
           "parameters": {"friction": [0.05, 1.5]}, "budget": 6, "seeds": [2], "replicates": 2,
           "sets": {"shear_strain_max": 0.05}}
    (tmp_path / "case.yaml").write_text(yaml.safe_dump(raw))
    case = load_case(tmp_path / "case.yaml")
    assert case.replicates == 2
    model = ToyModel(case)
    s = calibrate(case, str(tmp_path / "out"), model=model, log=lambda *_: None)
    assert model.n == 6 * 2 + 1   # every optimiser point at two packings, one noise seed
    assert "replicates" in s["noise"]["residual_std_source"]
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(dict(raw, seeds=[1001])))
    with pytest.raises(LabInputError) as e:
        load_case(tmp_path / "bad.yaml")
    assert e.value.key == "seeds"


def test_failed_points_stay_out_of_the_surfaces():
    space, ev, _ = _toy((0.3, 2e4))

    def evaluate(us):
        out = []
        for u, (r, w) in zip(us, ev(us)):
            bad = space.from_unit(u)["a"] > 0.6   # the simulation "fails" there: residual 1 everywhere
            out.append((np.ones_like(r) if bad else r, w, bad))
        return out
    res = optimize(evaluate, space, space.to_unit({"a": 0.9, "b": 1e3}), budget=20, seed=5, log=lambda *_: None)
    assert any(h["failed"] for h in res.history)
    best = space.from_unit(res.best_point["u"])
    assert not res.best_point["failed"]
    assert best["a"] == pytest.approx(0.3, abs=0.02)


class OffsetToyModel(ToyModel):
    """The toy direct shear with a 'size effect': tan(phi) larger by ``offset`` than the quick model's."""

    def __init__(self, case, offset):
        super().__init__(case)
        self.offset = offset

    def simulate_many(self, points, seeds=None):
        shifted = [dict(p, rolling_resistance=p.get("rolling_resistance", 0.2) + self.offset) for p in points]
        return super().simulate_many(shifted, seeds)


def test_refine_corrects_the_quick_calibration_on_the_larger_size(tmp_path):
    raw = dict(_toy_shear_case_files(tmp_path),
               refine={"sets": {"shear_strain_max": 0.05}, "steps": 3, "tolerance": 0.01})
    (tmp_path / "case.yaml").write_text(yaml.safe_dump(raw))
    case = load_case(tmp_path / "case.yaml")
    assert case.refine["steps"] == 3 and case.refine["quick"] is False
    full = []

    def factory(fcase):
        full.append(OffsetToyModel(fcase, offset=0.06))   # the larger size needs friction 0.6 instead of 0.7
        return full[-1]
    s = calibrate(case, str(tmp_path / "out"), model=ToyModel(case), refine_model=factory, log=lambda *_: None)
    p = s["parameters"]["friction"]
    assert p["calibrated"] == pytest.approx(0.7, abs=0.02)           # the quick model's answer
    assert p["refined"] == pytest.approx(0.6, abs=0.02)              # corrected on the larger size
    r = s["refine"]
    assert r["objective_after"] < 0.5 * r["objective_before"]
    assert 2 <= full[0].n <= 4                                       # a few larger-size runs, not a new search
    from yade_lab.cards import load_card
    assert load_card(tmp_path / "out" / "material-calibrated.yaml")["friction"] == p["refined"]
    header = (tmp_path / "out" / "material-calibrated.yaml").read_text().split("\n")[2]
    assert header.endswith(f"refined at the larger size: J {r['objective_before']:.4g} -> {r['objective_after']:.4g}")
    assert load_card(tmp_path / "out" / "material-calibrated-quick.yaml")["friction"] == p["calibrated"]
    assert (tmp_path / "out" / "fit-refine.png").stat().st_size > 0
    for bad, key in (({"steps": -1}, "refine.steps"), ({"step_limit": 2.0}, "refine.step_limit"),
                     ({"speed": 1}, "refine.speed"), ("fast", "refine")):
        (tmp_path / "bad.yaml").write_text(yaml.safe_dump(dict(raw, refine=bad)))
        with pytest.raises(LabInputError) as e:
            load_case(tmp_path / "bad.yaml")
        assert e.value.key == key


class PackingBiasToyModel(OffsetToyModel):
    """The larger-size toy whose packings bias tan(phi): seed 1 by +bias, seed 1001 by -bias."""

    def __init__(self, case, offset, bias):
        super().__init__(case, offset)
        self.bias, self.seeds_seen = bias, []

    def simulate_many(self, points, seeds=None):
        seeds = seeds or [None] * len(points)
        self.seeds_seen += list(seeds)
        out = []
        for p, s in zip(points, seeds):
            sign = 1.0 if (s or 1) == 1 else -1.0
            out += super().simulate_many([dict(p, rolling_resistance=p.get("rolling_resistance", 0.2)
                                               + sign * self.bias)], [s])
        return out


def test_refine_replicates_average_the_packing_bias(tmp_path):
    base = _toy_shear_case_files(tmp_path)
    refined = {}
    for reps in (1, 2):
        raw = dict(base, refine={"sets": {"shear_strain_max": 0.05}, "steps": 3, "tolerance": 0.005,
                                 "replicates": reps})
        (tmp_path / "case.yaml").write_text(yaml.safe_dump(raw))
        case = load_case(tmp_path / "case.yaml")
        assert case.refine["replicates"] == reps
        full = []

        def factory(fcase):
            full.append(PackingBiasToyModel(fcase, offset=0.06, bias=0.03))
            return full[-1]
        s = calibrate(case, str(tmp_path / f"out{reps}"), model=ToyModel(case), refine_model=factory,
                      log=lambda *_: None)
        refined[reps] = s["parameters"]["friction"]["refined"]
        assert s["refine"]["replicate_seeds"] == [1, 1001][:reps]
        assert set(full[0].seeds_seen) == ({None} if reps == 1 else {1, 1001})
    # one packing fits its own bias (friction 0.55); two packings average it out (the unbiased 0.6)
    assert refined[1] == pytest.approx(0.55, abs=0.02)
    assert refined[2] == pytest.approx(0.6, abs=0.02)
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(dict(base, refine={"replicates": 0})))
    with pytest.raises(LabInputError) as e:
        load_case(tmp_path / "bad.yaml")
    assert e.value.key == "refine.replicates"
