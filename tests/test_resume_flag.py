"""`--resume` / `--no-resume` of `yade-lab run` and `batch` (no YADE: the checkpoint directory is faked)."""
import json
import os

import pytest

from yade_lab.errors import LabInputError
from yade_lab.lab import build_specs
from yade_lab.runner import apply_resume_mode, resume_state


def _specs():
    return build_specs("rockfill-shear", quick=True)


def test_resume_refuses_an_out_dir_without_earlier_runs(tmp_path):
    with pytest.raises(LabInputError, match="no earlier run"):
        apply_resume_mode(_specs(), str(tmp_path / "typo"), "resume", log=None)
    assert apply_resume_mode(_specs(), str(tmp_path / "typo"), "auto", log=None) == {s.run_id: None for s in _specs()}


def test_resume_sees_a_checkpoint_and_no_resume_discards_it(tmp_path):
    specs = _specs()
    ck = tmp_path / ".checkpoints" / specs[1].run_id
    ck.mkdir(parents=True)
    (ck / "checkpoint.json").write_text(json.dumps({"key": "x", "stage": "shear 0.0250", "scene": "s.yade"}))
    lines = []
    before = apply_resume_mode(specs, str(tmp_path), "resume", log=lines.append)
    assert before[specs[1].run_id] == "checkpoint shear 0.0250" and before[specs[0].run_id] is None
    assert any("checkpoint shear 0.0250" in ln for ln in lines) and ck.exists()
    apply_resume_mode(specs, str(tmp_path), "auto", log=None)
    assert ck.exists()  # the default keeps checkpoints: a killed run continues
    apply_resume_mode(specs, str(tmp_path), "fresh", log=None)
    assert not ck.exists()
    assert resume_state(str(tmp_path), specs)[specs[1].run_id] is None


def test_cli_flags_parse_and_are_exclusive(tmp_path, capsys):
    from yade_lab import cli
    with pytest.raises(SystemExit):
        cli.main(["run", "rockfill-shear", "--out", str(tmp_path), "--resume", "--no-resume"])
    # --resume on an empty OUT: input error before any simulation (exit 2)
    assert cli.main(["run", "rockfill-shear", "--quick", "--out", str(tmp_path / "none"), "--resume"]) == 2
    assert "--resume" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "none" / "summary.json")
