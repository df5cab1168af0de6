"""Rockfill direct shear (seed 000, section 3): overlap area, series summary, and a tiny YADE box."""
import json
import math
import os

import numpy as np
import pytest

from helpers import check_interleaved
from yade_lab.post.shear import circle_overlap_area

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CARD = os.path.join(REPO, "materials", "rockfill-seed000-table3.yaml")


# ---- overlap area of the two halves (no YADE) ------------------------------------------------------
def test_overlap_area_hand_values():
    # D = 600 mm box. d = 0: the full circle; d = 30 mm (5 % strain); d = R; d >= D: no overlap.
    assert circle_overlap_area(0.6, 0.0) == pytest.approx(math.pi * 0.09, rel=1e-12)
    # 2 R^2 acos(d/2R) - d/2 sqrt(4R^2 - d^2) = 0.18 acos(0.05) - 0.015 sqrt(0.3591)
    assert circle_overlap_area(0.6, 0.03) == pytest.approx(0.2647508, rel=1e-6)
    assert circle_overlap_area(0.6, 0.3) == pytest.approx(0.18 * math.pi / 3 - 0.15 * math.sqrt(0.27), rel=1e-12)
    assert circle_overlap_area(0.6, 0.6) == 0.0
    assert circle_overlap_area(0.6, 0.7) == 0.0
    # symmetric in the sign of the offset, vectorised, and decreasing
    a = circle_overlap_area(0.6, np.array([-0.03, 0.0, 0.03, 0.06]))
    assert a[0] == pytest.approx(a[2])
    assert np.all(np.diff(a[1:]) < 0)


def test_overlap_area_at_5pct_is_93pct_of_the_box():
    # the reduction of the shear plane at 5 % shear strain is 6.4 %: ignoring it would bias tau by that much
    assert circle_overlap_area(0.6, 0.03) / (math.pi * 0.09) == pytest.approx(0.93636, abs=1e-4)


# ---- experiment module (no YADE) ------------------------------------------------------------------
def test_series_and_card():
    from yade_lab.cards import load_card
    from yade_lab.experiments import get_experiment
    from yade_lab.lab import build_specs
    exp = get_experiment("rockfill-shear")
    card = load_card(CARD)
    assert card["stiffness"] == 3e5 and card["friction"] == 1.0 and card["rolling_resistance"] == 0.2
    assert card["wall_friction"] == 0.0 and card["diameter"] == 0.025 and card["stiffness_ratio"] == 1.0
    specs = build_specs("rockfill-shear", quick=True)
    assert [s.params["normal_stress_kpa"] for s in specs] == [50.0, 75.0, 100.0]
    assert len({s.run_id for s in specs}) == 3
    assert exp.label(specs[0].params) == "shear-50kpa"


def test_series_summary_against_table4():
    from yade_lab.experiments import rockfill_shear as exp
    post = {"series": {"direct_shear": {"at_5pct": {
        "normal_stress_kpa": [50.0, 75.0, 100.0], "shear_strength_kpa": [55.0, 68.8, 85.5],
        "envelope": {"c_kpa": 20.0, "phi_deg": 31.0, "r2": 0.99}}}}}
    out = exp.series_summary(post)
    assert out["strength_basis"] == "at 5 % shear strain"
    assert out["mohr_coulomb"]["phi_deg"] == 31.0
    rows = out["table"]
    assert [r["measured_kpa"] for r in rows] == [61.0, 70.2, 87.6]
    assert rows[0]["lab_relative_error"] == pytest.approx((55 - 61) / 61, abs=1e-4)
    assert rows[0]["lab_relative_error"] == rows[0]["paper_relative_error"]
    # the paper's own envelope of Table 4 (simulated): tan(phi) = (85.5 - 55) / 50
    assert out["paper_simulated_pfc_mohr_coulomb"]["phi_deg"] == pytest.approx(math.degrees(math.atan(0.61)),
                                                                                abs=1e-6)


# ---- a tiny box in YADE ---------------------------------------------------------------------------
# 7 diameters across: few spheres touch the top disk, so its stress fluctuates more than in the full box
# (quick box: max error 3-4 %); the tiny box is held to 10 % at every record and 2 % on average
TINY = {"box_scale": 0.35, "n_particles": 360, "records": 30, "normal_stress_kpa": 75.0,
        "normal_stress_tolerance": 0.10}


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    """The same deposited specimen sheared with the Table 3 card and with rolling resistance 0."""
    pytest.importorskip("yaml")
    from yade_lab.cards import load_card
    from yade_lab.experiments import rockfill_shear as exp
    from yade_lab.spec import validate_params
    try:
        from yade_lab.engine import load_yade
        load_yade()
    except Exception as exc:  # pragma: no cover
        pytest.skip(f"YADE not available: {exc}")
    cache = str(tmp_path_factory.mktemp("rockfill-cache"))
    card = load_card(CARD)
    params = validate_params(exp.PARAMS, TINY)
    # with checkpoints, as every lab run (run_spec passes a checkpoint directory): the reference of the resume test
    with_rr = exp.simulate(card, params, 7, cache_dir=cache, checkpoint_dir=str(tmp_path_factory.mktemp("ck-ref")))
    without = exp.simulate(card.with_values(rolling_resistance=0.0), params, 7, cache_dir=cache)
    with_rr["_cache"] = cache
    return with_rr, without


@pytest.mark.yade
def test_same_specimen(tiny_runs):
    a, b = tiny_runs
    assert a["info"]["preparation"]["cached"] is False
    assert b["info"]["preparation"]["cached"] is True
    assert a["info"]["preparation"]["key"] == b["info"]["preparation"]["key"]
    assert a["info"]["particles"] == b["info"]["particles"] == TINY["n_particles"]


@pytest.mark.yade
def test_normal_stress_held(tiny_runs):
    for run in tiny_runs:
        sn = run["series"]["normal_stress"]
        assert run["checks"]["servo"]["ok"]
        assert run["checks"]["normal_stress_held"]["ok"], run["checks"]["normal_stress_held"]
        assert np.max(np.abs(sn[1:] / 75e3 - 1)) <= 0.10
        assert abs(np.mean(sn[1:]) / 75e3 - 1) <= 0.02
        assert run["checks"]["particles_contained"]["ok"]


@pytest.mark.yade
def test_shear_stress_rises_with_strain(tiny_runs):
    for run in tiny_runs:
        s = run["series"]
        g, tau = s["shear_strain"], s["shear_stress"]
        assert g[-1] == pytest.approx(0.05, abs=1e-3)
        assert np.all(np.diff(g) > 0)
        n = len(tau)
        # mobilisation: the first fifth carries less than the last fifth, and the curve's trend is rising
        assert np.mean(tau[: n // 5]) < 0.6 * np.mean(tau[-n // 5:])
        assert np.polyfit(g, tau, 1)[0] > 0
        assert tau[-1] > 0


@pytest.mark.yade
def test_rolling_resistance_raises_strength(tiny_runs):
    a, b = tiny_runs
    n = len(a["series"]["shear_stress"])
    end_rr = np.mean(a["series"]["shear_stress"][-n // 4:])
    end_0 = np.mean(b["series"]["shear_stress"][-n // 4:])
    assert end_rr > end_0 * 1.05, (end_rr, end_0)


@pytest.mark.yade
def test_checkpoints_and_bitwise_resume(tiny_runs, tmp_path):
    """Stopped at its 2nd checkpoint (half of the shear; the 1st is the compressed specimen), resumed: the
    same curve as the uninterrupted run, bit for bit."""
    from yade_lab.cards import load_card
    from yade_lab.engine.directshear import run_direct_shear
    from yade_lab.spec import validate_params
    from yade_lab.experiments import rockfill_shear as exp
    ref = tiny_runs[0]
    card = load_card(CARD)
    params = validate_params(exp.PARAMS, TINY)  # the reference's spec: checkpoints at 0 and half the shear
    ck = tmp_path / "ck"
    with pytest.raises(KeyboardInterrupt):
        run_direct_shear(card, params, 7, cache_dir=ref["_cache"], checkpoint_dir=str(ck), stop_after=2)
    meta = json.loads((ck / "checkpoint.json").read_text())
    assert meta["stage"].startswith("shear") and 0 < meta["state"]["k"]
    again = run_direct_shear(card, params, 7, cache_dir=ref["_cache"], checkpoint_dir=str(ck))
    assert again["info"]["resumed_from_checkpoint"] == 1
    assert ref["info"]["resumed_from_checkpoint"] == 0 and ref["info"]["checkpoints_saved"] == 2
    for key in ("shear_stress", "normal_stress", "normal_displacement"):
        assert np.array_equal(ref["series"][key], again["series"][key]), key  # one thread: bitwise
    assert not ck.exists()  # removed once the run completed


@pytest.mark.yade
def test_oversize_time_step_refused(tmp_path):
    from yade_lab.cards import load_card
    from yade_lab.errors import RunFailed
    from yade_lab.experiments import rockfill_shear as exp
    from yade_lab.spec import validate_params
    params = validate_params(exp.PARAMS, dict(TINY, timestep_safety=2.0))
    with pytest.raises(RunFailed) as err:
        exp.simulate(load_card(CARD), params, 7, cache_dir=str(tmp_path))
    assert err.value.cause == "timestep_beyond_stable" and "timestep_safety" in str(err.value)


# ---- staged compression (no YADE: the paths and the run order; YADE: the cache) ------------------------
def test_compression_path_and_run_order():
    from yade_lab.engine.directshear import compression_path
    from yade_lab.experiments import rockfill_shear as exp
    from yade_lab.lab import build_specs
    from yade_lab.spec import validate_params
    p = validate_params(exp.PARAMS, {"normal_stress_kpa": 75})
    assert compression_path(p) == (75.0,)  # default: straight from the deposit
    p = validate_params(exp.PARAMS, {"normal_stress_kpa": 100, "consolidation_stages_kpa": "75 50 100 150"})
    assert compression_path(p) == (50.0, 75.0, 100.0)  # stages below sigma_n, increasing, then sigma_n
    assert compression_path(dict(p, normal_stress_kpa=40.0)) == (40.0,)
    assert validate_params(exp.PARAMS, {"consolidation_stages_kpa": 50})["consolidation_stages_kpa"] == (50.0,)
    specs = build_specs("rockfill-shear", quick=True)
    assert [compression_path(s.params) for s in specs] == [(50.0,), (50.0, 75.0), (100.0,)]
    # 75 kPa first (it builds the 50-kPa stage), then 100 kPa beside it, then 50 kPa (finds its stage cached)
    assert [s.params["normal_stress_kpa"] for s in exp.run_order(specs)] == [75.0, 100.0, 50.0]


def test_compression_servo_oscillation_guard():
    """A limit cycle (the error changing sign every chunk) slows the servo geometrically to its floor; a
    one-sided error (the pile creeping away) restores full speed."""
    from yade_lab.engine.directshear import SERVO_SCALE_MIN, servo_speed_scale
    scale, e_prev = 1.0, 0.0
    for k in range(12):  # 2 <-> 150 kPa for a 75 kPa target, as measured at friction 0.25
        e = 0.97 if k % 2 == 0 else -0.99
        scale = servo_speed_scale(scale, e, e_prev)
        e_prev = e
    assert scale == pytest.approx(SERVO_SCALE_MIN)
    assert servo_speed_scale(1.0, 0.5, 0.2) == 1.0  # no sign change at full speed: unchanged
    assert servo_speed_scale(0.5, -0.1, 0.3) == 0.25
    for _ in range(200):
        scale = servo_speed_scale(scale, 0.01, 0.01)
    assert scale == 1.0


@pytest.mark.yade
def test_staged_compression_cached_and_bitwise(tiny_runs):
    """deposit -> 50 -> 75 kPa: each stage cached; the same test again and a 50-kPa test start from the cache,
    and the cached continuation is the computed one bit for bit (one thread)."""
    from yade_lab.cards import load_card
    from yade_lab.experiments import rockfill_shear as exp
    from yade_lab.spec import validate_params
    card = load_card(CARD)
    short = dict(TINY, shear_strain_max=0.01, records=8, consolidation_stages_kpa="50")
    params = validate_params(exp.PARAMS, short)
    a = exp.simulate(card, params, 7, cache_dir=tiny_runs[0]["_cache"])
    st = a["info"]["compression_stages"]
    assert [(s["stage_kpa"], s["cached"]) for s in st] == [(50.0, False), (75.0, False)]
    assert st[1]["porosity"] < st[0]["porosity"]  # monotonic loading compacts
    assert a["checks"]["servo"]["ok"] and a["info"]["stage_steps"]["compress"] == st[0]["steps"] + st[1]["steps"]
    b = exp.simulate(card, params, 7, cache_dir=tiny_runs[0]["_cache"])
    assert [s["cached"] for s in b["info"]["compression_stages"]] == [True, True]
    assert b["info"]["stage_steps"]["compress_computed"] == 0
    for key in ("shear_stress", "normal_stress", "normal_displacement"):
        assert np.array_equal(a["series"][key], b["series"][key]), key
    c = exp.simulate(card, validate_params(exp.PARAMS, dict(short, normal_stress_kpa=50.0)), 7,
                     cache_dir=tiny_runs[0]["_cache"])
    assert [(s["stage_kpa"], s["cached"]) for s in c["info"]["compression_stages"]] == [(50.0, True)]
    assert c["checks"]["normal_stress_held"]["ok"] and b["checks"]["normal_stress_held"]["ok"]


@pytest.mark.yade
def test_interleaved_lab_and_bare_throughput(tiny_runs):
    """The bench's ratio: lab and bare segments alternate A B B A on the same cached compressed specimen, each bare
    segment runs exactly the lab segment's steps, and the ratio is the mean lab over the mean bare throughput."""
    from yade_lab.cards import load_card
    from yade_lab.engine.directshear import interleaved_throughput
    from yade_lab.experiments import rockfill_shear as exp
    from yade_lab.spec import validate_params
    params = validate_params(exp.PARAMS, TINY)
    r = interleaved_throughput(load_card(CARD), params, 7, tiny_runs[0]["_cache"], strain=0.004, repeats=2)
    check_interleaved(r)


def test_bonded_card_refused_before_simulation():
    """The direct shear engines form no bonds: a card with a bond strength is an input error naming the key, not a
    silently cohesionless run (and the diagnosis does not offer bond_cohesion there)."""
    from yade_lab.cards import load_card
    from yade_lab.diagnosis.effects import EFFECTS
    from yade_lab.errors import LabInputError
    from yade_lab.experiments import rockfill_shear, sand_shear, true_triaxial
    from yade_lab.spec import validate_params
    card = load_card(CARD).with_values(bond_strength=1e5)
    for exp in (rockfill_shear, sand_shear, true_triaxial):
        with pytest.raises(LabInputError, match="bond_strength"):
            exp.validate(card, validate_params(exp.PARAMS, {}))
    assert not EFFECTS["bond_cohesion"].supports("rockfill-shear")
    assert EFFECTS["bond_cohesion"].supports("clay-triaxial")
