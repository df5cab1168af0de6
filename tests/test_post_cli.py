"""cli.main on small generated contract CSV files in tmp_path."""
import json
import os
import sys
import types

import numpy as np
import pytest

import yade_lab
from yade_lab.errors import LabInputError
from yade_lab.measured import Curve, write_curve
from yade_lab.post import synthetic
from yade_lab.post.cli import main, run


@pytest.fixture
def series_files(tmp_path):
    rng = np.random.default_rng(20)
    files = []
    for s3 in (100.0, 200.0, 400.0):
        files.append(write_curve(tmp_path / f"tx_{s3:.0f}.csv",
                                 synthetic.drained_triaxial(s3, phi_cs_deg=30.0, phi_peak_deg=36.0, n=300, rng=rng)))
    for sn in (50.0, 75.0, 100.0):
        files.append(write_curve(tmp_path / f"ds_{sn:.0f}.csv",
                                 synthetic.direct_shear(sn, c_kpa=10.0, phi_deg=35.0, n=200, rng=rng)))
    for b in (0.0, 0.25, 0.5, 0.75, 1.0):
        files.append(write_curve(tmp_path / f"tt_{b}.csv",
                                 synthetic.true_triaxial(b, phi_compression_deg=40.0, n=200, rng=rng)))
    files.append(write_curve(tmp_path / "tt_low_p.csv",
                             synthetic.true_triaxial(0.0, mean_kpa=1200.0, phi_compression_deg=40.0, n=200, rng=rng)))
    return files


def test_main_writes_json_and_plots(tmp_path, series_files):
    out = tmp_path / "out"
    result = main(series_files, str(out))
    on_disk = json.loads((out / "post.json").read_text())
    assert on_disk == result
    assert len(result["files"]) == len(series_files)

    tx = result["series"]["triaxial"]
    assert tx["critical_state"]["phi_deg"] == pytest.approx(30.0, abs=0.5)
    assert tx["peak"]["phi_deg"] == pytest.approx(36.0, abs=1.0)
    assert tx["peak"]["n"] == 3 and tx["tests_without_peak"] == [] and tx["tests_end_state_not_steady"] == []

    ds = result["series"]["direct_shear"]
    env = ds["end"]["envelope"]
    assert env["phi_deg"] == pytest.approx(35.0, abs=1.5)
    assert env["c_kpa"] == pytest.approx(10.0, abs=2.0)
    assert "at_5pct" in ds and ds["peak"]["envelope"]["phi_deg"] > env["phi_deg"]

    tt = result["series"]["true_triaxial"]
    crit = tt["criteria"]["criteria"]
    assert set(crit) == {"drucker_prager", "mohr_coulomb", "matsuoka_nakai", "lade_duncan", "lade"}
    assert crit["lade_duncan"]["rmse_phi_deg"] < 0.5  # the data were generated from Lade-Duncan
    assert crit["mohr_coulomb"]["rmse_phi_deg"] > 3.0
    assert tt["principal_strains"]["fit"]["A2"] == pytest.approx(-3.05, abs=0.05)
    assert 0.2 < tt["principal_strains"]["b_ps"] < 0.5
    assert tt["stress_dilatancy_vs_lode"]["M"] == pytest.approx([1.2] * 6, abs=0.05)

    for name in ("triaxial_q_p.png", "direct_shear_mohr_coulomb.png", "true_triaxial_phi_b.png",
                 "true_triaxial_pi_plane.png", "true_triaxial_meridian.png", "true_triaxial_principal_strains.png"):
        assert name in result["plots"]
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [f for f in os.listdir(out) if f.endswith(".part")]


def test_main_on_sparse_undrained_data(tmp_path):
    meta = {"drainage": "undrained", "confining_stress_kpa": 100.0}
    f1 = write_curve(tmp_path / "u1.csv", Curve("triaxial", meta, {"axial_strain": np.array([0.15]),
                                                                   "q_kpa": np.array([40.0])}))
    f2 = write_curve(tmp_path / "u2.csv", Curve("triaxial", meta, {"axial_strain": np.array([0.0, 0.1, 0.15]),
                                                                   "q_kpa": np.array([0.0, 50.0, 49.0]),
                                                                   "p_kpa": np.array([100.0, 70.0, 68.0])}))
    result = main([f1, f2], str(tmp_path / "out"))
    assert any("undrained test without p_kpa" in n for n in result["notes"])
    cs = result["series"]["triaxial"]["critical_state"]
    assert cs["n"] == 1 and cs["phi_se_deg"] is None  # one point: no scatter, documented as null


def test_main_rejects_bad_csv_with_a_clear_error(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("# drainage: sometimes\n# confining_stress_kpa: 100\naxial_strain,q_kpa\n0,0\n")
    with pytest.raises(LabInputError) as err:
        main([str(bad)], str(tmp_path / "out"))
    assert err.value.key == "drainage"
    with pytest.raises(LabInputError):
        main([], str(tmp_path / "out"))
    assert run([str(bad), "--out", str(tmp_path / "out2")]) == 2


def test_hdf5_file_without_curves_is_skipped_with_a_message(tmp_path, monkeypatch, series_files):
    fake = types.ModuleType("yade_lab.results")
    fake.read_run = lambda path: types.SimpleNamespace(series={}, spec=None)
    monkeypatch.setitem(sys.modules, "yade_lab.results", fake)
    monkeypatch.setattr(yade_lab, "results", fake, raising=False)
    h5 = tmp_path / "run.h5"
    h5.write_bytes(b"\x89HDF\r\n\x1a\n")
    result = main([str(h5), series_files[0]], str(tmp_path / "out"))
    assert len(result["skipped"]) == 1 and "run.h5" in result["skipped"][0]
    assert len(result["files"]) == 1


def test_hdf5_file_with_curves_is_post_processed(tmp_path, monkeypatch):
    curve = synthetic.drained_triaxial(100.0, n=100)
    fake = types.ModuleType("yade_lab.results")
    fake.read_run = lambda path: types.SimpleNamespace(curves=[curve])
    monkeypatch.setitem(sys.modules, "yade_lab.results", fake)
    monkeypatch.setattr(yade_lab, "results", fake, raising=False)
    h5 = tmp_path / "run.h5"
    h5.write_bytes(b"")
    result = main([str(h5)], str(tmp_path / "out"))
    assert list(result["files"]) == [str(h5)]
    assert result["series"]["triaxial"]["critical_state"]["phi_deg"] == pytest.approx(30.0, abs=0.5)
