"""True-triaxial tests at constant mean stress p and constant b on rockfill (seed 002, Sec. 3, Table 1).

A test: the frictionless prepared specimen (polydisperse 10-24 mm spheres, equal volume per size
interval, n(d) ~ d^-3) is loaded hydrostatically to p with the card's friction, then sheared with the
major principal strain (axis 1 = x) under strain control at a rate from the target inertial number and
the two other principal stresses under stress control, their goals recomputed every ``goal_period``
steps from the measured sigma_1 so that p and b stay constant (``stress_path_goals``). A series is the
paper's 6 mean stresses x 5 b values; every test of one p starts from the same cached specimen.
Engine: ``yade_lab.engine.truetriax`` (periodic cell with the lab's CellServo, or a walled box with
TriaxialStressController: parameter ``specimen``). Docs: docs/true-triaxial.md.

The stress-path arithmetic below is pure Python (no YADE) and unit-tested.
"""
from __future__ import annotations

import math

from ..spec import Param

NAME = "true-triaxial"
KIND = "true_triaxial"
DEFAULT_CARD = "materials/rockfill-seed002-table1.yaml"

PARAMS = {
    "mean_stress_kpa": Param(2400.0, "kPa", "mean stress p of hydrostatic loading and of the shear", minimum=1.0,
                             maximum=1e6),
    "b": Param(0.0, "-", "intermediate principal stress ratio b = (s2 - s3) / (s1 - s3) held during shear",
               minimum=0.0, maximum=1.0),
    "specimen": Param("periodic", "-", "boundary: periodic cell (the lab's CellServo, default) or walls (a walled "
                                       "box, TriaxialStressController with three independent axes, frictionless "
                                       "walls); docs/true-triaxial.md", kind="str", choices=("periodic", "walls")),
    "wall_stress_tolerance": Param(0.05, "-", "walled box: largest |wall stress - contact stress| / p during shear "
                                              "(check)", minimum=1e-4, maximum=1.0),
    "n_particles": Param(8927, "-", "number of particles (paper: 8,927)", minimum=20, maximum=2_000_000, kind="int"),
    "cloud_solid_fraction": Param(0.33, "-", "solid fraction of the initial random cloud", minimum=0.01, maximum=0.5),
    "prepare_kpa": Param(200.0, "kPa", "stress of the frictionless isotropic compression (the specimen's density "
                                       "is set here, as in the paper)", minimum=1.0, maximum=1e6),
    "major_strain_max": Param(0.07, "-", "major principal (log) strain at the end of shear", minimum=1e-4,
                              maximum=0.5),
    "inertial_number": Param(2.5e-3, "-", "target inertial number of the shear (rate = I / (d_mean sqrt(rho / p)))",
                             minimum=1e-6, maximum=0.1),
    "prepare_inertial_number": Param(2e-2, "-", "inertial number bounding the servo's strain rate in "
                                                 "preparation and hydrostatic loading", minimum=1e-6, maximum=0.5),
    "stress_axes_rate_factor": Param(5.0, "-", "largest strain rate of the two stress-controlled axes, in "
                                               "units of the axis-1 rate", minimum=1.0, maximum=100.0),
    "servo_tau_steps": Param(100.0, "-", "time constant of the cell servo in time steps (longer than the wave "
                                         "transit time across the cell)", minimum=5.0, maximum=1e6),
    "shear_tau_steps": Param(25.0, "-", "time constant of the cell servo during shear, in time steps", minimum=5.0,
                             maximum=1e6),
    "goal_period": Param(10, "-", "steps between updates of the shear's stress goals from the measured sigma_1 (the "
                                  "controller's update period in shear)", minimum=1, maximum=1000, kind="int"),
    "prepare_servo_period": Param(5, "-", "steps between cell servo updates in preparation and hydrostatic loading",
                                  minimum=1, maximum=1000, kind="int"),
    "records": Param(100, "-", "number of samples of the shear curve", minimum=5, maximum=100000, kind="int"),
    "servo_tolerance": Param(0.01, "-", "relative stress error accepted by the hydrostatic servo", minimum=1e-5,
                             maximum=0.5),
    "unbalanced_tolerance": Param(0.01, "-", "unbalanced force ratio for equilibrium after hydrostatic loading",
                                  minimum=1e-6, maximum=1.0),
    "prepare_unbalanced": Param(0.05, "-", "unbalanced force ratio ending the frictionless compression (a frictionless "
                                           "packing settles slowly; hydrostatic loading with friction follows). "
                                           "0.1 was measured at full size (session 6): 7,400 instead of 12,000 steps, "
                                           "but e 0.541 instead of 0.532 and phi 0.7-1.1 deg lower: not adopted",
                                minimum=1e-6, maximum=1.0),
    "servo_step_budget": Param(400000, "-", "step budget per servo stage", minimum=100, kind="int"),
    "p_tolerance": Param(0.04, "-", "largest relative deviation of p from its target during shear (check)",
                         minimum=1e-4, maximum=1.0),
    "b_tolerance": Param(0.05, "-", "largest deviation of b from its target during shear, once q > "
                                    "b_check_stress_ratio p (check)", minimum=1e-4, maximum=1.0),
    "b_check_stress_ratio": Param(0.3, "-", "q/p above which b is defined well enough to be checked",
                                  minimum=0.0, maximum=3.0),
    "quasi_static_unbalanced": Param(0.1, "-", "median unbalanced force above which a shear is flagged not "
                                               "quasi-static", minimum=1e-6, maximum=10.0),
    "timestep_safety": Param(0.3, "-", "time step as a fraction of sqrt(m_min / k_max)", minimum=0.01, maximum=1.0),
    "prepare_timestep_safety": Param(0.6, "-", "time step of the frictionless compression as a fraction of "
                                               "sqrt(m_min / k_max) (no friction, no rotation: normal springs only)",
                                     minimum=0.01, maximum=1.0),
    "prepare_damping": Param(0.5, "-", "local damping during preparation and hydrostatic loading only",
                             minimum=0.0, maximum=0.99),
    "crushing": Param(False, "-", "particle crushing: a sphere whose mean stress exceeds its strength splits into "
                                  "two fragments of half its volume (docs/true-triaxial.md)", kind="bool"),
    "crush_strength": Param(60e6, "Pa", "characteristic particle strength (mean stress of the grain, Weibull scale) at "
                                        "crush_reference_diameter: 4 x the Table 1 tensile strength of 15 MPa, "
                                        "set so that crushing is nil at 0.8 MPa and significant at 8 MPa "
                                        "(docs/true-triaxial.md)",
                            minimum=1.0, maximum=1e10),
    "crush_reference_diameter": Param(0.014, "m", "diameter of the characteristic strength", minimum=1e-4,
                                      maximum=1.0),
    "crush_weibull_modulus": Param(3.0, "-", "Weibull modulus m: strength scale ~ d^(-3/m), scatter "
                                             "(-ln U)^(1/m)", minimum=0.5, maximum=100.0),
    "crush_min_diameter": Param(0.007, "m", "comminution limit: no fragment smaller than this", minimum=1e-4,
                                maximum=1.0),
    "crush_growth_checks": Param(5, "-", "crushing checks over which fragments grow from half the parent's "
                                         "radius to their volume-conserving radius", minimum=1, maximum=1000,
                                 kind="int"),
    "crush_checks": Param(50, "-", "crushing checks over the shear", minimum=1, maximum=100000, kind="int"),
    "crush_max_fraction": Param(0.01, "-", "largest share of the particles broken at one check (the most "
                                           "overstressed first)", minimum=1e-5, maximum=1.0),
}

#: a ~600-particle cell that runs a test in well under a minute on one core
QUICK = {"n_particles": 600, "records": 50, "major_strain_max": 0.06}
#: test parameters that determine the prepared specimen hydrostatically loaded to p (the rest vary in a series)
PREPARATION_KEYS = ("specimen", "n_particles", "cloud_solid_fraction", "prepare_kpa", "prepare_inertial_number",
                    "servo_tolerance", "unbalanced_tolerance", "prepare_unbalanced", "servo_step_budget", "timestep_safety",
                    "prepare_timestep_safety", "prepare_damping", "servo_tau_steps", "prepare_servo_period",
                    "mean_stress_kpa")
#: the frictionless specimen itself does not depend on p
BASE_PREPARATION_KEYS = tuple(k for k in PREPARATION_KEYS if k != "mean_stress_kpa")

MEAN_STRESSES_KPA = (800.0, 1600.0, 2400.0, 3200.0, 4800.0, 8000.0)
B_VALUES = (0.0, 0.25, 0.5, 0.75, 1.0)
SERIES = [{"mean_stress_kpa": p, "b": b} for p in MEAN_STRESSES_KPA for b in B_VALUES]
QUICK_SERIES = [{"mean_stress_kpa": 2400.0, "b": 0.0}, {"mean_stress_kpa": 2400.0, "b": 1.0}]

#: the series-report numbers `make regression` compares at the reference p (the report's
#: ``by_mean_stress_kpa.<p>`` block): b_PS and Eqs. 7-8, the shape of phi(b), each criterion's parameter
#: calibrated at b = 0 and its RMSE of phi over b > 0, and the closest criterion (compared exactly)
_REGRESSION_CRITERION_PARAMS = {"drucker_prager": "M", "mohr_coulomb": "phi_deg", "matsuoka_nakai": "k2",
                                "lade_duncan": "k1"}


def _regression_series_keys(p_kpa):
    at = f"by_mean_stress_kpa.{p_kpa:g}"
    keys = [f"{at}.principal_strains.b_ps"] + [f"{at}.principal_strains.eq7_8.{k}" for k in ("A2", "A3", "C")]
    keys += [f"{at}.b_at_phi_max", f"{at}.phi_extension_minus_compression_deg"]
    for name, par in _REGRESSION_CRITERION_PARAMS.items():
        keys += [f"{at}.criteria.{name}.params.{par}", f"{at}.criteria.{name}.rmse_phi_deg_b_gt_0"]
    return keys + [f"{at}.closest_criterion", "all_checks_ok"]


#: what `make regression` compares (yade_lab/regression.py): a b sweep at 2.4 MPa from one prepared specimen,
#: quick = b 0, 0.5 and 1 on the small cell, full = the paper's five b at the paper's size (8,927 spheres);
#: the 30-test p x b sweep (Lade's m and eta across p) is `make true-triaxial`
REGRESSION = {
    "quick": {"sets": {}, "conditions": [{"mean_stress_kpa": 2400.0, "b": b} for b in (0.0, 0.5, 1.0)]},
    "full": {"sets": {}, "conditions": [{"mean_stress_kpa": 2400.0, "b": b} for b in B_VALUES]},
    "series": _regression_series_keys(2400.0),
    "runs": ["q_max_kpa", "major_strain_at_q_max", "phi_max_deg", "volumetric_strain_end", "void_ratio_start",
             "checks_ok"],
    "curves": {"x": "major_strain", "y": ["q_kpa", "volumetric_strain", "strain_2"], "at": [0.005, 0.01, 0.02, 0.04]},
}

#: the paper's reported numbers (Sec. 3.1, 4.1, 4.3)
PAPER = {"particles": 8927, "void_ratio": 0.48, "fabric_alpha": {"XY": 0.024, "YZ": 0.039, "ZX": 0.037},
         "b_ps": 0.355, "eq7_8": {"A2": -3.05, "A3": 3.11, "C": -0.06}, "closest_criterion": "lade_duncan",
         "phi_b_shape": "rises from b = 0 to b_PS = 0.355, keeps rising more slowly to a maximum near b = 0.68, "
                        "then falls slowly to b = 1; phi(1) slightly above phi(0) (Lade's first category)",
         "b_phi_max": 0.68}

#: Table 1 normal contact stiffness (N/m^3, stiffness per unit contact area) and its mapping to N/m
TABLE1_STIFFNESS_PER_AREA = 30e9


def contact_stiffness_from_table1(k_area=TABLE1_STIFFNESS_PER_AREA, d_mean=0.014118):
    """Card stiffness k_n (N/m) from Table 1's stiffness per unit area (N/m^3): k_area x pi (d_mean/2)^2,
    the area of the mean particle's cross-section standing for the FDEM contact area."""
    return k_area * math.pi * (0.5 * d_mean) ** 2


# --- stress path arithmetic (pure) ------------------------------------------------------------

def stress_path_goals(sigma1, p, b):
    """Goals (s2, s3) (Pa, compression positive) of the two stress-controlled axes for a measured sigma1,
    mean stress p and ratio b: s1 + s2 + s3 = 3p and s2 = s3 + b (s1 - s3), so
    s3 = (3p - (1 + b) s1) / (2 - b), s2 = b s1 + (1 - b) s3."""
    if not 0.0 <= b <= 1.0:
        raise ValueError(f"b must be in [0, 1], got {b}")
    s3 = (3.0 * p - (1.0 + b) * sigma1) / (2.0 - b)
    s2 = b * sigma1 + (1.0 - b) * s3
    return s2, s3


def path_feed_forward(rate1, b):
    """Compressive strain rates (1/s) of axes 1-3 for an isotropic elastic solid on the constant-p, constant-b
    path at axis-1 rate ``rate1``: no volume change (p constant) and deviatoric strain rates parallel to the
    deviatoric stress rates (2 - b, 2b - 1, -(1 + b)) / 3: (1, (2b - 1) / (2 - b), -(1 + b) / (2 - b)) rate1."""
    return (rate1, rate1 * (2.0 * b - 1.0) / (2.0 - b), -rate1 * (1.0 + b) / (2.0 - b))


def psd_bounds(d_mean, size_ratio):
    """(d_min, d_max) of the equal-volume-per-size-interval distribution n(d) ~ d^-3 on [d_min, s d_min]
    whose number mean is d_mean: mean = 2 d_min d_max / (d_min + d_max), so d_min = d_mean (1 + s) / (2 s)."""
    d_min = d_mean * (1.0 + size_ratio) / (2.0 * size_ratio)
    return d_min, d_min * size_ratio


def psd_mean_cube(d_min, d_max):
    """<d^3> (m^3) of n(d) ~ d^-3 on [d_min, d_max]: (d_max - d_min) / ((d_min^-2 - d_max^-2) / 2)."""
    if d_max <= d_min * (1 + 1e-12):
        return d_min ** 3
    return (d_max - d_min) / (0.5 * (d_min ** -2 - d_max ** -2))


def crush_strength_of(d, params, u):
    """Strength (Pa, mean stress) of a particle of diameter d with uniform random u in (0, 1):
    sigma_0 (d / d_0)^(-3/m) (-ln u)^(1/m) (Weibull with the size effect of McDowell and Bolton 1998)."""
    m = params["crush_weibull_modulus"]
    return params["crush_strength"] * (d / params["crush_reference_diameter"]) ** (-3.0 / m) * (-math.log(u)) ** (1.0 / m)


def fragment_radius(radius):
    """Radius of each of the two fragments of a sphere of ``radius`` with the same total volume: R 2^(-1/3)."""
    return radius * 2.0 ** (-1.0 / 3.0)


def check_stress_path(p_series, b_series, q_series, target_p, target_b, p_tol, b_tol, q_ratio):
    """The stress-path check of a shear: max |p/p0 - 1| over the shear and max |b - b0| where q > q_ratio p."""
    import numpy as np
    p = np.asarray(p_series, float)
    b = np.asarray(b_series, float)
    q = np.asarray(q_series, float)
    p_err = float(np.max(np.abs(p / target_p - 1.0))) if len(p) else 0.0
    mask = q > q_ratio * p
    b_err = float(np.max(np.abs(b[mask] - target_b))) if np.any(mask) else None
    return {"target_p_kpa": target_p / 1e3, "max_relative_p_error": p_err, "p_tolerance": p_tol,
            "target_b": target_b, "max_b_error": b_err, "b_tolerance": b_tol, "b_checked_points": int(np.sum(mask)),
            "b_check_stress_ratio": q_ratio,
            "ok": bool(p_err <= p_tol and (b_err is not None and b_err <= b_tol))}


# --- experiment interface ------------------------------------------------------------------------

def label(params) -> str:
    return f"p{params['mean_stress_kpa']:g}kpa-b{params['b']:g}"


def validate(card, params, source="<true-triaxial>"):
    """Input rules beyond the schema (before any simulation)."""
    from ..errors import LabInputError
    from . import refuse_bonds
    if params["crushing"] and card["particle_shape"] == "clump":
        raise LabInputError(source, "crushing", "crushing works on spheres only: use particle_shape: sphere")
    refuse_bonds(card, "true-triaxial", source)
    d_min, d_max = psd_bounds(card["diameter"], card["size_ratio"])
    if params["crushing"] and params["crush_min_diameter"] > d_max * 2 ** (-1 / 3):
        raise LabInputError(source, "crush_min_diameter", f"must be <= {d_max * 2 ** (-1 / 3):.4g} m (fragments of "
                                                          "the largest particle), or no particle can break")


def simulate(card, params, seed, cache_dir=None, log=None):
    validate(card, params)
    from ..engine.truetriax import run_true_triaxial
    return run_true_triaxial(card, params, seed, cache_dir=cache_dir, log=log)


def prepare(card, params, seed, cache_dir=None, log=None):
    """Build (and cache) the frictionless specimen and its state hydrostatically loaded to p."""
    validate(card, params)
    from ..engine.truetriax import prepare as prep
    return prep(card, params, seed, cache_dir, log)


def to_curve(result):
    """Contract CSV curve (kPa, strains compression positive; axis 1 = major, 2 = intermediate, 3 = minor)."""
    from ..measured import Curve
    p = result.spec.params
    s = result.series
    meta = {"experiment": NAME, "mean_stress_kpa": p["mean_stress_kpa"], "b": p["b"],
            "source": "simulated by yade-lab", "run_id": result.run_id, "seed": result.spec.seed,
            "strain_measure": "logarithmic, compression positive"}
    prep = result.provenance.get("preparation", {})
    for plane, v in (prep.get("fabric_frictionless") or {}).items():
        meta[f"fabric_alpha_{plane.lower()}"] = v["alpha"]
    if prep.get("void_ratio_frictionless") is not None:
        meta["void_ratio_prepared"] = prep["void_ratio_frictionless"]
    meta["void_ratio_at_shear_start"] = float(s["void_ratio"][0])
    cols = {"major_strain": s["strain_1"], "q_kpa": s["q"] / 1e3, "p_kpa": s["p"] / 1e3,
            "volumetric_strain": s["volumetric_strain"], "strain_2": s["strain_2"], "strain_3": s["strain_3"],
            "sigma_1_kpa": s["sigma_1"] / 1e3, "sigma_2_kpa": s["sigma_2"] / 1e3, "sigma_3_kpa": s["sigma_3"] / 1e3}
    return Curve(kind=KIND, metadata=meta, columns=cols, source="")


def run_summary(result) -> dict:
    import numpy as np
    s = result.series
    i = int(np.argmax(s["q"]))
    s1, s3 = s["sigma_1"][i], s["sigma_3"][i]
    out = {"label": label(result.spec.params), "q_max_kpa": float(s["q"][i] / 1e3),
           "major_strain_at_q_max": float(s["strain_1"][i]),
           "phi_max_deg": float(np.degrees(np.arcsin((s1 - s3) / (s1 + s3)))),
           "volumetric_strain_end": float(s["volumetric_strain"][-1]),
           "void_ratio_start": float(s["void_ratio"][0]), "void_ratio_end": float(s["void_ratio"][-1])}
    if "broken_particles" in s:
        out["broken_particles"] = float(s["broken_particles"][-1])
    return out


def series_summary(post: dict, out=None) -> dict:
    """Per mean stress: phi(b), criteria predictions from b = 0, Eqs. 7-8 and b_PS, M and lambda against
    Lode angle; across p: Lade's k1(p) with m and eta; the table beside the paper's numbers; plots in ``out``."""
    from .true_triaxial_report import series_report
    return series_report(post, out=out, paper=PAPER)


def params_for_condition(metadata: dict, source: str = "<measured>") -> dict:
    """Test parameters reproducing a measured true-triaxial test from its CSV metadata (p, b)."""
    from ..errors import LabInputError
    try:
        p = float(metadata["mean_stress_kpa"])
        b = float(metadata["b"])
    except (KeyError, TypeError, ValueError):
        raise LabInputError(source, "mean_stress_kpa", "a true-triaxial test needs mean_stress_kpa and b") from None
    if p <= 0 or not 0 <= b <= 1:
        raise LabInputError(source, "b", f"needs p > 0 kPa and b in [0, 1], got p = {p:g}, b = {b:g}")
    return {"mean_stress_kpa": p, "b": b}
