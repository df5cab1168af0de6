"""Consolidated triaxial test on clay (seed 000, sections 2.1-2.2, Tables 1-2).

A series is the paper's three OCRs: isotropic preconsolidation to 400 kPa, unloading to 100, 200
and 400 kPa (OCR 4, 2, 1), undrained shear at constant volume to 15 % axial strain, on one cached
specimen. Headline numbers: peak and critical-state friction angles from the q-p' lines through
the origin (M = 6 sin(phi) / (3 - sin(phi))).
"""
from __future__ import annotations

from ..spec import Param

NAME = "clay-triaxial"
KIND = "triaxial"
DEFAULT_CARD = "materials/clay-seed000-table1.yaml"

PARAMS = {
    "specimen": Param("walled", "-", "walled cuboid (TriaxialStressController) or periodic cell", kind="str",
                      choices=("walled", "periodic")),
    "n_particles": Param(5155, "-", "number of spheres (paper: 5,155)", minimum=20, maximum=2_000_000, kind="int"),
    "reference_particles": Param(5155, "-", "particle count that fills the paper's vessel", minimum=1, kind="int"),
    "vessel_diameter": Param(0.071, "m", "vessel diameter (paper 71 mm)", minimum=1e-4),
    "vessel_height": Param(0.142, "m", "vessel height (paper 142 mm)", minimum=1e-4),
    "preconsolidation_kpa": Param(400.0, "kPa", "isotropic preconsolidation stress", minimum=1e-3),
    "confining_kpa": Param(400.0, "kPa", "effective confining stress at shear (OCR = precons / this)", minimum=1e-3),
    "drainage": Param("undrained", "-", "undrained (constant volume) or drained (constant confining stress)",
                      kind="str", choices=("undrained", "drained")),
    "axial_strain_max": Param(0.15, "-", "axial strain at the end of shear", minimum=1e-4, maximum=0.6),
    "inertial_number": Param(1e-3, "-", "target inertial number of the shear stage", minimum=1e-6, maximum=0.1),
    "prepare_inertial_number": Param(1e-2, "-", "inertial number bounding the servo's strain rate in "
                                                 "preparation and consolidation", minimum=1e-6, maximum=0.5),
    "records": Param(150, "-", "number of samples of the shear curve", minimum=5, maximum=100000, kind="int"),
    "servo_tolerance": Param(0.01, "-", "relative stress error accepted by the servo", minimum=1e-5, maximum=0.5),
    "unbalanced_tolerance": Param(0.01, "-", "unbalanced force ratio for equilibrium", minimum=1e-6, maximum=1.0),
    "quasi_static_unbalanced": Param(0.1, "-", "median unbalanced force above which a shear is flagged "
                                                 "not quasi-static", minimum=1e-6, maximum=10.0),
    "servo_step_budget": Param(400000, "-", "step budget per servo stage", minimum=100, kind="int"),
    "cloud_solid_fraction": Param(0.2, "-", "solid fraction of the initial random cloud", minimum=0.01,
                                  maximum=0.5),
    "timestep_safety": Param(0.3, "-", "time step as a fraction of sqrt(m_min / k_max); above 1 the run "
                                        "stops with cause timestep_beyond_stable", minimum=0.01, maximum=10.0),
    "prepare_friction": Param(-1.0, "-", "friction of the preparation stage (-1: the card's); a fixed value gives "
                                         "every friction of a calibration the same specimen", minimum=-1.0,
                              maximum=100.0),
    "allow_unstable_timestep": Param(False, "-", "fault injection only: run even with timestep_safety > 1",
                                     kind="bool"),
    "prepare_damping": Param(0.3, "-", "local damping used only while preparing and consolidating (a numerical "
                                       "device to reach equilibrium; shear uses the card's damping)", minimum=0.0,
                             maximum=0.99),
    "bond_check_records": Param(2, "-", "bonds are checked for breakage (and a broken bond's stiffness removed) "
                                        "every this many samples of the curve", minimum=1, maximum=1000, kind="int"),
    "checkpoint_every": Param(0.5, "-", "share of the shear between checkpoints (resume after a kill); each costs "
                                        "a save and reload of the scene, 0.7 s at 5,155 spheres",
                              minimum=0.01, maximum=1.0),
    "bond_stage": Param("before_shear", "-", "when bonds form: on the contacts present just before shear",
                        kind="str", choices=("before_shear",)),
}

QUICK = {"n_particles": 500, "records": 60}
#: test parameters that determine the prepared specimen (the rest vary within a series)
PREPARATION_KEYS = ("specimen", "n_particles", "reference_particles", "vessel_diameter", "vessel_height",
                    "preconsolidation_kpa", "servo_tolerance", "unbalanced_tolerance", "cloud_solid_fraction",
                    "prepare_inertial_number", "timestep_safety", "bond_stage", "prepare_damping",
                    "allow_unstable_timestep", "prepare_friction")

#: the paper's series and its reference numbers
SERIES = [{"confining_kpa": 100.0}, {"confining_kpa": 200.0}, {"confining_kpa": 400.0}]
PAPER = {"measured": {"phi_peak_deg": 24.0, "phi_cs_deg": 18.4},
         "simulated_pfc": {"phi_peak_deg": 25.1, "phi_cs_deg": 17.5}}


def label(params) -> str:
    ocr = params["preconsolidation_kpa"] / params["confining_kpa"]
    return f"{params['drainage']}-ocr{ocr:g}-{params['confining_kpa']:g}kpa"


def simulate(card, params, seed, cache_dir=None, log=None, checkpoint_dir=None):
    """Run one test in YADE; returns the engine's dict (series in SI, YADE axes)."""
    from ..engine.triaxial import run_triaxial
    return run_triaxial(card, params, seed, cache_dir=cache_dir, log=log, checkpoint_dir=checkpoint_dir)


def prepare(card, params, seed, cache_dir=None, log=None):
    """Build and cache the specimen every test of a series starts from."""
    from ..engine.triaxial import prepare as prep
    _, info = prep(card, params, seed, cache_dir, log)
    return info


def to_curve(result):
    """Contract CSV curve of a run (kPa, compression positive)."""
    from ..measured import Curve
    p = result.spec.params
    s = result.series
    meta = {"experiment": NAME, "drainage": p["drainage"], "confining_stress_kpa": p["confining_kpa"],
            "ocr": p["preconsolidation_kpa"] / p["confining_kpa"], "source": "simulated by yade-lab",
            "run_id": result.run_id, "seed": result.spec.seed}
    cols = {"axial_strain": s["axial_strain"], "q_kpa": s["q"] / 1e3, "p_kpa": s["p"] / 1e3,
            "volumetric_strain": s["volumetric_strain"]}
    return Curve(kind=KIND, metadata=meta, columns=cols, source="")


def run_summary(result) -> dict:
    """Headline numbers of one run."""
    s = result.series
    i = int(s["q"].argmax())
    return {"label": label(result.spec.params), "q_max_kpa": float(s["q"][i] / 1e3),
            "p_at_q_max_kpa": float(s["p"][i] / 1e3), "axial_strain_at_q_max": float(s["axial_strain"][i]),
            "q_end_kpa": float(s["q"][-1] / 1e3), "p_end_kpa": float(s["p"][-1] / 1e3),
            "bonds_broken_fraction": float(s["broken_bonds"][-1] / max(1.0, s["broken_bonds"][-1]
                                                                       + s["intact_bonds"][-1]))}


def series_summary(post: dict) -> dict:
    """Friction angles of the series beside the paper's Table 2."""
    ser = post.get("series", {}).get("triaxial", {})
    out = {}
    for key, mine in (("peak", "phi_peak_deg"), ("critical_state", "phi_cs_deg")):
        if key in ser:
            out[mine] = ser[key]["phi_deg"]
            out[mine.replace("_deg", "_se_deg")] = ser[key].get("phi_se_deg")
    table = []
    for name, mine in (("peak", "phi_peak_deg"), ("critical state", "phi_cs_deg")):
        if mine in out:
            m, sim = PAPER["measured"][mine], PAPER["simulated_pfc"][mine]
            table.append({"angle": name, "lab_deg": round(out[mine], 2), "measured_deg": m, "paper_pfc_deg": sim,
                          "lab_minus_measured_deg": round(out[mine] - m, 2),
                          "paper_minus_measured_deg": round(sim - m, 2)})
    out["table"] = table
    return out


def params_for_condition(metadata: dict, source: str = "<measured>") -> dict:
    """Test parameters reproducing a measured test from its CSV metadata (drainage, confining stress, OCR)."""
    from ..errors import LabInputError
    try:
        confining = float(metadata["confining_stress_kpa"])
    except (KeyError, TypeError, ValueError):
        raise LabInputError(source, "confining_stress_kpa", "a triaxial test needs its confining stress in kPa") from None
    ocr = float(metadata.get("ocr", 1.0) or 1.0)
    if ocr < 1:
        raise LabInputError(source, "ocr", f"must be >= 1, got {ocr:g}")
    drainage = str(metadata.get("drainage", "undrained"))
    return {"confining_kpa": confining, "preconsolidation_kpa": confining * ocr, "drainage": drainage}
