"""Large-scale direct shear test on rockfill (seed 000, section 3, Tables 3-4).

A series is the paper's three normal stresses (50, 75, 100 kPa) on one gravity-deposited specimen:
compression by the servo-controlled top disk, then shear of the lower half to 5 % shear strain
(30 mm on the 600 mm box). Headline numbers: the shear strength at 5 % shear strain beside the
measured (Alfaro et al. 2009) and the paper's simulated (PFC) values of Table 4, and the
Mohr-Coulomb envelope (c, phi) of the three tests. Engine: ``yade_lab.engine.directshear``.
"""
from __future__ import annotations

from ..spec import Param

NAME = "rockfill-shear"
KIND = "direct_shear"
DEFAULT_CARD = "materials/rockfill-seed000-table3.yaml"

PARAMS = {
    "tag": Param("", "-", "optional name appended to the run's label (keeps the CSVs of a sensitivity table "
                          "at one normal stress apart)", kind="str"),
    "normal_stress_kpa": Param(75.0, "kPa", "normal stress held by the top disk", minimum=1e-3, maximum=1e5),
    "n_particles": Param(8317, "-", "number of spheres (paper: 8,317)", minimum=20, maximum=2_000_000, kind="int"),
    "reference_particles": Param(8317, "-", "particle count of the paper's full box (used to match a "
                                            "bulk_density card)", minimum=1, kind="int"),
    "box_diameter": Param(0.6, "m", "shear box diameter (paper 600 mm)", minimum=1e-3),
    "upper_height": Param(0.15, "m", "upper ring height (paper 150 mm)", minimum=1e-3),
    "lower_height": Param(0.27, "m", "lower ring height (paper 270 mm)", minimum=1e-3),
    "box_scale": Param(1.0, "-", "scale factor of diameter and ring heights (sphere size unchanged)",
                       minimum=0.05, maximum=10.0),
    "shear_strain_max": Param(0.05, "-", "shear strain (displacement / diameter) at the end of shear",
                              minimum=1e-4, maximum=0.3),
    "inertial_number": Param(1e-3, "-", "target inertial number of the shear stage", minimum=1e-6, maximum=0.1),
    "shear_band_thickness": Param(10.0, "d", "shear band thickness in particle diameters: the length scale "
                                             "turning the inertial number's shear rate into a box velocity",
                                  minimum=1.0, maximum=1000.0),
    "prepare_inertial_number": Param(1e-2, "-", "inertial number bounding the top disk's servo speed "
                                                "(rate x specimen height)", minimum=1e-6, maximum=0.5),
    "records": Param(100, "-", "number of samples of the shear curve", minimum=5, maximum=100000, kind="int"),
    "servo_tolerance": Param(0.01, "-", "relative normal stress error accepted at the end of compression",
                             minimum=1e-5, maximum=0.5),
    "normal_stress_tolerance": Param(0.05, "-", "largest relative normal stress error accepted during shear",
                                     minimum=1e-5, maximum=1.0),
    "servo_gain": Param(0.3, "-", "fraction of the force error the servo removes per chunk (against the "
                                  "stiffness of the top disk's contacts)", minimum=1e-3, maximum=1.0),
    "servo_integral": Param(0.1, "-", "integral gain of the servo (fraction of the proportional velocity "
                                      "accumulated per chunk)", minimum=0.0, maximum=1.0),
    "servo_chunk": Param(20, "-", "steps between servo updates", minimum=1, maximum=100000, kind="int"),
    "settle_window": Param(1000, "-", "steps over which the top disk must have stopped (1,000 steps = 0.08 s at "
                                      "full size: with settle_displacement 0.002 d a creep rate below 1.2 % of "
                                      "the 75 kPa shear velocity; the creep decays with ~840 steps, so the "
                                      "settlement still to come is ~0.002 d; 2,000 until 2026-12-15)",
                           minimum=10, kind="int"),
    "settle_displacement": Param(0.002, "d", "largest top disk movement over settle_window, in particle "
                                             "diameters", minimum=1e-6, maximum=1.0),
    "unbalanced_tolerance": Param(0.02, "-", "unbalanced force ratio for equilibrium at the end of compression",
                                  minimum=1e-6, maximum=1.0),
    "deposition_kinetic_ratio": Param(1e-3, "-", "gravity deposition ends when the kinetic energy is below this "
                                                 "share of the potential energy the cloud released by falling (the "
                                                 "compression that follows settles the specimen)",
                                      minimum=1e-9, maximum=1.0),
    "deposition_unbalanced": Param(1.0, "-", "optional second bound ending the deposition: unbalanced force ratio "
                                             "(1 = not used)", minimum=1e-6, maximum=1.0),
    "quasi_static_unbalanced": Param(0.1, "-", "median unbalanced force above which a shear is flagged not "
                                               "quasi-static", minimum=1e-6, maximum=10.0),
    "servo_step_budget": Param(400000, "-", "step budget per stage (deposition, compression)", minimum=100,
                               kind="int"),
    "cloud_solid_fraction": Param(0.25, "-", "solid fraction of the random cloud before deposition",
                                  minimum=0.01, maximum=0.5),
    "deposition_friction": Param(0.1, "-", "inter-particle friction during gravity deposition (no rolling "
                                           "resistance): the specimen does not depend on the card's friction; with "
                                           "0.1 the paper's 8,317 spheres fill its 600 x 420 mm box (porosity "
                                           "0.427) to 0.43 m once compressed (measured porosity 0.439-0.446 at "
                                           "100-50 kPa; 1.0: 0.52 deposited)",
                                 minimum=0.0, maximum=100.0),
    "timestep_safety": Param(0.3, "-", "time step as a fraction of sqrt(m / k_max) (kept at 0.3 = 0.61 x YADE's "
                                       "PWaveTimeStep for ks = kn with rotations; not raised for speed); above 1 "
                                       "the run stops with cause timestep_beyond_stable", minimum=0.01, maximum=10.0),
    "checkpoint_every": Param(0.5, "-", "share of the shear between checkpoints (resume after a kill; one more "
                                        "at the start of shear); each costs one uncompressed save and reload",
                              minimum=0.01, maximum=1.0),
    "allow_unstable_timestep": Param(False, "-", "fault injection only: run even with timestep_safety > 1",
                                     kind="bool"),
    "prepare_damping": Param(0.3, "-", "local damping during deposition and compression only (a numerical "
                                       "device to reach equilibrium; shear uses the card's damping)",
                             minimum=0.0, maximum=0.99),
    "consolidation_stages_kpa": Param((0.0,), "kPa", "normal stresses the compression passes through on its way "
                                      "to normal_stress_kpa (those below it, in increasing order: monotonic "
                                      "loading); each stage's end state is cached, so a test sharing a stage with "
                                      "another starts from it (0 = none: compressed straight from the deposit)",
                                      minimum=0.0, maximum=1e5, kind="floats"),
}

#: a ~1,000-sphere box (half size) that runs in about a minute on one core
QUICK = {"box_scale": 0.5, "n_particles": 1040, "records": 60}
#: test parameters that determine the deposited specimen (the rest vary within a series)
PREPARATION_KEYS = ("n_particles", "reference_particles", "box_diameter", "upper_height", "lower_height",
                    "box_scale", "cloud_solid_fraction", "deposition_friction", "timestep_safety",
                    "prepare_damping", "deposition_unbalanced", "deposition_kinetic_ratio", "servo_step_budget",
                    "allow_unstable_timestep")

#: the 75-kPa test is compressed through the 50-kPa state (cached by whichever test reaches it first), the 100-kPa
#: test straight from the deposit: on two workers the chains deposit -> 50 -> 75 and deposit -> 100 -> (50 from
#: the cache) run side by side (docs/rockfill.md, "Speed")
SERIES = [{"normal_stress_kpa": 50.0}, {"normal_stress_kpa": 75.0, "consolidation_stages_kpa": (50.0,)},
          {"normal_stress_kpa": 100.0}]
#: Table 4: shear strength (kPa) at 5 % shear strain
PAPER = {"normal_stress_kpa": [50.0, 75.0, 100.0],
         "measured_kpa": [61.0, 70.2, 87.6],
         "simulated_pfc_kpa": [55.0, 68.8, 85.5]}


def label(params) -> str:
    tag = params.get("tag") or ""
    return f"shear-{params['normal_stress_kpa']:g}kpa" + (f"-{tag}" if tag else "")


def validate(card, params, source="<rockfill-shear>"):
    """Input rules beyond the schema (before any simulation)."""
    from . import refuse_bonds
    refuse_bonds(card, "rockfill-shear", source)


def simulate(card, params, seed, cache_dir=None, log=None, checkpoint_dir=None):
    from ..engine.directshear import run_direct_shear
    validate(card, params)
    return run_direct_shear(card, params, seed, cache_dir=cache_dir, log=log, checkpoint_dir=checkpoint_dir)


def prepare(card, params, seed, cache_dir=None, log=None):
    """Deposit (and cache) the specimen every test of a series starts from."""
    from ..engine.directshear import prepare as prep
    validate(card, params)
    _, info = prep(card, params, seed, cache_dir, log)
    return info


def run_order(specs):
    """Order of a batch's runs: first the test with the longest compression path (it computes and caches its
    stages), then the tests that share none of its stresses (they run beside it), then those that do (they find
    the stages cached). The series on two workers: 75 kPa (deposit -> 50 -> 75) on one, 100 kPa then 50 kPa
    (the 50-kPa state cached by the first) on the other."""
    from ..engine.directshear import compression_path
    specs = list(specs)
    if len(specs) < 2:
        return specs
    paths = [compression_path(s.params) for s in specs]
    first = max(range(len(specs)), key=lambda i: len(paths[i]))
    shared = set(paths[first])

    def rank(i):
        return 0 if i == first else (2 if set(paths[i]) <= shared else 1)
    return [specs[i] for i in sorted(range(len(specs)), key=rank)]


def to_curve(result):
    """Contract CSV curve (direct shear: kPa, mm, dilation positive)."""
    from ..measured import Curve
    p = result.spec.params
    s = result.series
    meta = {"experiment": NAME, "normal_stress_kpa": p["normal_stress_kpa"], "source": "simulated by yade-lab",
            "run_id": result.run_id, "seed": result.spec.seed,
            "box_diameter_mm": p["box_diameter"] * p["box_scale"] * 1e3}
    cols = {"shear_strain": s["shear_strain"], "shear_displacement_mm": s["shear_displacement"] * 1e3,
            "shear_stress_kpa": s["shear_stress"] / 1e3, "normal_displacement_mm": s["normal_displacement"] * 1e3}
    return Curve(kind=KIND, metadata=meta, columns=cols, source="")


def _at(x, y, x0):
    import numpy as np
    if len(x) == 0 or x[-1] < x0 - 1e-9:
        return None
    return float(np.interp(x0, x, y))


def run_summary(result) -> dict:
    import numpy as np
    s = result.series
    p = result.spec.params
    tau = s["shear_stress"] / 1e3
    n = len(tau)
    i = int(np.argmax(tau))
    t5 = _at(s["shear_strain"], tau, 0.05)
    out = {"label": label(p), "normal_stress_kpa": p["normal_stress_kpa"],
           "shear_stress_max_kpa": float(tau[i]), "shear_strain_at_max": float(s["shear_strain"][i]),
           "shear_stress_end_kpa": float(np.mean(tau[-max(1, n // 10):])),
           "normal_displacement_end_mm": float(s["normal_displacement"][-1] * 1e3),
           "normal_stress_mean_kpa": float(np.mean(s["normal_stress"][1:] / 1e3)) if n > 1 else None}
    if t5 is not None:
        out["shear_stress_at_5pct_kpa"] = t5
    return out


def series_summary(post: dict) -> dict:
    """Strength at 5 % shear strain beside Table 4, and the Mohr-Coulomb envelope."""
    ser = post.get("series", {}).get("direct_shear", {})
    out = {}
    entry = ser.get("at_5pct") or ser.get("end")
    if not entry:
        return out
    out["strength_basis"] = "at 5 % shear strain" if "at_5pct" in ser else "end of test"
    if "envelope" in entry:
        env = entry["envelope"]
        out["mohr_coulomb"] = {"c_kpa": env.get("c_kpa"), "phi_deg": env.get("phi_deg"), "r2": env.get("r2")}
    if "envelope_through_origin" in entry:
        out["mohr_coulomb_through_origin_phi_deg"] = entry["envelope_through_origin"].get("phi_deg")
    table = []
    for sn, tau in zip(entry["normal_stress_kpa"], entry["shear_strength_kpa"]):
        row = {"normal_stress_kpa": sn, "lab_kpa": round(tau, 2)}
        for j, ref in enumerate(PAPER["normal_stress_kpa"]):
            if abs(ref - sn) < 1e-6:
                m, sim = PAPER["measured_kpa"][j], PAPER["simulated_pfc_kpa"][j]
                row.update(measured_kpa=m, paper_pfc_kpa=sim,
                           lab_relative_error=round((tau - m) / m, 4), paper_relative_error=round((sim - m) / m, 4))
        table.append(row)
    out["table"] = table
    # the paper's envelopes, for comparison
    from ..post.shear import mohr_coulomb_envelope
    import numpy as np
    sn = np.array(PAPER["normal_stress_kpa"]) * 1e3
    for key in ("measured", "simulated_pfc"):
        env = mohr_coulomb_envelope(sn, np.array(PAPER[f"{key}_kpa"]) * 1e3)
        out[f"paper_{key}_mohr_coulomb"] = {"c_kpa": env["c_pa"] / 1e3, "phi_deg": env["phi_deg"]}
    return out


def params_for_condition(metadata: dict, source: str = "<measured>") -> dict:
    """Test parameters reproducing a measured direct shear test from its CSV metadata (normal stress)."""
    from ..errors import LabInputError
    try:
        normal = float(metadata["normal_stress_kpa"])
    except (KeyError, TypeError, ValueError):
        raise LabInputError(source, "normal_stress_kpa", "a direct shear test needs its normal stress in kPa") from None
    if normal <= 0:
        raise LabInputError(source, "normal_stress_kpa", f"must be > 0 kPa, got {normal:g}")
    return {"normal_stress_kpa": normal}
