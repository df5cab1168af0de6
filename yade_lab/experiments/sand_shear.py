"""Direct shear test of a coarse sand (seed 001: Salazar, Saez & Pardo 2015), docs/sand.md.

A series is the paper's three normal stresses (40, 80, 160 kPa) on one generated specimen (three layers
settled under gravity, sieve-table gradation): confinement by the PID-servoed top plate (Eq. 12), then
8 mm of horizontal displacement of the lower half. Shear stress T / A(dh) on the shrinking contact area
(Eq. 13), vertical displacement of the top plate (dilation positive). Headline numbers: peak and residual
strength, void ratio and relative density at the start of shear (e_max 0.74, e_min 0.44), Mohr-Coulomb
envelopes of peak and residual strength beside the laboratory phi' = 35 deg, c' = 8 kPa (Table 1).
Engine: ``yade_lab.engine.sandshear``.
"""
from __future__ import annotations

import os

from ..spec import Param
from .rockfill_shear import params_for_condition  # noqa: F401  (same CSV metadata: the normal stress)

NAME = "sand-shear"
KIND = "direct_shear"
DEFAULT_CARD = "materials/sand-seed001-table3.yaml"

PARAMS = {
    "tag": Param("", "-", "optional name appended to the run's label", kind="str"),
    "normal_stress_kpa": Param(160.0, "kPa", "normal stress held by the top plate (target force / L W)",
                               minimum=1e-3, maximum=1e5),
    "box_length": Param(0.06, "m", "box length along the shear (assumed 60 mm, docs/sand.md)", minimum=1e-3),
    "box_width": Param(0.06, "m", "box width (assumed 60 mm)", minimum=1e-3),
    "lower_height": Param(0.012, "m", "lower half height (three 8 mm layers: H = 24 mm, shear plane at H/2)",
                          minimum=1e-4),
    "upper_height": Param(0.012, "m", "upper half height", minimum=1e-4),
    "box_scale": Param(1.0, "-", "scale factor of box length and width (heights and grains unchanged)",
                       minimum=0.05, maximum=10.0),
    "upscale": Param(1.0, "-", "parallel-gradation factor: every diameter of the sieve table x upscale",
                     minimum=0.1, maximum=20.0),
    "fill_void_ratio": Param(0.679, "-", "void ratio at which the specimen's sand mass fills the box height "
                                         "(Table 1 e0: sets the mass, hence the particle count)",
                             minimum=0.05, maximum=5.0),
    "max_particles": Param(200000, "-", "refuse specimens with more spheres", minimum=10, kind="int"),
    "layers": Param(3, "-", "layers generated and settled one after another", minimum=1, maximum=50, kind="int"),
    "generation_friction": Param(0.3, "-", "inter-particle friction mu_i during generation and confinement "
                                           "(Table 2: A 0 dense, B 0.3 loose; Table 3: C 0.3)",
                                 minimum=0.0, maximum=10.0),
    "generation_young_factor": Param(0.01, "-", "Young's modulus during the gravity settling / the card's "
                                                "(numerical device, docs/sand.md)", minimum=1e-4, maximum=1.0),
    "generation_gravity_factor": Param(10.0, "-", "gravity during the settling / g (numerical device)",
                                       minimum=1.0, maximum=1000.0),
    "cloud_solid_fraction": Param(0.3, "-", "solid fraction of each layer's random cloud", minimum=0.01,
                                  maximum=0.45),
    "generation_unbalanced": Param(0.05, "-", "unbalanced force ratio ending a layer's settling",
                                   minimum=1e-5, maximum=1.0),
    "shear_displacement_mm": Param(8.0, "mm", "horizontal displacement of the lower half at the end",
                                   minimum=0.01, maximum=100.0),
    "inertial_number": Param(2.5e-3, "-", "target inertial number of the shear stage", minimum=1e-6, maximum=0.1),
    "shear_band_thickness": Param(10.0, "d50", "length scale of the shear rate: shear band thickness in d50",
                                  minimum=1.0, maximum=1000.0),
    "prepare_inertial_number": Param(1e-2, "-", "inertial number bounding the top plate speed (rate x H)",
                                     minimum=1e-6, maximum=0.5),
    "records": Param(80, "-", "samples of the shear curve", minimum=5, maximum=100000, kind="int"),
    "servo_kp": Param(0.6, "-", "PID proportional gain (x 1 / (K_c dt_s) -> m/s/N)", minimum=0.0, maximum=2.0),
    "servo_ki": Param(0.3, "-", "PID integral gain (x 1 / (K_c dt_s) -> m/s/N)", minimum=0.0, maximum=1.0),
    "servo_kd": Param(0.0, "-", "PID derivative gain (x 1 / K_c -> m/N)", minimum=0.0, maximum=1.0),
    "servo_chunk": Param(20, "-", "steps between servo updates", minimum=1, maximum=100000, kind="int"),
    "servo_tolerance": Param(0.01, "-", "relative normal stress error accepted at the end of confinement",
                             minimum=1e-5, maximum=0.5),
    "normal_stress_tolerance": Param(0.02, "-", "largest relative error of the mean normal stress during shear",
                                     minimum=1e-5, maximum=1.0),
    "normal_stress_max_error": Param(0.25, "-", "largest relative normal stress error of a single record during "
                                               "shear (the four times upscaled box has ~80 grains on the top "
                                               "plate: its force fluctuates)", minimum=1e-5, maximum=10.0),
    "settle_window": Param(1000, "-", "steps over which the top plate must have stopped", minimum=10, kind="int"),
    "settle_displacement": Param(0.005, "d50", "largest top plate movement over settle_window", minimum=1e-6,
                                 maximum=1.0),
    "unbalanced_tolerance": Param(0.02, "-", "unbalanced force ratio ending the confinement", minimum=1e-6,
                                  maximum=1.0),
    "quasi_static_inertial_number": Param(1e-2, "-", "largest median inertial number of a quasi-static shear "
                                                     "(mu(I) rises by about I / I0 ~ 3 % of mu at 1e-2)",
                                          minimum=1e-6, maximum=1.0),
    "quasi_static_unbalanced": Param(0.1, "-", "median unbalanced force above which a shear is not quasi-static",
                                     minimum=1e-6, maximum=10.0),
    "step_budget": Param(400000, "-", "step budget per stage (layer settling, confinement)", minimum=100,
                         kind="int"),
    "timestep_safety": Param(0.3, "-", "time step / Rayleigh time step of the smallest sphere (generation and "
                                       "confinement; shear with stiffness_timestep_safety 0)", minimum=0.01,
                             maximum=1.0),
    "stiffness_timestep_safety": Param(0.7, "-", "shear: time step / YADE's stiffness-based critical step "
                                                 "(GlobalStiffnessTimeStepper, normal, tangential and rolling "
                                                 "stiffness of every contact), never above the Rayleigh step; "
                                                 "0: timestep_safety x the Rayleigh step",
                                       minimum=0.0, maximum=1.0),
    "timestep_update_interval": Param(50, "-", "steps between two updates of the stiffness-based time step",
                                      minimum=1, maximum=100000, kind="int"),
    "rolling_refresh_steps": Param(200, "-", "interval between two refreshes of the per-contact rolling "
                                             "stiffness and plastic limit in shear, in steps of the confinement's "
                                             "time step (servo_chunk is counted the same way)",
                                   minimum=1, maximum=10 ** 9, kind="int"),
    "mass_scaling_quantile": Param(0.0, "%", "shear: the spheres whose critical time step (translation or "
                                             "rotation, by YADE's stiffness estimate) lies below this percentile "
                                             "of all spheres' steps are made heavier (mass and rotational inertia "
                                             "by the same factor) to reach it; 0: no mass scaling",
                                   minimum=0.0, maximum=50.0),
    "mass_scaling_max": Param(4.0, "-", "largest mass factor of one sphere under mass_scaling_quantile",
                              minimum=1.0, maximum=100.0),
    "mass_scaling_refresh": Param(10, "-", "the mass factors are recomputed every this many rolling refreshes "
                                           "(rolling_refresh_steps) from the contacts of the moment",
                                  minimum=1, maximum=10 ** 6, kind="int"),
    "prepare_damping": Param(0.3, "-", "local damping during generation and confinement (shear: the card's)",
                             minimum=0.0, maximum=0.99),
    "e_max": Param(0.74, "-", "maximum void ratio of the sand (laboratory)", minimum=0.0),
    "e_min": Param(0.44, "-", "minimum void ratio of the sand (laboratory)", minimum=0.0),
    "snapshots": Param(False, "-", "write micromechanics data (npz), VTK files and figures of the start and "
                                   "end of shear into <out>/micro/", kind="bool"),
    "velocity_window_mm": Param(0.5, "mm", "displacement window over which particle velocities are averaged",
                                minimum=0.01, maximum=10.0),
}

#: the four times upscaled material (~1,000 spheres) in the full box at I = 5e-3 (half the quasi-static limit):
#: one to two minutes per test on one core
QUICK = {"upscale": 4.0, "records": 50, "inertial_number": 5e-3}
PREPARATION_KEYS = ("box_length", "box_width", "lower_height", "upper_height", "box_scale", "upscale",
                    "fill_void_ratio", "max_particles", "layers", "generation_friction", "generation_young_factor",
                    "generation_gravity_factor", "cloud_solid_fraction", "generation_unbalanced", "timestep_safety",
                    "prepare_damping", "step_budget", "shear_displacement_mm")

SERIES = [{"normal_stress_kpa": 40.0}, {"normal_stress_kpa": 80.0}, {"normal_stress_kpa": 160.0}]
#: Table 1 (laboratory) and the paper's numbers used for comparison
PAPER = {"phi_deg": 35.0, "c_kpa": 8.0, "e_max": 0.74, "e_min": 0.44, "lab_void_ratio": 0.679,
         "specimen_c_void_ratio": 0.643, "specimen_a_void_ratio": 0.489, "specimen_b_void_ratio": 0.594,
         "final_void_ratio_160kpa_lab": 0.72, "final_void_ratio_160kpa_dem": 0.703,
         "table4": {"unscaled": {"minutes": 1903, "particles": 64944, "neighbors": 2754758},
                    "x2": {"minutes": 107, "particles": 8610, "neighbors": 100596},
                    "x4": {"minutes": 9.3, "particles": 845, "neighbors": 4033}}}


def label(params) -> str:
    tag = params.get("tag") or ""
    up = params.get("upscale", 1.0)
    return f"shear-{params['normal_stress_kpa']:g}kpa" + (f"-x{up:g}" if up != 1.0 else "") + (f"-{tag}" if tag else "")


def validate(card, params, source="<sand-shear>"):
    """Input rules beyond the schema (before any simulation)."""
    from . import refuse_bonds
    refuse_bonds(card, "sand-shear", source)


def simulate(card, params, seed, cache_dir=None, log=None, out_dir=None):
    from ..engine.sandshear import run_sand_shear
    validate(card, params)
    base = None
    if params.get("snapshots") and out_dir:
        micro_dir = os.path.join(out_dir, "micro")
        os.makedirs(micro_dir, exist_ok=True)
        base = os.path.join(micro_dir, label(params))
    out = run_sand_shear(card, params, seed, cache_dir=cache_dir, log=log, snapshot_base=base)
    if base:
        from ..post.sand_micro import analyse
        out["info"]["micromechanics"] = analyse(base + "-micro.npz", os.path.dirname(base), label(params))
    return out


def prepare(card, params, seed, cache_dir=None, log=None):
    from ..engine.sandshear import prepare as prep
    validate(card, params)
    _, _, info = prep(card, params, seed, cache_dir, log)
    return info


def to_curve(result):
    """Contract CSV curve (direct shear: kPa, mm, dilation positive)."""
    from ..measured import Curve
    p = result.spec.params
    s = result.series
    meta = {"experiment": NAME, "normal_stress_kpa": p["normal_stress_kpa"], "source": "simulated by yade-lab",
            "run_id": result.run_id, "seed": result.spec.seed, "upscale": p["upscale"],
            "box_length_mm": p["box_length"] * p["box_scale"] * 1e3, "box_width_mm": p["box_width"] * p["box_scale"] * 1e3,
            "void_ratio_at_shear_start": result.provenance.get("void_ratio_at_shear_start")}
    cols = {"shear_displacement_mm": s["shear_displacement"] * 1e3, "shear_stress_kpa": s["shear_stress"] / 1e3,
            "normal_displacement_mm": s["normal_displacement"] * 1e3}
    return Curve(kind=KIND, metadata=meta, columns=cols, source="")


def run_summary(result) -> dict:
    import numpy as np
    s = result.series
    p = result.spec.params
    prov = result.provenance
    tau = s["shear_stress"] / 1e3
    n = len(tau)
    i = int(np.argmax(tau))
    tail = s["shear_displacement"] >= 0.75 * s["shear_displacement"][-1]  # last quarter of the travel
    return {"label": label(p), "normal_stress_kpa": p["normal_stress_kpa"], "upscale": p["upscale"],
            "particles": prov.get("particles"),
            "peak_shear_stress_kpa": float(tau[i]), "displacement_at_peak_mm": float(s["shear_displacement"][i] * 1e3),
            "residual_shear_stress_kpa": float(np.mean(tau[tail])),
            "normal_displacement_end_mm": float(s["normal_displacement"][-1] * 1e3),
            "normal_stress_mean_kpa": float(np.mean(s["normal_stress"][1:] / 1e3)) if n > 1 else None,
            "void_ratio_at_shear_start": prov.get("void_ratio_at_shear_start"),
            "relative_density_at_shear_start": prov.get("relative_density_at_shear_start"),
            "void_ratio_end": prov.get("void_ratio_end")}


def series_summary(post: dict) -> dict:
    """Mohr-Coulomb envelopes of peak and residual (end-of-test) strength beside phi' = 35 deg, c' = 8 kPa."""
    ser = post.get("series", {}).get("direct_shear", {})
    out = {"laboratory": {"phi_deg": PAPER["phi_deg"], "c_kpa": PAPER["c_kpa"]}}
    for key, name in (("peak", "peak"), ("end", "residual")):
        entry = ser.get(key)
        if not entry:
            continue
        row = {"normal_stress_kpa": entry["normal_stress_kpa"], "shear_strength_kpa": entry["shear_strength_kpa"]}
        if "envelope" in entry:
            env = entry["envelope"]
            row.update(c_kpa=env.get("c_kpa"), phi_deg=env.get("phi_deg"), r2=env.get("r2"))
        if "envelope_through_origin" in entry:
            row["phi_through_origin_deg"] = entry["envelope_through_origin"].get("phi_deg")
        import math
        row["laboratory_strength_kpa"] = [PAPER["c_kpa"] + s * math.tan(math.radians(PAPER["phi_deg"]))
                                          for s in entry["normal_stress_kpa"]]
        out[f"mohr_coulomb_{name}"] = row
    return out




#: regression (yade_lab.regression): quick tier = one small 160 kPa test (36 mm box, x4 grains, 3 mm of shear);
#: reference tier = the paper's 60 mm box with four times upscaled grains (the paper's own x4 row of Table 4,
#: ~1,040 spheres), the three normal stresses at the default I = 2.5e-3, 8 mm of shear. The unscaled specimen
#: (66,500 spheres, ~6-7 h per test on one thread) and the x2 one (8,315 spheres, ~27-35 min per test) are
#: beyond a regression's budget here (docs/regression.md).
REGRESSION = {
    "quick": {"sets": {"box_scale": 0.6, "shear_displacement_mm": 3.0, "normal_stress_kpa": 160.0,
                       "inertial_number": 1e-2, "normal_stress_max_error": 0.35}},
    "full": {"sets": {"upscale": 4.0},
             "series": ["all_checks_ok", "mohr_coulomb_peak.phi_deg", "mohr_coulomb_peak.c_kpa",
                        "mohr_coulomb_residual.phi_deg", "mohr_coulomb_residual.c_kpa"],
             "curves": {"x": "shear_displacement_mm", "y": ["shear_stress_kpa", "normal_displacement_mm"],
                        "at": [0.5, 1.0, 2.0, 4.0, 7.5]}},
    "series": ["all_checks_ok"],
    "runs": ["peak_shear_stress_kpa", "residual_shear_stress_kpa", "void_ratio_at_shear_start",
             "normal_displacement_end_mm", "checks_ok"],
    "curves": {"x": "shear_displacement_mm", "y": ["shear_stress_kpa", "normal_displacement_mm"],
               "at": [0.5, 1.0, 2.0, 2.9]},
}
