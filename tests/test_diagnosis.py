"""Discrepancy workflow without YADE: regions, gap, noise, scoring, effects registry, and the whole
workflow on an analytic stand-in for the lab (a drained triaxial 'material' whose strength saturates
in friction, as sphere packings do, and which knows bonds, rolling resistance and clumps)."""
import json
import math
import os

import numpy as np
import pytest
import yaml

from yade_lab.cards import load_card
from yade_lab.cli import main as cli_main
from yade_lab.diagnosis import effects as fx
from yade_lab.diagnosis import regions as rg
from yade_lab.diagnosis.hidden import mean_curve, strip
from yade_lab.diagnosis.report import CONTRACT_KEYS
from yade_lab.diagnosis.workflow import diagnose, load_diagnosis_case, score_candidate
from yade_lab.errors import LabInputError
from yade_lab.measured import Curve, read_curve, write_curve

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLAY = os.path.join(ROOT, "materials", "clay-seed000-table1.yaml")


# --- an analytic material ----------------------------------------------------------------------------

def analytic_curve(values, confining, seed=1, n=40, strain_max=0.08, noise=0.01):
    """Drained triaxial q(eps_a), eps_v(eps_a) of a card's values (dict) at a confining stress (kPa)."""
    mu, rr = values["friction"], values.get("rolling_resistance", 0.0)
    bond = values.get("bond_strength", 0.0) / 1e3
    aspect = values.get("clump_aspect_ratio", 1.0) if values.get("particle_shape", "sphere") == "clump" else 1.0
    m_max = 0.9 + 2.0 * rr + 0.8 * (aspect - 1.0)
    M = m_max * (1.0 - math.exp(-mu / 0.25))
    q_cs = M * confining + 0.3 * bond
    q_pk = q_cs + 1.2 * bond + 0.05 * q_cs
    eps = np.linspace(0.0, strain_max, n)
    e0 = 0.006 / (1.0 + bond / confining)
    rise = 1.0 - np.exp(-eps / e0)
    bump = (q_pk - q_cs) * (eps / 0.02) * np.exp(1.0 - eps / 0.02)
    q = q_cs * rise + bump
    ev = 0.01 * (1.0 - np.exp(-eps / 0.01)) - (0.25 * rr + 0.05 * mu) * eps
    rng = np.random.default_rng(int(seed) * 7919 + int(confining))
    q = q * (1.0 + noise * rng.standard_normal()) + noise * q_cs * rng.standard_normal(n) * 0.3
    ev = ev + noise * 0.002 * rng.standard_normal(n)
    return Curve("triaxial", {"drainage": "drained", "confining_stress_kpa": confining, "ocr": 1.0},
                 {"axial_strain": eps, "q_kpa": q, "volumetric_strain": ev, "p_kpa": confining + q / 3.0})


def analytic_shear(values, normal, seed=1, n=30, strain_max=0.05, noise=0.01):
    """Direct shear tau(shear strain) of a card's values at a normal stress (kPa)."""
    mu, rr = values["friction"], values.get("rolling_resistance", 0.0)
    bond = values.get("bond_strength", 0.0) / 1e3
    m_max = 0.7 + 2.0 * rr
    tan_phi = m_max * (1.0 - math.exp(-mu / 0.25))
    tau_end = tan_phi * normal + 0.4 * bond + 3.0
    x = np.linspace(0.0, strain_max, n)
    x0 = 0.01 * (3e5 / values["stiffness"]) ** 0.5
    rng = np.random.default_rng(int(seed) * 104729 + int(normal))
    tau = tau_end * (1.0 - np.exp(-x / x0)) * (1.0 + noise * rng.standard_normal())
    dn = (2.0 + 10 * rr) * x - 0.5 * (1 - np.exp(-x / 0.005))
    return Curve("direct_shear", {"normal_stress_kpa": normal},
                 {"shear_strain": x, "shear_stress_kpa": tau, "normal_displacement_mm": dn})


class AnalyticModel:
    """Stand-in for RecordingModel: the case's card + a parameter point -> analytic curves."""

    def __init__(self, case, store, jobs=None, log=None):
        self.case = case
        self.base = case.start_card
        self.blocks = [(0, len(case.measured), 1.0)]
        self.record = []
        self.points = 0
        self.jobs = 1

    def simulate_many(self, points, seeds=None):
        seeds = seeds or [None] * len(points)
        out = []
        for p, s in zip(points, seeds):
            vals = self.base.with_values(**p).to_dict()
            if self.case.experiment == "rockfill-shear":
                curves = [analytic_shear(vals, float(m.metadata["normal_stress_kpa"]), seed=s or self.case.seed)
                          for m in self.case.measured]
            else:
                curves = [analytic_curve(vals, float(m.metadata["confining_stress_kpa"]), seed=s or self.case.seed)
                          for m in self.case.measured]
            self.points += 1
            self.record.append((dict(p), s, curves))
            out.append(curves)
        return out

    def simulate(self, params, seed=None):
        return self.simulate_many([params], [seed])[0]

    def counts(self):
        return {"points_simulated": self.points, "points_reused": 0, "runs_simulated": self.points * 3,
                "runs_reused": 0, "runs_failed": 0, "simulation_wall_time_s": 0.0}


def _case(tmp_path, hidden: dict, start: dict, diagnosis=None, seed_data=11):
    base = load_card(CLAY).with_values(bond_strength=0.0, bond_stiffness=0.0)
    truth = base.with_values(**hidden).to_dict()
    files = []
    for conf in (100.0, 200.0, 400.0):
        p = tmp_path / f"d{int(conf)}.csv"
        write_curve(p, analytic_curve(truth, conf, seed=seed_data))
        files.append(p.name)
    from yade_lab.cards import dump_card
    dump_card(base.with_values(**start), tmp_path / "start.yaml")
    raw = {"experiment": "clay-triaxial", "material": "start.yaml", "measured": files, "quick": True, "seed": 1,
           "sets": {"axial_strain_max": 0.08}}
    if diagnosis:
        raw["diagnosis"] = diagnosis
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump(raw))
    return str(path)


# --- regions ----------------------------------------------------------------------------------------

def test_dense_regions_and_gap():
    vals = load_card(CLAY).to_dict()
    m = analytic_curve(vals, 200.0, noise=0.0)
    feats = rg.features([m], [m])
    regions = {f.region for f in feats}
    assert {"small_strain_stiffness", "peak", "post_peak", "large_strain", "volumetric", "dilatancy"} <= regions
    assert all(abs(f.residual) < 1e-12 for f in feats)
    s = Curve(m.kind, dict(m.metadata), {k: (v * 1.1 if k == "q_kpa" else v) for k, v in m.columns.items()})
    g = rg.gap(rg.features([m], [s]))
    assert g["regions"]["peak"] == pytest.approx(0.1, rel=1e-6)
    assert g["regions"]["large_strain"] == pytest.approx(0.1, rel=1e-3)
    assert g["regions"]["volumetric"] == pytest.approx(0.0, abs=1e-12)
    assert 0 < g["overall"] < 0.1


def test_sparse_points_support_only_their_regions():
    """Table 4 style: one strength at 5 % shear strain per normal stress."""
    ms = [Curve("direct_shear", {"normal_stress_kpa": s}, {"shear_strain": np.array([0.05]),
                                                           "shear_stress_kpa": np.array([t])})
          for s, t in ((50.0, 61.0), (75.0, 70.2), (100.0, 87.6))]
    sims = []
    for s in (50.0, 75.0, 100.0):
        x = np.linspace(0, 0.05, 30)
        sims.append(Curve("direct_shear", {"normal_stress_kpa": s},
                          {"shear_strain": x, "shear_stress_kpa": 0.8 * s * (1 - np.exp(-x / 0.01)),
                           "normal_displacement_mm": 10 * x}))
    feats = rg.features(ms, sims)
    assert {f.region for f in feats} == {"large_strain", "stress_dependence"}
    ls = [f for f in feats if f.region == "large_strain"]
    assert [f.measured for f in ls] == [61.0, 70.2, 87.6]
    assert ls[0].simulated == pytest.approx(0.8 * 50 * (1 - math.exp(-5)))
    slope = next(f for f in feats if f.name == "strength_slope")
    assert slope.measured == pytest.approx(np.polyfit([50, 75, 100], [61, 70.2, 87.6], 1)[0])
    icpt = next(f for f in feats if f.name == "strength_intercept")
    assert icpt.measured > 30  # the measured line has a large intercept (apparent cohesion)
    rows = rg.disagreement_table(feats, np.full(len(feats), 0.02), 3)
    assert {"condition", "region", "measured", "simulated", "relative_error"} <= set(rows[0])
    assert all(r["exceeds_noise"] for r in rows if r["region"] == "large_strain")


def test_failed_simulation_counts_fully():
    m = analytic_curve(load_card(CLAY).to_dict(), 100.0)
    feats = rg.features([m], [None])
    assert all(f.residual == rg.FAILED_RESIDUAL for f in feats)


def test_noise_threshold_and_within_noise():
    vals = load_card(CLAY).to_dict()
    m = analytic_curve(vals, 100.0, seed=1)
    runs = [rg.features([m], [analytic_curve(vals, 100.0, seed=s)]) for s in (2, 3, 4)]
    sigma = rg.noise(runs)
    assert np.all(sigma >= rg.NOISE_FLOOR)
    mean = rg.mean_features(runs)
    assert rg.within_noise(mean, sigma, 3)["all_within_noise"]
    strong = dict(vals, friction=0.6)
    off = rg.mean_features([rg.features([m], [analytic_curve(strong, 100.0, seed=s)]) for s in (2, 3, 4)])
    chk = rg.within_noise(off, sigma, 3)
    assert not chk["all_within_noise"] and not chk["regions"]["large_strain"]["within_noise"]


def _feat(cond, region, name, sim, measured=1.0):
    return rg.RegionFeature(cond, region, name, measured, sim, 1.0)


def test_noise_is_pooled_over_conditions_of_one_feature():
    # peak scatters by 0.1 at condition a and 0 at b (three seeds agreeing by chance): both get the RMS 0.0707
    runs = [[_feat("a", "peak", "peak_stress", 1.0 + d), _feat("b", "peak", "peak_stress", 1.0),
             _feat("a", "large_strain", "end_stress", 1.0 + 2 * d)] for d in (-0.1, 0.0, 0.1)]
    sigma = rg.noise(runs)
    assert sigma[0] == pytest.approx(math.sqrt(0.1 ** 2 / 2)) and sigma[1] == pytest.approx(sigma[0])
    assert sigma[2] == pytest.approx(0.2)   # another feature: its own


def test_gap_beyond_noise_counts_only_the_excess():
    feats = [_feat("a", "peak", "peak_stress", 1.3), _feat("b", "peak", "peak_stress", 0.95),
             _feat("a", "volumetric", "end_volume", 2.0)]
    sigma = np.array([0.05, 0.05, 1.0])   # thresholds 2 sigma sqrt(1 + 1/3): 0.1155, 0.1155, 2.31
    t = rg.thresholds(sigma, 3)
    e = rg.excess_residuals(feats, sigma, 3)
    assert e[0] == pytest.approx(0.3 - t[0]) and e[1] == 0.0 and e[2] == 0.0
    g = rg.excess_gap(feats, sigma, 3)
    assert g["regions"]["peak"] == pytest.approx(math.sqrt((0.3 - t[0]) ** 2 / 2)) and g["regions"]["volumetric"] == 0
    assert g["overall"] == pytest.approx(math.sqrt(g["regions"]["peak"] ** 2 / 2))
    raw = rg.gap(feats)
    assert raw["overall"] > 3 * g["overall"]   # the raw gap is the noisy volumetric residual's
    rows = rg.disagreement_table(feats, sigma, 3)
    assert rows[0]["excess"] == pytest.approx(e[0]) and rows[2]["excess"] == 0.0 and rows[2]["exceeds_noise"] is False


def test_feature_weights_balance_regions():
    fs = [rg.RegionFeature("a", "large_strain", "x", 1, 1, 1)] * 3 + [rg.RegionFeature("s", "stress_dependence", "y", 1, 1, 1)]
    w = rg.feature_weights(fs)
    assert w.sum() == pytest.approx(1.0)
    assert w[-1] == pytest.approx(0.5) and w[0] == pytest.approx(0.5 / 3)


# --- scoring ------------------------------------------------------------------------------------------

def test_score_explains_aligned_residual():
    w = np.ones(4) / 4
    r = np.array([-0.2, -0.4, 0.0, -0.1])
    s = np.array([0.1, 0.2, 0.0, 0.05])        # the effect adds exactly the missing shape
    sc = score_candidate(r, s, None, [], w)
    assert sc["score"] == pytest.approx(1.0)
    assert sc["alpha"] == pytest.approx(2.0)
    assert score_candidate(r, -s, None, [], w)["score"] == pytest.approx(0.0)  # only non-negative steps
    assert score_candidate(r, np.array([0, 0, 1.0, 0]), None, [], w)["score"] == pytest.approx(0.0)


def test_score_projects_out_existing_parameters():
    """A signature the existing parameter can produce itself explains nothing new, unless that parameter
    sits at its bound."""
    w = np.ones(3) / 3
    J = np.array([[1.0], [1.0], [1.0]])          # friction raises every feature
    r = np.array([-0.3, -0.3, -0.3])
    s = np.array([0.1, 0.1, 0.1])                # an effect doing the same
    free = score_candidate(r, s, J, [0.5], w)
    assert free["base"] == pytest.approx(0.0, abs=1e-10) and free["score"] == 0.0
    at_bound = score_candidate(r, s, J, [1.0], w)  # friction already at its upper bound
    assert at_bound["score"] == pytest.approx(1.0) and at_bound["alpha"] >= 3.0 - 1e-6  # (+ friction down: not unique)


def test_alpha_is_capped():
    sc = score_candidate(np.array([-1.0]), np.array([0.01]), None, [], np.ones(1))
    assert sc["alpha"] == pytest.approx(fx.ALPHA_MAX)
    assert 0 < sc["score"] < 0.1


# --- effects --------------------------------------------------------------------------------------------

def test_effects_registry():
    card = load_card(CLAY)
    names = [e.name for e in fx.available_effects()]
    assert {"rolling_resistance", "bond_cohesion"} <= set(names)
    assert "bond_cohesion" not in [e.name for e in fx.off_effects(card)]          # the clay card has bonds
    bare = card.with_values(bond_strength=0.0, bond_stiffness=0.0)
    assert "bond_cohesion" in [e.name for e in fx.off_effects(bare)]
    for e in fx.EFFECTS.values():
        assert e.expected_signature and e.parameters
        for p in e.parameters:
            assert p.lower < p.upper and p.doc
    b = fx.get_effect("bond_cohesion")
    meas = [Curve("triaxial", {"confining_stress_kpa": c, "drainage": "drained"}, {}) for c in (100.0, 200.0, 400.0)]
    probe = b.probe_values(bare, meas)
    assert probe["bond_strength"] == pytest.approx(0.5 * 233.333e3, rel=1e-2)
    assert probe["bond_stiffness"] == pytest.approx(3.5e4 / (math.pi * 0.0025 ** 2), rel=1e-2)
    on = b.on_values(bare, meas, alpha=2.0)
    assert on["bond_strength"] == pytest.approx(2 * probe["bond_strength"], rel=1e-6)
    assert on["bond_stiffness"] == probe["bond_stiffness"]
    bare.with_values(**on)  # a valid card
    if "particle_shape" in names:
        ps = fx.get_effect("particle_shape")
        assert not ps.is_on(bare)
        assert ps.is_on(bare.with_values(**ps.probe_values(bare, meas)))


def test_effect_switched_off_by_a_recalibration():
    rr, bond = fx.get_effect("rolling_resistance"), fx.get_effect("bond_cohesion")
    assert rr.is_off_at({"friction": 0.3, "rolling_resistance": 0.0})
    assert not rr.is_off_at({"friction": 0.3, "rolling_resistance": 0.05})
    assert bond.is_off_at({"friction": 0.3, "bond_strength": 2.0e4})     # off (0) lies below the box
    assert not bond.is_off_at({"friction": 0.3, "bond_strength": 5.0e4})
    assert not rr.is_off_at({"friction": 0.3})                            # no effect parameter given


def test_hidden_strip_removes_origin():
    c = Curve("triaxial", {"drainage": "drained", "confining_stress_kpa": 100.0, "run_id": "abc", "seed": 7,
                           "source": "simulated by yade-lab"},
              {"axial_strain": np.linspace(0, 0.1, 11), "q_kpa": np.arange(11.0)})
    s = strip(c, points_at=[0.05])
    assert set(s.metadata) == {"drainage", "confining_stress_kpa"}
    assert s.columns["q_kpa"].tolist() == [5.0]
    assert len(strip(c, every=3)) == 5


def test_mean_curve_of_repeated_specimens():
    x1 = np.linspace(0, 0.1, 11)
    x2 = np.linspace(0, 0.1, 21)                       # another packing's samples fall elsewhere
    a = Curve("triaxial", {"drainage": "drained"}, {"axial_strain": x1, "q_kpa": 100 * x1 + 1.0})
    b = Curve("triaxial", {"drainage": "drained"}, {"axial_strain": x2, "q_kpa": 100 * x2 - 1.0})
    m = mean_curve([a, b])
    assert m.columns["axial_strain"].tolist() == x1.tolist()
    assert np.allclose(m.columns["q_kpa"], 100 * x1)    # the +-1 kPa packing offsets cancel
    assert mean_curve([a]) is a


# --- case options ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("opts, key", [
    ({"bogus": 1}, "diagnosis.bogus"),
    ({"budget_effect": 0}, "diagnosis.budget_effect"),
    ({"min_score": 2}, "diagnosis.min_score"),
    ({"effects": ["crushing"]}, "diagnosis.effects"),
    ({"probe": {"friction": 0.3}}, "diagnosis.probe"),
    ({"max_noise_ratio": 0}, "diagnosis.max_noise_ratio"),
    ({"recalibration_replicates": 0}, "diagnosis.recalibration_replicates"),
    ({"recalibration_objective": "excess"}, "diagnosis.recalibration_objective"),
])
def test_bad_diagnosis_options(tmp_path, opts, key):
    path = _case(tmp_path, {}, {}, diagnosis=opts)
    with pytest.raises(LabInputError) as exc:
        load_diagnosis_case(path)
    assert exc.value.key == key


# --- the whole workflow on the analytic material --------------------------------------------------------

def _run(tmp_path, hidden, start, **opts):
    path = _case(tmp_path, hidden, start, diagnosis=dict({"budget_existing": 10, "budget_effect": 16}, **opts))
    res = diagnose(path, str(tmp_path / "out"), log=lambda *_: None, model_factory=AnalyticModel)
    with open(tmp_path / "out" / "diagnosis.json") as fh:
        doc = json.load(fh)
    return res, doc


def test_workflow_names_hidden_bonds(tmp_path):
    res, doc = _run(tmp_path, {"bond_strength": 3.0e4, "bond_stiffness": 1e9, "friction": 0.3}, {"friction": 0.15})
    assert doc["missing_effect"] == "bond_cohesion"
    assert doc["candidates"][0]["effect"] == "bond_cohesion"
    assert doc["gap_after"] <= 0.3 * doc["gap_before"]
    assert doc["added_parameters"]["bond_strength"] == pytest.approx(3.0e4, rel=0.25)
    card = load_card(doc["material_out"])
    assert card["bond_strength"] == doc["added_parameters"]["bond_strength"]
    for k in CONTRACT_KEYS:
        assert k in doc
    assert os.path.exists(doc["report"]) and all(os.path.exists(p) for p in doc["plots"])
    text = open(doc["report"]).read()
    assert "bond_cohesion" in text and "Cost" in text


def test_compensating_friction_small_budget_still_finds_the_bonds(tmp_path):
    """The YADE bond proof's situation: the calibration raised friction (0.15 hidden) to fake the bonds'
    strength, and the budgets are small (6 points, 8 with the effect). The recalibration must start
    where the probes point, friction stepped back down with the bonds on (it started at the raised
    friction before, and 7 to 8 points then reached gap 0.20 of 0.39 with a bond strength of 5.1e4)."""
    path = _case(tmp_path, {"bond_strength": 1.1e5, "bond_stiffness": 1e9, "friction": 0.15}, {"friction": 0.3},
                 diagnosis={"budget_existing": 6, "budget_effect": 8, "effects": ["rolling_resistance", "bond_cohesion"]})
    raw = yaml.safe_load(open(path))
    raw["parameters"] = {"friction": [0.05, 1.0]}
    open(path, "w").write(yaml.safe_dump(raw))
    res = diagnose(path, str(tmp_path / "out"), log=lambda *_: None, model_factory=AnalyticModel)
    doc = res["json"]
    assert doc["calibrated_existing"]["friction"] > 0.4                 # friction compensates
    bond = next(c for c in doc["candidates"] if c["effect"] == "bond_cohesion")
    assert bond["existing_step"]["friction"] < -0.2                      # the probes undo it ...
    first = res["stages"]["calibrate_bond_cohesion"]["parameters"]["friction"]["start"]
    assert first < doc["calibrated_existing"]["friction"] - 0.2          # ... and the recalibration starts there
    assert bond["score"] >= 0.9
    assert doc["missing_effect"] == "bond_cohesion"
    assert doc["gap_after"] <= 0.3 * doc["gap_before"]
    assert doc["added_parameters"]["bond_strength"] == pytest.approx(1.1e5, rel=0.2)


def test_recalibration_replicates_average_packings_of_each_point(tmp_path):
    seen = []

    class Spy(AnalyticModel):
        def simulate_many(self, points, seeds=None):
            seen.append((self.case.replicates, list(seeds or [])))
            return super().simulate_many(points, seeds)

    path = _case(tmp_path, {"rolling_resistance": 0.2, "friction": 0.6}, {"friction": 0.6},
                 diagnosis={"budget_existing": 10, "budget_effect": 16, "recalibration_replicates": 2})
    res = diagnose(path, str(tmp_path / "out"), log=lambda *_: None, model_factory=Spy)
    assert res["json"]["missing_effect"] == "rolling_resistance"
    with_effect = [sd for reps, sd in seen if reps == 2]
    assert with_effect and all(sd and set(sd) == {1, 1001} for sd in with_effect[:1])   # the design, at 2 packings
    assert all(reps == 1 for reps, sd in seen[:1])                                        # step 1 at one packing
    st = res["stages"]["calibrate_rolling_resistance"]
    assert "smallest gap beyond noise" in st["chosen_by"]
    assert st["added_parameters"]["rolling_resistance"] == pytest.approx(0.2, abs=0.05)


def test_smallest_gap_point_needs_every_packing():
    from yade_lab.diagnosis.workflow import _smallest_gap_point

    class Rec:
        # a=1: both packings, each run failed; a=2: a run at packing 1 only (never read: it would fail on this Case)
        record = [({"a": 1.0}, 1, [None]), ({"a": 1.0}, 1001, [None]), ({"a": 2.0}, 1, ["curve"])]

    class Case:
        seed, replicates = 1, 2
    # nothing to choose from: a=1 failed, a=2 lacks packing 1001
    assert _smallest_gap_point(Rec(), Case(), None, {"a": 0.0}) is None


def test_smallest_gap_point_breaks_ties_by_the_raw_gap(tmp_path):
    """Two points both within the noise everywhere (gap beyond noise 0 on a wide ruler): the answer is the one
    with the smaller raw gap, not the first one evaluated."""
    import dataclasses
    from yade_lab.diagnosis.workflow import _smallest_gap_point, block_features
    case, _, _ = load_diagnosis_case(_sparse_case(tmp_path, {}))
    case_e = dataclasses.replace(case, replicates=2)
    model = AnalyticModel(case_e, None)
    far, near = {"friction": 0.6, "stiffness": 3e5}, {"friction": 1.0, "stiffness": 3e5}
    for pt in (far, near):                      # 'far' first: a strict '<' on the excess alone would keep it
        model.simulate_many([pt, pt], [1, 1001])
    n = len(block_features(case_e, model.record[0][2]))
    wide = np.full(n, 10.0)                     # thresholds of 10 x the reference: every excess is 0
    g, params, raw = _smallest_gap_point(model, case_e, wide, near)
    assert g == 0.0 and params == near
    raws = {}
    for pt in (far, near):
        runs = [c for p, sd, c in model.record if p == pt]
        raws[pt["friction"]] = rg.gap(rg.mean_features([block_features(case_e, c) for c in runs]))["overall"]
    assert raw == pytest.approx(raws[1.0]) and raws[1.0] < raws[0.6]


def test_gaps_at_points_put_the_truth_near_zero_beyond_noise(tmp_path):
    from yade_lab.diagnosis.workflow import gaps_at_points
    path = _case(tmp_path, {"rolling_resistance": 0.2, "friction": 0.6}, {"friction": 0.6})
    rows = gaps_at_points(path, [{"name": "before", "params": {"friction": 0.6}, "seeds": [1, 2, 3]},
                                 {"name": "truth", "params": {"friction": 0.6, "rolling_resistance": 0.2},
                                  "seeds": [1, 2, 3]}],
                          store=str(tmp_path / "store"), log=lambda *_: None, model_factory=AnalyticModel)
    before, truth = rows
    assert before["gap_beyond_noise"] > 0.05 and truth["gap_beyond_noise"] < 0.3 * before["gap_beyond_noise"]
    assert truth["gap_beyond_noise"] <= truth["raw_gap"] and before["gap_beyond_noise"] <= before["raw_gap"]


def test_workflow_names_hidden_rolling_resistance(tmp_path):
    # friction alone saturates below the measured strength (as for the paper's rockfill at mu = 1)
    res, doc = _run(tmp_path, {"rolling_resistance": 0.2, "friction": 0.6}, {"friction": 0.6})
    assert doc["missing_effect"] == "rolling_resistance", doc["candidates"]
    assert doc["gap_after"] <= 0.3 * doc["gap_before"]
    assert doc["added_parameters"]["rolling_resistance"] == pytest.approx(0.2, abs=0.05)


def test_workflow_control_is_null(tmp_path):
    res, doc = _run(tmp_path, {"friction": 0.3}, {"friction": 0.15})
    assert doc["missing_effect"] is None
    assert doc["gap_after"] == doc["gap_before"]
    assert doc["added_parameters"] == {}
    assert doc["calibrated_existing"]["friction"] == pytest.approx(0.3, abs=0.05)
    assert "explains the data within the DEM noise" in doc["explanation"]
    assert load_card(doc["material_out"])["bond_strength"] == 0.0


def test_workflow_unexplained_is_null(tmp_path):
    """Data no candidate can produce (a strength that does not grow with confinement) are not blamed on an
    effect. Bonds with a low friction do come closer (the gap falls by about 40 %), but leave it some 20
    noise gaps off: the least bad candidate, not the missing physics (``max_noise_ratio``)."""
    path = _case(tmp_path, {"friction": 0.3}, {"friction": 0.15},
                 diagnosis={"budget_existing": 8, "budget_effect": 10})
    # overwrite the measured data: the strength line decreases with the confining stress
    for conf in (100.0, 200.0, 400.0):
        p = tmp_path / f"d{int(conf)}.csv"
        c = read_curve(p)
        c.columns["q_kpa"] = c.columns["q_kpa"] * (300.0 / conf)
        c.source = ""
        write_curve(p, c)
    res = diagnose(path, str(tmp_path / "out"), log=lambda *_: None, model_factory=AnalyticModel)
    doc = res["json"]
    assert doc["missing_effect"] is None
    assert doc["gap_after"] == doc["gap_before"]
    assert "none" in doc["explanation"].lower() or "no candidate" in doc["explanation"].lower()
    assert all(c["status"] != "accepted" for c in doc["candidates"])


def test_gap_evaluator_objective_is_the_raw_gap(tmp_path):
    """The recalibration objective 'gap': J of the calibration equals the diagnosis' raw gap of the same runs,
    every region weighing the same (here five regions of a drained series, with 3 to 4 features each)."""
    from yade_lab.diagnosis.workflow import block_features, gap_evaluator
    path = _case(tmp_path, {"friction": 0.3}, {"friction": 0.15})
    case, _, _ = load_diagnosis_case(path)
    sims = AnalyticModel(case, None).simulate_many([{"friction": 0.2}])[0]
    ev = gap_evaluator(case)(case.measured, sims)
    feats = block_features(case, sims)
    assert ev.value == pytest.approx(rg.gap(feats)["overall"], rel=1e-12)
    assert ev.value > 0.05
    assert sum(ev.weights) == pytest.approx(1.0)
    assert len(set(f.region for f in feats)) >= 4


def _sparse_case(tmp_path, diagnosis):
    rock = load_card(os.path.join(ROOT, "materials", "rockfill-seed000-table3.yaml"))
    truth = rock.with_values(friction=1.0, rolling_resistance=0.25).to_dict()
    files = []
    for sn in (50.0, 75.0, 100.0):
        c = analytic_shear(truth, sn, seed=11)
        p = tmp_path / f"s{int(sn)}.csv"
        write_curve(p, Curve("direct_shear", {"normal_stress_kpa": sn},
                             {"shear_strain": c.columns["shear_strain"][-1:],
                              "shear_stress_kpa": c.columns["shear_stress_kpa"][-1:]}))
        files.append(p.name)
    from yade_lab.cards import dump_card
    dump_card(rock.with_values(friction=0.5, rolling_resistance=0.0), tmp_path / "start.yaml")
    raw = {"experiment": "rockfill-shear", "material": "start.yaml", "measured": files, "quick": True, "seed": 1,
           "parameters": {"stiffness": {"bounds": [5e4, 1e6], "scale": "log"}, "friction": [0.05, 1.0]},
           "diagnosis": diagnosis}
    (tmp_path / "case.yaml").write_text(yaml.safe_dump(raw))
    return str(tmp_path / "case.yaml")


def test_recalibration_minimising_the_gap(tmp_path):
    """recalibration_objective 'gap': the recalibration with the effect minimises the raw gap (its J is the
    raw gap of its answer at the main packing), and still names and recovers the hidden rolling resistance."""
    path = _sparse_case(tmp_path, {"budget_existing": 12, "budget_effect": 14, "recalibration_objective": "gap"})
    res = diagnose(path, str(tmp_path / "out"), log=lambda *_: None, model_factory=AnalyticModel)
    doc = res["json"]
    assert doc["missing_effect"] == "rolling_resistance", doc["candidates"]
    st = res["stages"]["calibrate_rolling_resistance"]
    assert st["objective_kind"] == "gap"
    with open(tmp_path / "out" / "3-calibrate-with-rolling_resistance" / "calibration.json") as fh:
        cal = json.load(fh)
    assert "raw gap" in cal["objective"]["definition"]
    assert {f["name"].split(":")[0] for f in cal["features_after"]} == {"large_strain", "stress_dependence"}
    assert doc["gap_after"] <= 0.3 * doc["gap_before"]
    assert doc["added_parameters"]["rolling_resistance"] == pytest.approx(0.25, abs=0.05)
    # the first stage (existing parameters) keeps the case's own objective (points and Mohr-Coulomb features)
    with open(tmp_path / "out" / "1-calibrate-existing" / "calibration.json") as fh:
        cal1 = json.load(fh)
    assert "points" in {f["name"] for f in cal1["features_after"]}
    assert "raw gap" not in cal1["objective"]["definition"]


def test_workflow_sparse_end_strengths_name_rolling_resistance(tmp_path):
    """Table 4 style: one strength at 5 % per normal stress, beyond what friction <= 1 can give."""
    _sparse_case(tmp_path, {"budget_existing": 12, "budget_effect": 14})
    res = diagnose(str(tmp_path / "case.yaml"), str(tmp_path / "out"), log=lambda *_: None, model_factory=AnalyticModel)
    doc = res["json"]
    assert {r["region"] for r in doc["disagreement"]} == {"large_strain", "stress_dependence"}
    assert doc["calibrated_existing"]["friction"] > 0.9          # friction runs to its bound ...
    assert doc["missing_effect"] == "rolling_resistance", doc["candidates"]   # ... and is not enough
    assert "particle_shape" not in [c["effect"] for c in doc["candidates"]]  # no clumps in direct shear
    assert doc["gap_after"] <= 0.3 * doc["gap_before"]
    assert doc["added_parameters"]["rolling_resistance"] == pytest.approx(0.25, abs=0.05)


def test_cli_has_diagnose():
    with pytest.raises(SystemExit):
        cli_main(["diagnose", "--help"])
