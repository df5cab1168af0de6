"""Calibration through YADE on a tiny specimen: recover a known bond strength, resume without recomputing.

The "measured" curve is simulated by the lab itself (drained triaxial, 200 spheres, 5 % axial
strain, Table 1 card) with a bond strength of 2.5e5 Pa; the calibration starts at 8e4 Pa and must
come back within RECOVERY_TOLERANCE. Then the same calibration with a larger budget in the same
store simulates only the new points, and an identical repeat simulates nothing.

Why the bond strength: bonds form after consolidation, so the specimen (same seed) is the same at
every bond strength and the response is a smooth function of it. The friction coefficient is also
used while the specimen is prepared, so each friction gives another packing, and at 200 spheres the
strength is not even monotonic in it (a sweep 0.2-0.4 changes the end strength by up to +-40 %).
"""
import json
import os

import pytest
import yaml

from yade_lab.calibration.calibrate import calibrate
from yade_lab.calibration.case import load_case
from yade_lab.lab import build_specs
from yade_lab.measured import write_curve
from yade_lab.results import read_run
from yade_lab.runner import run_batch
from yade_lab.experiments import get_experiment

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytestmark = pytest.mark.yade

KNOWN = 2.5e5               # Pa, bond strength of the "measured" run
RECOVERY_TOLERANCE = 0.10   # relative: within 10 % of 2.5e5 Pa
SETS = {"n_particles": 200, "axial_strain_max": 0.05, "records": 25}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("calib")
    raw = yaml.safe_load(open(os.path.join(ROOT, "materials", "clay-seed000-table1.yaml")))
    raw.update(bond_strength=KNOWN)
    (tmp / "truth.yaml").write_text(yaml.safe_dump(raw))
    raw.update(bond_strength=8.0e4)
    (tmp / "start.yaml").write_text(yaml.safe_dump(raw))
    sets = dict(SETS, confining_kpa=100.0, preconsolidation_kpa=100.0, drainage="drained")
    spec = build_specs("clay-triaxial", str(tmp / "truth.yaml"), sets=sets, seed=1, series=[{}])[0]
    rec = run_batch([spec], str(tmp / "truth"), jobs=1, cache_dir=str(tmp / "cache"), log=None)[0]
    assert rec["status"] == "completed", rec
    curve = get_experiment("clay-triaxial").to_curve(read_run(rec["path"]))
    write_curve(tmp / "measured.csv", curve)

    def case(budget, seeds):
        c = {"experiment": "clay-triaxial", "material": "start.yaml", "measured": ["measured.csv"], "seed": 1,
             "parameters": {"bond_strength": {"bounds": [5.0e4, 6.0e5], "scale": "log"}}, "budget": budget, "seeds": seeds, "sets": dict(SETS),
             "store": "store", "initial_points": 3}
        p = tmp / f"case-{budget}-{len(seeds)}.yaml"
        p.write_text(yaml.safe_dump(c))
        return load_case(p)
    return tmp, case


def test_recovers_known_bond_strength_and_resumes(setup):
    tmp, case = setup
    log = []
    first = calibrate(case(5, []), str(tmp / "out5"), log=log.append)
    ev = first["evaluations"]
    assert ev["points"] == 5 and ev["points_simulated"] == 5 and ev["points_reused"] == 0
    # "interrupted" after 5 points: the same calibration with budget 10 spends only the new points
    full = calibrate(case(10, [2]), str(tmp / "out10"), log=log.append)
    ev = full["evaluations"]
    assert ev["points_reused"] == 5
    assert ev["points_simulated"] == ev["points"] - 5 + 1  # the new optimiser points + one noise seed
    got = full["parameters"]["bond_strength"]
    assert abs(got["calibrated"] / KNOWN - 1) <= RECOVERY_TOLERANCE, got
    assert got["std"] is not None and got["std"] < KNOWN
    assert full["objective"]["after"] < 0.5 * full["objective"]["before"]
    assert len(full["noise"]["objective"]) == 2
    # an identical repeat reuses every point
    again = calibrate(case(10, [2]), str(tmp / "again"), log=log.append)
    assert again["evaluations"]["points_simulated"] == 0 and again["evaluations"]["runs_simulated"] == 0
    assert again["parameters"]["bond_strength"]["calibrated"] == got["calibrated"]
    saved = json.loads((tmp / "out10" / "calibration.json").read_text())
    assert saved["parameters"]["bond_strength"]["calibrated"] == got["calibrated"]
    assert os.path.exists(tmp / "out10" / "material-calibrated.yaml")
    assert any(line.startswith("[calibrate] batch") for line in log)
