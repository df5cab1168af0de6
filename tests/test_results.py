import h5py
import numpy as np
import pytest

from yade_lab.errors import LabInputError
from yade_lab.results import RunResult, read_run, write_run
from yade_lab.spec import Param, RunSpec, validate_params


def spec():
    return RunSpec(experiment="clay-triaxial", material={"stiffness": 1.0}, params={"a": 1.0, "b": (1.0, 2.0)},
                   seed=3)


def test_round_trip(tmp_path):
    res = RunResult(spec=spec(), series={"q": np.arange(5.0), "p": np.ones(5)}, units={"q": "Pa"},
                    summary={"x": 1.5}, checks={"servo": {"ok": True}}, provenance={"yade_version": "2023.02a"})
    path = write_run(tmp_path / "r.h5", res)
    back = read_run(path)
    assert back.spec == res.spec and back.run_id == res.run_id
    assert np.array_equal(back["q"], res["q"]) and back.summary == {"x": 1.5}
    assert back.provenance["yade_version"] == "2023.02a"


def test_run_id_is_content_hash():
    a, b = spec(), spec()
    assert a.run_id == b.run_id
    c = RunSpec(experiment="clay-triaxial", material={"stiffness": 1.0}, params={"a": 1.0, "b": (1.0, 2.0)}, seed=4)
    assert c.run_id != a.run_id


def test_truncated_file_is_a_clear_error(tmp_path):
    res = RunResult(spec=spec(), series={"q": np.arange(1000.0)})
    path = write_run(tmp_path / "r.h5", res)
    data = open(path, "rb").read()
    with open(path, "wb") as fh:
        fh.write(data[: len(data) // 2])
    with pytest.raises(LabInputError, match="truncated or foreign"):
        read_run(path)


def test_foreign_hdf5_and_unfinished_runs(tmp_path):
    with h5py.File(tmp_path / "f.h5", "w") as h5:
        h5["x"] = [1, 2]
    with pytest.raises(LabInputError, match="not a yade-lab run"):
        read_run(tmp_path / "f.h5")
    path = write_run(tmp_path / "r.h5", RunResult(spec=spec(), status="failed"))
    with pytest.raises(LabInputError, match="not completed"):
        read_run(path)
    assert read_run(path, require_completed=False).status == "failed"


def test_failed_write_leaves_nothing(tmp_path):
    bad = RunResult(spec=spec(), series={"q": np.arange(3.0), "p": np.arange(4.0)})
    with pytest.raises(ValueError):
        write_run(tmp_path / "r.h5", bad)
    assert list(tmp_path.iterdir()) == []


def test_param_validation_names_key():
    schema = {"n": Param(10, "-", "count", minimum=1, kind="int"), "mode": Param("a", "-", "m", kind="str",
                                                                                  choices=("a", "b"))}
    assert validate_params(schema, {}) == {"n": 10, "mode": "a"}
    for given, key in (({"n": 0}, "n"), ({"n": 2.5}, "n"), ({"mode": "c"}, "mode"), ({"zz": 1}, "zz"),
                       ({"n": "x"}, "n")):
        with pytest.raises(LabInputError) as err:
            validate_params(schema, given, source="table.txt")
        assert err.value.key == key and err.value.file == "table.txt"
