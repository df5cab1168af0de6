"""Proof on hidden effects: the lab generates "measured" data with an effect switched on, the
workflow gets a card without it and must name it (or null for the control).

Fast versions on tiny specimens and small budgets (docs/diagnosis.md, "Budget"); the full-size
demonstration is ``make discrepancy-demo``. Data are generated at packing seed 11, which the
diagnosis never uses (it simulates at seeds 1, 2, 3), so the data carry their own DEM noise.
"""
import os

import pytest

from yade_lab.cards import load_card
from yade_lab.diagnosis import hidden
from yade_lab.diagnosis.workflow import diagnose

# Minutes of YADE each, so opt in with YADE_LAB_DIAGNOSIS_PROOF=1 (make diagnosis-proof). Measured on
# 2026-12-15 (session 5, one core each): bonds pass (559 s), control passes (538 s; session 8 with the gap
# beyond noise: 369 s); the rolling proof passes with recalibration_replicates 3 (session 8, 2 jobs: 712 s).
pytestmark = pytest.mark.skipif(not os.environ.get("YADE_LAB_DIAGNOSIS_PROOF"),
                                reason="hidden-effect proof: set YADE_LAB_DIAGNOSIS_PROOF=1 (minutes of YADE)")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLAY = load_card(os.path.join(ROOT, "materials", "clay-seed000-table1.yaml"))
ROCKFILL = load_card(os.path.join(ROOT, "materials", "rockfill-seed000-table3.yaml"))

TRIAXIAL_SETS = {"n_particles": 250, "axial_strain_max": 0.06, "records": 30, "timestep_safety": 0.2}
TRIAXIAL_CONDITIONS = [{"drainage": "drained", "confining_kpa": c, "preconsolidation_kpa": 400.0}
                       for c in (100.0, 200.0, 400.0)]
#: the rolling proof: the experiment's quick box (0.5, 1,040 spheres), data the mean of DATA_SPECIMENS
#: specimens (at 360 spheres and one data specimen every region was within the packing noise, session 2)
ROLLING_SETS = {"box_scale": 0.5, "n_particles": 1040, "records": 30}
SHEAR_CONDITIONS = [{"normal_stress_kpa": s} for s in (50.0, 75.0, 100.0)]
DATA_SEED = 11
#: the recovered bond strength must lie within this factor of the hidden one (the bond stiffness is
#: held at its documented default, not the hidden value, so sigma_c compensates)
BOND_FACTOR = 1.6
#: hidden bond strength (Pa), the paper's Table 1 value. Measured (session 2, make diagnosis-proof
#: ONLY=bonds): bond_cohesion named, bond strength recovered as 1.079e5 Pa, but gap 0.402 -> 0.280 (70 %,
#: not the 30 % asked) against a noise gap of 0.267 at 250 spheres; at 3e5 Pa the noise gap grew to 0.508
#: and nothing was named. The proof needs larger specimens or replicated data (open, issue 8).
HIDDEN_BOND = 1.1e5
#: the named-effect proofs: "measured" curves are the mean of this many specimens (seeds 11, 1011,
#: 2011), as a laboratory repeats a test, on specimens twice the control's size. Measured 2026-12-15
#: (session 5, after the recalibration started at the probes' linear prediction): passes, gap 0.409 ->
#: 0.0898, bond strength 1.128e5 Pa, 519 s of diagnosis on one core (docs/diagnosis.md)
DATA_SPECIMENS = 3
BOND_SETS = dict(TRIAXIAL_SETS, n_particles=500)
#: the recovered rolling-resistance coefficient must lie within this of the hidden one
ROLLING_TOL = 0.12


def _case(tmp_path, experiment, truth, start, conditions, sets, diagnosis, parameters=None, specimens=1):
    data = hidden.generate(experiment, truth, conditions, str(tmp_path / "measured"), DATA_SEED, quick=True,
                           sets=sets, store=str(tmp_path / "hidden-runs"), specimens=specimens, log=None)
    return hidden.write_case(str(tmp_path / "case.yaml"), experiment, start, data, quick=True, seed=1, sets=sets,
                             seeds=[2, 3], parameters=parameters, diagnosis=diagnosis)


def _diagnose(tmp_path, case):
    res = diagnose(case, str(tmp_path / "out"), log=print)
    doc = res["json"]
    print({k: doc[k] for k in ("missing_effect", "gap_before", "gap_after", "added_parameters")},
          [(c["effect"], c["score"], c["gap_after"]) for c in doc["candidates"]], doc["simulations"], doc["wall_time_s"])
    return doc


@pytest.mark.yade
def test_hidden_bonds_in_triaxial_series_are_named(tmp_path):
    truth = CLAY.with_values(friction=0.15, bond_strength=HIDDEN_BOND, bond_stiffness=1.0e9)
    start = CLAY.with_values(friction=0.3, bond_strength=0.0, bond_stiffness=0.0)
    case = _case(tmp_path, "clay-triaxial", truth, start, TRIAXIAL_CONDITIONS, BOND_SETS,
                 {"budget_existing": 6, "budget_effect": 8, "effects": ["rolling_resistance", "bond_cohesion"]},
                 parameters={"friction": [0.05, 1.0]}, specimens=DATA_SPECIMENS)
    doc = _diagnose(tmp_path, case)
    assert doc["missing_effect"] == "bond_cohesion"
    assert doc["gap_after"] <= 0.3 * doc["gap_before"]
    got = doc["added_parameters"]["bond_strength"]
    assert 1 / BOND_FACTOR <= got / HIDDEN_BOND <= BOND_FACTOR
    assert load_card(doc["material_out"])["bond_strength"] == got


@pytest.mark.yade
def test_control_differing_in_existing_parameters_is_null(tmp_path):
    truth = CLAY.with_values(friction=0.3, bond_strength=0.0, bond_stiffness=0.0)
    start = CLAY.with_values(friction=0.15, bond_strength=0.0, bond_stiffness=0.0)
    case = _case(tmp_path, "clay-triaxial", truth, start, TRIAXIAL_CONDITIONS, TRIAXIAL_SETS,
                 {"budget_existing": 6, "rank_within_noise": False}, parameters={"friction": [0.05, 1.0]})
    doc = _diagnose(tmp_path, case)
    assert doc["missing_effect"] is None
    assert doc["gap_after"] == doc["gap_before"]
    assert doc["added_parameters"] == {}


@pytest.mark.yade
def test_hidden_rolling_resistance_in_direct_shear_series_is_named(tmp_path):
    # friction at the paper's value 1 (the calibration's upper bound) and rolling resistance 0.3: no
    # friction within bounds reaches these strengths (the paper's rockfill finding)
    truth = ROCKFILL.with_values(friction=1.0, rolling_resistance=0.3)
    start = ROCKFILL.with_values(friction=0.5, rolling_resistance=0.0)
    # 3 packings per recalibration point, the answer chosen by the gap beyond noise over them (session 8,
    # measured on this case's stored points: named, gap 0.115 -> 0.0095, mu_r 0.260, friction 1)
    case = _case(tmp_path, "rockfill-shear", truth, start, SHEAR_CONDITIONS, ROLLING_SETS,
                 {"budget_existing": 6, "budget_effect": 8, "recalibration_replicates": 3},
                 parameters={"friction": [0.05, 1.0]}, specimens=DATA_SPECIMENS)
    doc = _diagnose(tmp_path, case)
    assert doc["missing_effect"] == "rolling_resistance"
    assert doc["gap_after"] <= 0.3 * doc["gap_before"]
    assert abs(doc["added_parameters"]["rolling_resistance"] - 0.3) <= ROLLING_TOL
