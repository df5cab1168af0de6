"""Quick YADE runs of the clay triaxial test on tiny specimens (a few seconds each)."""
import json
import os
import subprocess
import time

import numpy as np
import pytest

from helpers import check_interleaved, listening_sockets
from yade_lab.lab import build_specs
from yade_lab.results import read_run

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
pytestmark = pytest.mark.yade


def run_one(tmp_path, sets, name):
    from yade_lab.runner import run_spec
    spec = build_specs("clay-triaxial", sets=sets, seed=7, series=[{}])[0]
    return run_spec(spec, str(tmp_path / name), cache_dir=str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def undrained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("undrained")
    return run_one(tmp, {"n_particles": 300, "confining_kpa": 200.0, "records": 40}, "u")


@pytest.fixture(scope="module")
def drained_unbonded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("drained")
    card = os.path.join(ROOT, "materials", "clay-seed000-table1.yaml")
    import yaml
    raw = yaml.safe_load(open(card))
    raw.update(bond_strength=0.0, bond_stiffness=0.0, damping=0.0)
    path = tmp / "card.yaml"
    path.write_text(yaml.safe_dump(raw))
    from yade_lab.runner import run_spec
    spec = build_specs("clay-triaxial", str(path), sets={"n_particles": 300, "confining_kpa": 100.0,
                                                         "drainage": "drained", "axial_strain_max": 0.08,
                                                         "records": 40}, seed=7, series=[{}])[0]
    return run_spec(spec, str(tmp / "d"), cache_dir=str(tmp / "cache"))


def test_servo_reaches_target(undrained):
    c = undrained.checks["servo"]
    assert c["ok"] and c["relative_error"] < 0.01
    assert np.allclose(c["stress_kpa"], 200.0, rtol=0.01)


def test_undrained_volume_constant(undrained):
    ev = undrained["volumetric_strain"]
    assert np.max(np.abs(ev)) < 1e-3
    assert undrained.checks["constant_volume"]["ok"]
    assert undrained["axial_strain"][-1] == pytest.approx(0.15, abs=0.005)


def test_wall_stress_matches_contact_stress(undrained):
    c = undrained.checks["wall_vs_contact_stress"]
    assert len(c["points"]) >= 3
    assert c["max_relative_difference"] < 0.05


def test_q_rises_then_levels_off(undrained):
    eps, q = undrained["axial_strain"], undrained["q"]
    assert q[0] == pytest.approx(0.0, abs=0.05 * q.max())
    early = q[(eps > 0.01) & (eps < 0.04)].mean()
    assert early > 0.3 * q.max()  # rises
    tail = q[eps > 0.10]
    assert np.std(tail) / np.mean(tail) < 0.25 and np.mean(tail) > 0.4 * q.max()  # levels off, no collapse


def test_bonds_form_and_break(undrained):
    assert undrained.provenance["bonds_formed"] > 100
    assert undrained["broken_bonds"][-1] > 0 and undrained["broken_bonds"][0] == 0


def test_quasi_static_recorded(undrained):
    qs = undrained.checks["quasi_static"]
    assert qs["median_inertial_number"] < 3e-3
    assert np.all(np.isfinite(undrained["unbalanced_force"]))


def test_energy_budget_closes_without_bonds(drained_unbonded):
    e = drained_unbonded.checks["energy_balance"]
    assert e["boundary_work_J"] > 0
    # boundary work = stored elastic + friction + damping + kinetic, within 5 %
    assert abs(e["relative_residual"]) < 0.05, e
    assert drained_unbonded.checks["confining_held"]["ok"]


def test_provenance_and_csv(undrained):
    prov = undrained.provenance
    assert prov["yade_version"] == "2023.02a" and prov["lab_version"] and prov["wall_time_s"] > 0
    from yade_lab.measured import read_curve
    csv = os.path.join(os.path.dirname(undrained.path), "undrained-ocr2-200kpa.csv")
    curve = read_curve(csv)
    assert curve.kind == "triaxial" and curve.metadata["ocr"] == 2.0
    assert np.allclose(curve.columns["q_kpa"], undrained["q"] / 1e3)


def test_same_seed_same_result_and_cached_specimen(tmp_path, undrained):
    again = run_one(tmp_path, {"n_particles": 300, "confining_kpa": 200.0, "records": 40}, "u2")
    assert again.run_id == undrained.run_id
    assert np.array_equal(again["q"], undrained["q"])  # one thread: bitwise


def test_series_batch_opens_no_socket(tmp_path):
    """The lab's own series command: parallel workers, summary.json, and no listening socket at any time."""
    out = tmp_path / "series"
    env = dict(os.environ, YADE_LAB_CACHE=str(tmp_path / "cache"))
    cmd = [os.path.join(ROOT, "bin", "yade-lab"), "run", "clay-triaxial", "--out", str(out), "--jobs", "2",
           "--set", "n_particles=150 records=20 axial_strain_max=0.05"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
    seen = set()
    while proc.poll() is None:
        seen |= listening_sockets(proc.pid)
        time.sleep(0.05)
    log = proc.stdout.read().decode()
    assert proc.returncode == 0, log
    assert not seen, f"listening sockets opened: {seen}"
    summary = json.load(open(out / "summary.json"))
    assert len(summary["runs"]) == 3 and not summary["failed"]
    assert {r["label"] for r in summary["runs"]} == {"undrained-ocr4-100kpa", "undrained-ocr2-200kpa",
                                                      "undrained-ocr1-400kpa"}
    assert "phi_cs_deg" in summary["series"] and "phi_peak_deg" in summary["series"]
    # every OCR sheared the same cached specimen
    dims = {tuple(read_run(out / r["file"]).provenance["preparation"]["dims_m"]) for r in summary["runs"]}
    assert len(dims) == 1


def test_bad_card_fails_before_simulation(tmp_path):
    card = tmp_path / "bad.yaml"
    card.write_text("stiffness: -1\nfriction: 0.1\ndiameter: 0.005\nbulk_density: 1900\n")
    r = subprocess.run([os.path.join(ROOT, "bin", "yade-lab"), "run", "clay-triaxial", "--out", str(tmp_path / "o"),
                        "--material", str(card), "--quick"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2
    assert str(card) in r.stderr and "stiffness" in r.stderr and "> 0" in r.stderr
    assert not (tmp_path / "o").exists()


def test_yade_batch_table_opens_no_socket(tmp_path):
    """YADE's own yade-batch on a lab table (bin/yade-lab-batch): jobs complete, no listening socket."""
    table = tmp_path / "t.table"
    table.write_text("description experiment confining_kpa n_particles records axial_strain_max !OMP_NUM_THREADS\n"
                     "a clay-triaxial 100 120 15 0.03 1\n"
                     "b clay-triaxial 400 = = = 1\n")
    out = tmp_path / "yb"
    env = dict(os.environ, YADE_LAB_OUT=str(out), YADE_LAB_CACHE=str(tmp_path / "cache"))
    proc = subprocess.Popen([os.path.join(ROOT, "bin", "yade-lab-batch"), "--job-threads=1", "-j", "2",
                             "--log", str(tmp_path / "job-@.log"), str(table),
                             os.path.join(ROOT, "scripts", "clay_triaxial.py")], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env=env, cwd=str(tmp_path))
    seen = set()
    while proc.poll() is None:
        seen |= listening_sockets(proc.pid)
        time.sleep(0.05)
    log = proc.stdout.read().decode()
    assert proc.returncode == 0, log
    assert log.count("(exit status 0)") == 2, log
    assert not seen, f"listening sockets opened: {seen}"
    assert len(list(out.glob("*.h5"))) == 2 and len(list(out.glob("*.csv"))) == 2


def test_post_reads_run_files(undrained, tmp_path):
    from yade_lab.post import cli as post_cli
    res = post_cli.main([undrained.path], str(tmp_path / "post"))
    assert (tmp_path / "post" / "post.json").exists()
    assert res["files"], res


def test_interleaved_lab_and_bare_throughput(tmp_path):
    """The clay bench's ratio: lab and bare segments alternate A B B A on the same cached prepared specimen, each bare
    segment runs exactly the lab segment's shear steps, and the ratio is mean lab over mean bare throughput."""
    from yade_lab.cards import validate_card
    from yade_lab.engine.triaxial import interleaved_throughput
    spec = build_specs("clay-triaxial", sets={"n_particles": 300, "confining_kpa": 200.0, "records": 40}, seed=7,
                       series=[{}])[0]
    r = interleaved_throughput(validate_card(spec.material), spec.params, spec.seed, str(tmp_path / "cache"),
                               strain=0.01, repeats=2)
    check_interleaved(r)
