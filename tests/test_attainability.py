"""The envelope-shape floor of a calibration against sparse strengths (calibration/attainability.py), no YADE."""
import json
import math

import numpy as np
import pytest
import yaml

from yade_lab.calibration import attainability as att
from yade_lab.calibration import objective as obj
from yade_lab.calibration.calibrate import calibrate
from yade_lab.calibration.case import load_case
from yade_lab.measured import Curve, write_curve

STRESS = [50.0, 75.0, 100.0]
TABLE4 = [61.0, 70.2, 87.6]   # seed 000 Table 4, kPa at 5 % shear strain


def test_straight_line_floor_of_three_points_is_the_chebyshev_value():
    # errors -h, +h, -h at 50, 75, 100 kPa: the chord's midpoint c gives h = (c - m75) / (c + m75)
    c = (TABLE4[0] + TABLE4[2]) / 2
    r = att.minimax_line_error(STRESS, TABLE4)
    assert r["max_relative_error"] == pytest.approx((c - TABLE4[1]) / (c + TABLE4[1]), rel=1e-6)
    rel = (np.array(r["values"]) - TABLE4) / TABLE4
    assert np.allclose(np.abs(rel), r["max_relative_error"], rtol=1e-6)
    assert att.minimax_line_error(STRESS, [30.0 + 0.5 * s for s in STRESS])["max_relative_error"] == pytest.approx(0, abs=1e-9)


def test_the_models_own_shape_fits_exactly_and_a_bend_costs():
    delta = np.array([-0.01, 0.02, -0.01])
    m = (20.0 + 0.6 * np.array(STRESS)) * (1 + delta)
    assert att.minimax_line_error(STRESS, m, delta)["max_relative_error"] == pytest.approx(0, abs=1e-9)
    # a concave model against convex data misses by more than a straight line does
    concave = att.line_shape(STRESS, [57.1, 74.9, 87.8])
    assert concave[1] > 0 > att.line_shape(STRESS, TABLE4)[1]
    assert (att.minimax_line_error(STRESS, TABLE4, concave)["max_relative_error"]
            > att.minimax_line_error(STRESS, TABLE4)["max_relative_error"])
    with pytest.raises(ValueError):
        att.line_shape([50, 50, 100], [1, 2, 3])


def _series(rng, k, bend, noise, units=None):
    """k simulated series: random level and slope, times (1 + shape) with the middle bent by ``bend``."""
    rows = []
    for i in range(k):
        b = bend if units is None else bend * units[i, 0]
        shape = np.array([-b / 2, b, -b / 2])
        line = rng.uniform(10, 40) + rng.uniform(0.4, 0.8) * np.array(STRESS)
        rows.append(line * (1 + shape) * (1 + noise * rng.standard_normal(3)))
    return np.array(rows)


def test_envelope_attainability_recovers_the_shape_and_judges_a_target():
    rng = np.random.default_rng(3)
    U = rng.uniform(0, 1, (40, 3))
    S = _series(rng, 40, 0.03, 0.003)
    r = att.envelope_attainability(STRESS, TABLE4, S, units=U, target=0.03)
    assert r["series"] == 40
    assert r["model_shape_mean"][1] == pytest.approx(0.03, abs=0.003)   # (-1/2, 1, -1/2) is orthogonal to a line
    assert r["floor"] == pytest.approx(att.minimax_line_error(STRESS, TABLE4, r["model_shape_mean"])
                                       ["max_relative_error"])
    lo, hi = r["floor_interval_95"]
    assert lo < r["floor"] < hi and r["floor"] > r["straight_line_floor"]
    assert r["target_attainable"] is False and not r["shape_sensitivity"]["depends_on_parameters"]
    # a shape that follows the first parameter is flagged
    dep = att.envelope_attainability(STRESS, TABLE4, _series(rng, 40, 0.06, 0.003, units=U), units=U)
    assert dep["shape_sensitivity"]["depends_on_parameters"]
    assert dep["shape_sensitivity"]["per_unit_range"][0] > 0.03
    # four cards cannot be regressed on three parameters: no sensitivity claimed
    few = att.envelope_attainability(STRESS, TABLE4, S[:12], units=np.repeat(U[:4], 3, axis=0))
    assert "shape_sensitivity" not in few
    with pytest.raises(ValueError):
        att.envelope_attainability(STRESS, TABLE4, S[:1])


def _point_curve(stress, value):
    return Curve("direct_shear", {"normal_stress_kpa": stress}, {"shear_strain": np.array([0.05]),
                                                                  "shear_stress_kpa": np.array([value])})


def test_point_groups_from_evaluations_skip_failed_series():
    measured = [_point_curve(s, v) for s, v in zip(STRESS, TABLE4)]
    evs = []
    for k, scale in enumerate((1.0, 0.9, None)):
        feats = []
        for c in measured:
            sim = None if scale is None else float(c.metadata["normal_stress_kpa"]) * 0.7 * scale + 20
            feats += obj.curve_features(c, None if sim is None else Curve(
                "direct_shear", {"normal_stress_kpa": c.metadata["normal_stress_kpa"]},
                {"shear_strain": np.array([0.0, 0.1]), "shear_stress_kpa": np.array([0.0, 2 * sim])}))
        evs.append(obj.Evaluation(feats))
    groups = att.point_groups(measured, evs)
    assert len(groups) == 1
    x, st, meas, rows, idx = groups[0]
    assert x == 0.05 and st == STRESS and meas == TABLE4 and idx == [0, 1]
    assert rows[0] == pytest.approx([55.0, 72.5, 90.0])
    res = att.attainability_of(measured, evs)
    assert res[0]["strain"] == 0.05 and res[0]["model_shape_mean"] == pytest.approx([0, 0, 0], abs=1e-12)
    assert res[0]["floor"] == pytest.approx(res[0]["straight_line_floor"])


class LineToyModel:
    """Direct shear whose strength at every strain is proportional to the normal stress (a straight envelope)."""

    def __init__(self, case):
        self.case, self.jobs = case, 1
        self.blocks = [(0, len(case.measured), 1.0)]

    def simulate_many(self, points, seeds=None):
        out = []
        for p in points:
            t = math.tan(math.atan(0.6 * p["friction"] + 0.2))
            out.append([Curve("direct_shear", {"normal_stress_kpa": m.metadata["normal_stress_kpa"]},
                              {"shear_strain": np.linspace(0, 0.06, 7),
                               "shear_stress_kpa": m.metadata["normal_stress_kpa"] * t * np.linspace(0, 1.2, 7)})
                        for m in self.case.measured])
        return out

    def counts(self):
        return {}


def test_calibrate_reports_the_floor_for_sparse_strengths(tmp_path):
    for s, v in zip(STRESS, TABLE4):
        write_curve(tmp_path / f"s{s:g}.csv", _point_curve(s, v))
    card = {"card": 1, "name": "toy", "contact_model": "linear", "stiffness": 3e5, "friction": 0.5,
            "rolling_resistance": 0.2, "diameter": 0.025, "density": 2650.0}
    (tmp_path / "card.yaml").write_text(yaml.safe_dump(card))
    raw = {"experiment": "rockfill-shear", "material": "card.yaml", "measured": [f"s{s:g}.csv" for s in STRESS],
           "parameters": {"friction": [0.05, 1.5]}, "budget": 8, "seed": 1, "seeds": [2],
           "weights": {"points": 1.0, "mc_phi": 0.0, "mc_c": 0.0},
           "refine": {"steps": 1, "replicates": 2}}
    (tmp_path / "case.yaml").write_text(yaml.safe_dump(raw))
    case = load_case(tmp_path / "case.yaml")
    lines = []
    s = calibrate(case, str(tmp_path / "out"), model=LineToyModel(case), refine_model=LineToyModel,
                  log=lines.append)
    ref = s["attainability"]["refinement"][0]
    assert ref["series"] == 2 * len(s["refine"]["history"])   # every refinement point at its two packings
    assert ref["floor"] == pytest.approx(0.02837, abs=1e-4)
    assert "attainability" not in s["refine"]
    g = json.loads((tmp_path / "out" / "calibration.json").read_text())["attainability"]["calibration"][0]
    assert g["floor"] == pytest.approx(s["attainability"]["calibration"][0]["floor"])   # written as returned
    assert g["series"] == 9                      # 8 points + 1 noise packing
    assert g["floor"] == pytest.approx(0.02837, abs=1e-4)   # the straight line's floor: the model cannot bend
    assert any("attainability (calibration specimens" in ln for ln in lines)
