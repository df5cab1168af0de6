"""Regression (issue 11): comparison logic on fabricated numbers, and the quick tier against the baselines."""
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from helpers import listening_sockets
from yade_lab import regression as reg
from yade_lab.measured import Curve

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ---------------------------------------------------------------- tolerances from the seed spread

def test_tolerance_is_k_sigma_of_seed_spread():
    vals = [10.0, 11.0, 9.0, 10.5, 9.5]
    e = reg.seed_statistics(vals, vals[0], k=3.0, rel_floor=1e-3, abs_floor=1e-9)
    std = float(np.std(vals, ddof=1))
    assert e["baseline"] == 10.0 and e["n"] == 5
    assert e["mean"] == pytest.approx(10.0) and e["std"] == pytest.approx(std)
    assert e["tolerance"] == pytest.approx(3 * std) and e["rule"] == "k*std"


def test_zero_spread_gets_the_floor():
    e = reg.seed_statistics([2.0, 2.0, 2.0], 2.0, k=3.0, rel_floor=1e-3, abs_floor=1e-9)
    assert e["std"] == 0 and e["tolerance"] == pytest.approx(2e-3) and e["rule"] == "floor"
    z = reg.seed_statistics([0.0, 0.0], 0.0, k=3.0, rel_floor=1e-3, abs_floor=1e-9)
    assert z["tolerance"] == pytest.approx(1e-9)


def test_booleans_and_strings_match_exactly():
    e = reg.seed_statistics([True, True, False], True)
    assert e["tolerance"] is None
    assert reg.compare_quantity("ok", e, True)["verdict"] == reg.PASS
    assert reg.compare_quantity("ok", e, False)["verdict"] == reg.DRIFT


# ---------------------------------------------------------------- comparison verdicts

def _base(quantities):
    return {"quantities": quantities, "tolerance_rule": {"reference_seed": 1}}


def test_within_and_beyond_tolerance():
    entry = {"baseline": 20.0, "tolerance": 0.5}
    assert reg.compare_quantity("phi", entry, 20.4)["verdict"] == reg.PASS
    assert reg.compare_quantity("phi", entry, 19.5)["verdict"] == reg.PASS
    row = reg.compare_quantity("phi", entry, 20.6)
    assert row["verdict"] == reg.DRIFT and row["delta"] == pytest.approx(0.6)
    assert reg.compare_quantity("phi", entry, float("nan"))["verdict"] == reg.DRIFT


def test_missing_new_and_none_quantities():
    base = _base({"a": {"baseline": 1.0, "tolerance": 0.1}, "b": {"baseline": 2.0, "tolerance": 0.1},
                  "c": {"baseline": None, "tolerance": None}})
    rows = {r["quantity"]: r["verdict"] for r in reg.compare(base, {"a": 1.05, "c": None, "d": 3.0})}
    assert rows == {"a": reg.PASS, "b": reg.MISSING, "c": reg.PASS, "d": reg.NEW}
    rows = {r["quantity"]: r["verdict"] for r in reg.compare(base, {"a": None, "b": 2.0, "c": 5.0})}
    assert rows["a"] == reg.MISSING and rows["c"] == reg.DRIFT
    assert reg.MISSING in reg.FAILING and reg.NEW not in reg.FAILING


def test_make_baseline_records_how_tolerances_were_measured():
    per_seed = [{"x": 1.0, "ok": True}, {"x": 1.2, "ok": True}, {"x": 0.8, "ok": True}]
    b = reg.make_baseline("thing", "quick", per_seed, [1, 2, 3], {"size": 5}, {"reason": "because"})
    assert b["reason"] == "because" and b["reference"] == {"size": 5}
    assert b["tolerance_rule"]["seeds"] == [1, 2, 3] and b["tolerance_rule"]["k"] == reg.K_SIGMA
    assert "std" in b["tolerance_rule"]["how"]
    assert b["quantities"]["x"]["baseline"] == 1.0
    assert b["quantities"]["x"]["tolerance"] == pytest.approx(reg.K_SIGMA * 0.2)
    assert b["quantities"]["ok"]["tolerance"] is None


# ---------------------------------------------------------------- quantities of an experiment

def _fake_series():
    x = np.linspace(0, 0.15, 31)
    curves = {"r1": Curve(kind="triaxial", columns={"axial_strain": x, "q_kpa": 100 * x, "p_kpa": 0 * x + 50}),
              "r2": Curve(kind="triaxial", columns={"axial_strain": x[:10], "q_kpa": 200 * x[:10],
                                                    "p_kpa": 0 * x[:10]})}
    summary = {"series": {"phi_peak_deg": 25.0, "nested": {"c_kpa": 3.0}, "table": [{"x": 1}],
                          "paper_x": 9.0},
               "all_checks_ok": True,
               "runs": [{"label": "r1", "summary": {"q_max_kpa": 15.0, "checks_ok": True, "label": "r1"}},
                        {"label": "r2", "summary": {"q_max_kpa": 9.0, "checks_ok": False, "label": "r2"}}]}
    return summary, curves


def test_experiment_quantities_from_description():
    summary, curves = _fake_series()
    desc = {"series": ["phi_peak_deg", "nested.c_kpa", "all_checks_ok", "absent"], "runs": ["q_max_kpa"],
            "curves": {"x": "axial_strain", "y": ["q_kpa"], "at": [0.05, 0.1]}}
    q = reg.experiment_quantities(summary, curves, desc)
    assert q["series.phi_peak_deg"] == 25.0 and q["series.nested.c_kpa"] == 3.0
    assert q["series.all_checks_ok"] is True and q["series.absent"] is None
    assert q["r1.q_max_kpa"] == 15.0 and q["r2.q_max_kpa"] == 9.0
    assert q["r1.q_kpa@axial_strain=0.05"] == pytest.approx(5.0)
    assert q["r1.q_kpa@axial_strain=0.1"] == pytest.approx(10.0)
    assert q["r2.q_kpa@axial_strain=0.1"] is None  # beyond the curve's end: recorded as absent


def test_generic_description_and_auto_points():
    summary, curves = _fake_series()
    desc = {"series": "auto", "runs": "auto", "curves": {"x": "auto", "y": "auto", "at": "auto"}}
    q = reg.experiment_quantities(summary, curves, desc)
    assert "series.table" not in q and "series.paper_x" not in q and q["series.nested.c_kpa"] == 3.0
    assert q["r1.checks_ok"] is True
    pts = reg.curve_points(q)
    assert len(pts) == 5 and max(pts) <= 0.045 + 1e-12  # fractions of the shortest curve's range
    q2 = reg.experiment_quantities(summary, curves, desc, points=pts)
    assert q2 == q


def test_sample_curve_interpolates_and_refuses_extrapolation():
    assert reg.sample_curve([0, 1, 2], [0, 10, 30], [0.5, 1.5, 2.0, 2.5, -1]) == [5.0, 20.0, 30.0, None, None]
    assert reg.sample_curve([], [], [0.1]) == [None]


def test_every_registered_experiment_is_a_subject():
    from yade_lab.experiments import EXPERIMENTS
    names = [s.name for s in reg.all_subjects()]
    assert all(e in names for e in EXPERIMENTS)
    for e in EXPERIMENTS:
        d = reg.description(e)
        assert "series" in d and "curves" in d


def test_tier_block_can_replace_what_is_compared():
    desc = {"full": {"sets": {"a": 1}, "curves": {"x": "s", "y": ["t"], "at": [4.0]}},
            "series": ["x"], "runs": ["y"], "curves": {"x": "s", "y": ["t"], "at": [1.0]}}
    full, quick = reg.tier_description(desc, "full"), reg.tier_description(desc, "quick")
    assert full["curves"]["at"] == [4.0] and full["series"] == ["x"] and quick["curves"]["at"] == [1.0]
    sand = reg.ExperimentSubject("sand-shear")
    assert sand.reference("full")["compare"]["curves"]["at"][-1] > sand.reference("quick")["compare"]["curves"]["at"][-1]
    assert "mohr_coulomb_peak.phi_deg" in sand.reference("full")["compare"]["series"]
    assert sand.reference("full")["sets"] == {"upscale": 4.0}


def test_calibration_and_diagnosis_join_through_their_hook_modules():
    subs = {s.name: s for s in reg.all_subjects()}
    assert subs["calibration"].kind == "calibration" and subs["diagnosis"].kind == "diagnosis"
    for name in ("calibration", "diagnosis"):
        for tier in reg.TIERS:
            json.dumps(subs[name].reference(tier))  # stored in the baseline file
    assert not any(s.kind == "hook" for s in subs.values()), [s.error for s in subs.values() if s.kind == "hook"]


def test_calibration_headline_quantities():
    from yade_lab.calibration import regression as creg
    result = {"parameters": {"bond_strength": {"calibrated": 2.4e5, "std": 1e4, "refined": 2.3e5}},
              "objective": {"before": 0.4, "after": 0.02, "after_mean_over_seeds": 0.03},
              "refine": {"objective_before": 0.1, "objective_after": 0.05, "history": [{}, {}, {}]},
              "features_after": [{"name": "peak", "condition": "c1", "simulated": 310.0, "x": None},
                                 {"name": "points", "condition": "c1", "simulated": 1.0, "x": 0.05},
                                 {"name": "phi_peak", "condition": "", "simulated": 24.5, "x": None}],
              "evaluations": {"points": 6, "points_simulated": 6, "runs_failed": 0,
                              "stop_reason": "budget of 6 points spent"}}
    q = creg.calibration_quantities(result, {"bond_strength": 2.5e5})
    assert q["bond_strength.calibrated"] == 2.4e5 and q["bond_strength.recovered_ratio"] == pytest.approx(0.96)
    assert q["bond_strength.refined"] == 2.3e5 and q["refine.steps"] == 2 and q["refine.objective_after"] == 0.05
    assert q["objective.after"] == 0.02 and q["evaluations.points"] == 6
    assert q["evaluations.stop_reason"] == "budget"  # numbers stripped: compared exactly
    assert q["feature.c1.peak"] == 310.0 and q["feature.series.phi_peak"] == 24.5
    assert not any(k.startswith("feature.c1.points") for k in q)
    assert creg.stop_kind("objective 0.0041 <= tolerance 0.005") == "tolerance"
    assert creg.stop_kind("trust radius at its floor 0.04 and 3 batches without improvement") == "trust-radius floor"


def test_calibration_full_tier_is_the_shipped_case_at_the_regression_seed(tmp_path):
    from yade_lab.calibration import regression as creg
    from yade_lab.calibration.case import load_case
    case = load_case(creg.write_full_case(str(tmp_path), 3))
    assert case.seed == 3 and list(case.seeds) == [4, 5]
    assert case.store == str(tmp_path / "store") and case.refine is not None
    assert [p.name for p in case.parameters] == ["friction", "bond_strength", "stiffness"]


def test_diagnosis_headline_quantities():
    from yade_lab.diagnosis import regression as dreg
    doc = {"missing_effect": "bond_cohesion", "gap_before": 0.4, "gap_after": 0.1,
           "noise": {"noise_gap": 0.2, "within_noise": False}, "gap_before_regions": {"peak": 0.5},
           "candidates": [{"effect": "bond_cohesion", "score": 0.9, "gap_after": 0.1, "status": "accepted"},
                          {"effect": "rolling_resistance", "score": 0.2, "gap_after": 0.35, "status": "ranked"}],
           "added_parameters": {"bond_strength": 1.0e5, "bond_stiffness": 2e9}, "calibrated_existing": {},
           "simulations": {"runs_simulated": 30, "runs_failed": 0}}
    q = dreg.diagnosis_quantities(doc, {"bond_strength": 1.25e5})
    assert q["missing_effect"] == "bond_cohesion" and q["gap_after"] == 0.1 and q["within_noise"] is False
    assert q["candidate.bond_cohesion.rank"] == 1 and q["candidate.rolling_resistance.rank"] == 2
    assert q["added.bond_strength.recovered_ratio"] == pytest.approx(0.8) and "added.bond_stiffness" in q
    assert q["gap_before.peak"] == 0.5 and q["simulations.runs_simulated"] == 30
    none = dreg.diagnosis_quantities(dict(doc, missing_effect=None, added_parameters={}))
    assert none["missing_effect"] == "none" and not any(k.startswith("added.") for k in none)


def test_diagnosis_cases_of_both_tiers_validate(tmp_path):
    """The case the diagnosis subject writes (over stand-in curves here) passes the workflow's checks."""
    from yade_lab.cards import load_card
    from yade_lab.diagnosis import hidden
    from yade_lab.diagnosis import regression as dreg
    from yade_lab.diagnosis.workflow import load_diagnosis_case
    from yade_lab.measured import write_curve
    from yade_lab.post.synthetic import drained_triaxial
    for tier, cfg in dreg.CONFIG.items():
        d = tmp_path / tier
        d.mkdir()
        data = []
        for cond in cfg["conditions"]:
            c = drained_triaxial(cond["confining_kpa"], max_strain=cfg["sets"]["axial_strain_max"], n=30)
            c.metadata.update(ocr=cond["preconsolidation_kpa"] / cond["confining_kpa"], experiment=cfg["experiment"])
            data.append(write_curve(str(d / f"c{cond['confining_kpa']:g}.csv"), c))
        card = load_card(os.path.join(ROOT, cfg["card"])).with_values(**cfg["start"])
        path = hidden.write_case(str(d / "case.yaml"), cfg["experiment"], card, data, quick=True, seed=1,
                                 sets=cfg["sets"], seeds=[1 + k for k in cfg["noise_seed_offsets"]],
                                 parameters=cfg["parameters"], diagnosis=cfg["diagnosis"])
        case, opts, _ = load_diagnosis_case(path)
        assert case.seed == 1 and len(case.measured) == len(cfg["conditions"])
        free = [p.name for p in case.parameters]
        assert free == ([] if tier == "quick" else ["friction"])  # quick: friction known, no existing calibration
        assert opts["effects"] == ["rolling_resistance", "bond_cohesion"]


def test_quick_diagnosis_options_name_bonds_on_the_analytic_material(tmp_path):
    """The quick subject's workflow path (friction known: no existing calibration, signatures at the main
    seed, no screening) on the analytic stand-in of tests/test_diagnosis.py names the hidden bonds."""
    from test_diagnosis import AnalyticModel, analytic_curve
    from yade_lab.cards import load_card
    from yade_lab.diagnosis import hidden
    from yade_lab.diagnosis import regression as dreg
    from yade_lab.diagnosis.workflow import diagnose
    from yade_lab.measured import write_curve
    cfg = dreg.QUICK
    card = load_card(os.path.join(ROOT, cfg["card"]))
    truth = card.with_values(**cfg["truth"]).to_dict()
    data = []
    for cond in cfg["conditions"]:
        c = analytic_curve(truth, cond["confining_kpa"], seed=11, strain_max=cfg["sets"]["axial_strain_max"])
        data.append(write_curve(str(tmp_path / f"c{cond['confining_kpa']:g}.csv"), c))
    path = hidden.write_case(str(tmp_path / "case.yaml"), cfg["experiment"], card.with_values(**cfg["start"]), data,
                             seed=1, sets=cfg["sets"], seeds=[1 + k for k in cfg["noise_seed_offsets"]],
                             parameters=cfg["parameters"], diagnosis=cfg["diagnosis"])
    res = diagnose(path, str(tmp_path / "out"), log=lambda *_: None, model_factory=AnalyticModel)
    q = dreg.diagnosis_quantities(res["json"], cfg["truth"])
    assert q["missing_effect"] == "bond_cohesion" and q["candidate.bond_cohesion.rank"] == 1
    assert q["gap_after"] < q["gap_before"] and 0.3 < q["added.bond_strength.recovered_ratio"] < 3
    assert not any(k.startswith("existing.") for k in q)  # friction fixed: nothing calibrated before


def test_registered_subject_and_crash_is_a_failure(tmp_path):
    calls = []

    def good(tier, seed, workdir, log):
        calls.append(seed)
        return {"answer": 42.0 + 0.1 * seed}

    def bad(tier, seed, workdir, log):
        raise RuntimeError("boom")

    root = str(tmp_path / "baselines")
    reg.register_subject(reg.FunctionSubject("fake-good", good, kind="calibration", n_seeds=3))
    reg.register_subject(reg.FunctionSubject("fake-bad", bad, kind="diagnosis"))
    try:
        done = reg.run_update("quick", str(tmp_path / "out"), "test", only=["fake-good"], engine="none",
                              baseline_root=root, log=lambda *a: None)
        assert calls == [1, 2, 3] and os.path.exists(done["fake-good"])
        b = json.load(open(done["fake-good"]))
        assert b["reason"] == "test" and b["lab_version"] and b["yade_version"] and b["date"] and b["command"]
        assert b["quantities"]["answer"]["baseline"] == pytest.approx(42.1)
        # the bad one: no baseline -> failure; with a baseline -> CRASH -> failure
        rep = reg.run_check("quick", str(tmp_path / "out"), only=["fake-good", "fake-bad"], engine="none",
                            baseline_root=root, log=lambda *a: None)
        assert not rep["ok"] and rep["subjects"]["fake-good"]["verdict"] == reg.PASS
        assert rep["subjects"]["fake-bad"]["verdict"] == reg.NOBASE
        os.makedirs(os.path.join(root, "quick"), exist_ok=True)
        with open(os.path.join(root, "quick", "fake-bad.json"), "w") as fh:
            json.dump({"quantities": {"x": {"baseline": 1.0, "tolerance": 1.0}}}, fh)
        rep = reg.run_check("quick", str(tmp_path / "out"), only=["fake-bad"], engine="none", baseline_root=root,
                            log=lambda *a: None)
        assert not rep["ok"] and rep["subjects"]["fake-bad"]["verdict"] == reg.CRASH
        assert json.load(open(tmp_path / "out" / "regression.json"))["ok"] is False
        table = reg.format_table(rep["rows"])
        assert "CRASH" in table and "verdict" in table.splitlines()[0]
    finally:
        reg._REGISTERED.pop("fake-good", None)
        reg._REGISTERED.pop("fake-bad", None)


def test_main_exits_nonzero_on_drift_and_prints_table(tmp_path, capsys):
    root = tmp_path / "baselines" / "quick"
    root.mkdir(parents=True)
    (root / "fake-drift.json").write_text(json.dumps({"quantities": {
        "answer": {"baseline": 2.0, "tolerance": 0.1}, "same": {"baseline": 5.0, "tolerance": 0.1}}}))
    reg.register_subject(reg.FunctionSubject("fake-drift", lambda *a: {"answer": 1.0, "same": 5.05}))
    try:
        rc = reg.main(["--only", "fake-drift", "--engine", "none", "--baselines", str(tmp_path / "baselines"),
                       "--out", str(tmp_path / "out")])
    finally:
        reg._REGISTERED.pop("fake-drift", None)
    out = capsys.readouterr().out
    assert rc == 1
    line = [ln for ln in out.splitlines() if "fake-drift: answer" in ln][0]
    assert "DRIFT" in line and "2" in line and "1" in line
    assert [ln for ln in out.splitlines() if "fake-drift: same" in ln][0].rstrip().endswith("ok")
    rep = json.load(open(tmp_path / "out" / "regression.json"))
    assert rep["ok"] is False and rep["n_failing"] == 1


def test_failed_run_of_an_experiment_is_a_crash(tmp_path, monkeypatch):
    import yade_lab.lab as lab
    monkeypatch.setattr(lab, "build_specs", lambda *a, **k: [object()])
    monkeypatch.setattr(lab, "run_series", lambda *a, **k: {"failed": [{"label": "r1", "cause": "servo diverged"}],
                                                              "runs": []})
    sub = reg.ExperimentSubject("clay-triaxial")
    with pytest.raises(reg.SubjectError, match="servo diverged"):
        sub.measure("quick", 1, str(tmp_path / "w"), log=lambda *a: None)


def test_only_engine_selects_no_subject():
    assert reg.select_subjects([]) == []
    assert [s.name for s in reg.select_subjects(["clay-triaxial"])] == ["clay-triaxial"]
    assert len(reg.select_subjects(None)) >= 1
    with pytest.raises(SystemExit):
        reg.select_subjects(["no-such-experiment"])


def test_update_requires_a_reason():
    assert reg.main(["--update"]) == 2
    r = subprocess.run(["make", "-s", "regression-update"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode != 0 and "REASON" in r.stderr


def test_engine_rows_and_check_log_parsing():
    log = ("running:  checkA.py\nStatus:\x1b[92m success\x1b[0m\nrunning:  checkB.py\n"
           "\x1b[91m checkB.py  failure, caught exception  NameError : x\x1b[0m\nSkipping checkC.py, because it is\n")
    p = reg.parse_check_log(log)
    assert p == {"ran": ["checkA.py", "checkB.py"], "failed": ["checkB.py"], "skipped": ["checkC.py"],
                 "passed": ["checkA.py"]}
    res = dict(p, mode="check", code=1, ok=False, wall_time_s=3.0, command="yade --check (library)")
    assert reg.engine_rows(res, None)[0]["verdict"] == "FAIL"
    assert reg.engine_rows(res, {"failed": ["checkB.py"]})[0]["verdict"] == reg.PASS  # known at baseline time
    crashed = {"mode": "check", "ok": False, "code": -9, "error": "killed", "wall_time_s": 1.0, "command": "x (y)"}
    assert reg.engine_rows(crashed, None)[0]["verdict"] == "FAIL"
    t = {"mode": "test", "ok": True, "tests_run": 94, "failed": [], "wall_time_s": 5.0, "command": "yade --test (y)"}
    assert reg.engine_rows(t, None)[0]["verdict"] == reg.PASS
    assert reg.engine_rows(dict(t, ok=False, failed=["x"]), None)[0]["verdict"] == "FAIL"


# ---------------------------------------------------------------- with YADE

@pytest.mark.yade
def test_engine_unit_suite_runs_without_sockets(tmp_path):
    """YADE's unit suite (yade --test) imported as a library: passes and opens no listening socket."""
    proc = subprocess.Popen([reg.PYTHON, "-c", reg._ENGINE_WORKER, "test", reg.YADE_LIB_DIR], cwd=str(tmp_path),
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=dict(os.environ, OMP_NUM_THREADS="1"))
    seen = set()
    while proc.poll() is None:
        seen |= listening_sockets(proc.pid)
        time.sleep(0.3)
    out = proc.stdout.read()
    assert not seen
    assert "YADE_LAB_ENGINE_RESULT" in out and '"ok": true' in out


@pytest.mark.yade
def test_quick_tier_matches_committed_baselines(tmp_path):
    """The quick tier (engine unit suite + every experiment with a committed quick baseline) shows no drift."""
    have = [s.name for s in reg.all_subjects() if reg.load_baseline("quick", s.name)]
    if not have:
        pytest.skip("no quick-tier baselines committed")
    lines = []
    rep = reg.run_check("quick", str(tmp_path), only=["engine"] + have, log=lines.append)
    table = reg.format_table(rep["rows"])
    assert rep["ok"], "regression drift:\n" + table + "\n" + "\n".join(lines[-30:])
