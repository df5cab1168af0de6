"""Runs that fail loudly, resume after a kill, and never leave corrupt results (tiny specimens)."""
import os
import subprocess
import sys

import numpy as np
import pytest

from yade_lab.errors import LabInputError, RunFailed
from yade_lab.lab import build_specs
from yade_lab.results import read_run
from yade_lab.runner import run_batch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytestmark = pytest.mark.yade
TINY = {"n_particles": 150, "confining_kpa": 200.0, "records": 30, "axial_strain_max": 0.08, "checkpoint_every": 0.2}

SCRIPT = r"""
import sys, numpy as np
sys.path.insert(0, {root!r})
from yade_lab.lab import build_specs
from yade_lab.cards import validate_card
from yade_lab.engine.triaxial import run_triaxial
d, mode = sys.argv[1], sys.argv[2]
spec = build_specs("clay-triaxial", sets={tiny!r}, seed=5, series=[{{}}])[0]
card = validate_card(spec.material)
if mode == "full":
    r = run_triaxial(card, spec.params, 5, cache_dir=d + "/c", checkpoint_dir=d + "/ck-full")
    np.save(d + "/full.npy", r["series"]["q"])
elif mode == "kill":
    run_triaxial(card, spec.params, 5, cache_dir=d + "/c", checkpoint_dir=d + "/ck", stop_after=3)
else:
    r = run_triaxial(card, spec.params, 5, cache_dir=d + "/c", checkpoint_dir=d + "/ck")
    np.save(d + "/resumed.npy", r["series"]["q"])
    print("RESUMED", r["info"]["resumed_from_checkpoint"])
"""


def _run(tmp_path, mode):
    script = tmp_path / "drive.py"
    script.write_text(SCRIPT.format(root=ROOT, tiny=TINY))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, str(script), str(tmp_path), mode], capture_output=True, text=True,
                          env=env, timeout=600)


def test_killed_run_resumes_bitwise(tmp_path):
    assert _run(tmp_path, "full").returncode == 0
    killed = _run(tmp_path, "kill")
    assert killed.returncode != 0 and "stop_after" in killed.stderr  # stands for a kill during shear
    assert (tmp_path / "ck" / "checkpoint.json").exists()
    resumed = _run(tmp_path, "resume")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "RESUMED 1" in resumed.stdout
    full, again = np.load(tmp_path / "full.npy"), np.load(tmp_path / "resumed.npy")
    assert np.array_equal(full, again)  # one thread: bitwise the same curve
    assert not (tmp_path / "ck").exists()  # checkpoints removed once the run completed


def test_oversize_time_step_is_refused_before_running(tmp_path):
    from yade_lab.runner import run_spec
    spec = build_specs("clay-triaxial", sets=dict(TINY, timestep_safety=5.0), seed=5, series=[{}])[0]
    with pytest.raises(RunFailed) as err:
        run_spec(spec, str(tmp_path), cache_dir=str(tmp_path / "c"))
    assert err.value.cause == "timestep_beyond_stable" and "timestep_safety" in str(err.value)
    res = read_run(next(tmp_path.glob("*.h5")), require_completed=False)
    assert res.status == "failed" and res.provenance["failure_cause"] == "timestep_beyond_stable"
    with pytest.raises(LabInputError, match="not completed"):
        read_run(next(tmp_path.glob("*.h5")))


def test_forced_oversize_time_step_blows_up_with_named_cause(tmp_path):
    from yade_lab.runner import run_spec
    spec = build_specs("clay-triaxial", sets=dict(TINY, timestep_safety=5.0, allow_unstable_timestep=True), seed=5,
                       series=[{}])[0]
    with pytest.raises(RunFailed) as err:
        run_spec(spec, str(tmp_path), cache_dir=str(tmp_path / "c"))
    assert err.value.cause == "numerical_instability"


def test_batch_isolates_a_failure_and_reruns_only_it(tmp_path):
    good = build_specs("clay-triaxial", sets=TINY, seed=5, series=[{}])[0]
    starved = build_specs("clay-triaxial", sets=dict(TINY, servo_step_budget=100, confining_kpa=100.0), seed=5,
                          series=[{}])[0]
    recs = run_batch([good, starved], str(tmp_path), jobs=2, cache_dir=str(tmp_path / "c"), log=None)
    by = {r["run_id"]: r for r in recs}
    assert by[good.run_id]["status"] == "completed"
    assert by[starved.run_id]["status"] == "failed" and "servo_not_converged" in by[starved.run_id]["cause"]
    again = run_batch([good, starved], str(tmp_path), jobs=2, cache_dir=str(tmp_path / "c"), log=None)
    by = {r["run_id"]: r for r in again}
    assert by[good.run_id].get("reused") is True      # not run twice
    assert by[starved.run_id]["status"] == "failed"   # only the failed one ran again
