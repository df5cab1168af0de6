"""Documented defaults of the calibration, in one place.

* ``DEFAULT_PARAMETERS``: which card parameters a calibration fits when the case does not say,
  per (contact model, experiment), following the seed papers' calibrations: the clay's friction
  and bond strength (the paper tunes friction / stiffness to the critical state and the bond to
  the peak), the rockfill's stiffness, friction and rolling resistance.
* ``DEFAULT_BOUNDS``: bounds and scale of each calibratable card key (``PHYSICAL_KEYS``); a
  ``log`` scale is used for keys spanning decades (stiffnesses, bond strength), so the optimiser
  and the Morris screening move in log10 of the value.
* ``DEFAULT_WEIGHTS``: weight of each objective feature (see ``objective.py``).
* per-experiment axes: the column of the loading axis, of the stress and of the volumetric
  response in the contract CSV, and the test parameter holding the end of the loading axis.
"""
from __future__ import annotations

#: key -> (lower, upper, scale)
DEFAULT_BOUNDS = {
    "stiffness": (1.0e4, 1.0e6, "log"),          # N/m
    "stiffness_ratio": (0.1, 1.0, "linear"),      # -
    "friction": (0.05, 1.0, "linear"),            # -
    "bond_strength": (2.0e4, 2.0e6, "log"),       # Pa
    "bond_stiffness": (1.0e7, 1.0e11, "log"),     # Pa/m
    "rolling_resistance": (0.0, 0.6, "linear"),   # -
    "wall_friction": (0.0, 0.5, "linear"),        # -
    "damping": (0.0, 0.8, "linear"),              # -
}

#: (contact model, experiment) -> card keys fitted by default
DEFAULT_PARAMETERS = {
    ("linear", "clay-triaxial"): ("friction", "bond_strength"),
    ("linear", "rockfill-shear"): ("stiffness", "friction", "rolling_resistance"),
    ("linear", "sand-shear"): ("friction", "rolling_resistance"),
    ("linear", "true-triaxial"): ("friction", "rolling_resistance"),
}
#: fallback for an experiment not listed above
FALLBACK_PARAMETERS = ("friction",)

#: feature -> default weight (objective.py documents each feature)
DEFAULT_WEIGHTS = {
    "stiffness": 0.5,        # secant stiffness at a small strain
    "peak": 1.0,             # peak strength
    "strain_at_peak": 0.5,   # strain at the peak (only where the measured curve has a peak)
    "end": 1.0,              # large-strain / critical (end-of-test) strength
    "volumetric": 0.5,       # volumetric strain, dilation or p' (undrained) at the end
    "points": 1.0,           # sparse data: the given points only
    "curve": 0.5,            # whole-curve RMS error
    "phi_peak": 1.0,         # series: peak friction angle from the q-p' line (triaxial)
    "phi_cs": 1.0,           # series: critical-state friction angle from the q-p' line (triaxial)
    "mc_phi": 0.5,           # series: Mohr-Coulomb friction angle (direct shear)
    "mc_c": 0.25,            # series: Mohr-Coulomb cohesion (direct shear)
}

#: experiment kind -> columns of the contract CSV the features read
AXES = {
    "triaxial": {"x": ("axial_strain",), "y": "q_kpa", "volumetric": ("volumetric_strain",)},
    "direct_shear": {"x": ("shear_strain", "shear_displacement_mm"), "y": "shear_stress_kpa",
                     "volumetric": ("normal_displacement_mm",)},
    "true_triaxial": {"x": ("major_strain",), "y": "q_kpa", "volumetric": ("volumetric_strain",)},
}

#: experiment -> (test parameter holding the end of the loading axis, contract column it ends)
STRAIN_END = {
    "clay-triaxial": ("axial_strain_max", "axial_strain"),
    "rockfill-shear": ("shear_strain_max", "shear_strain"),
    "sand-shear": ("shear_strain_max", "shear_strain"),
}

#: optimiser defaults (optimize.py)
DEFAULT_BUDGET = 24            # parameter points the optimiser may evaluate (noise seeds not included)
DEFAULT_NOISE_SEEDS = 2        # extra packing seeds at the calibrated point: seed+1, seed+2
DEFAULT_TOLERANCE = 0.0        # stop early when the objective falls to this value
DEFAULT_RESTARTS = 2           # restarts of a local search converged above 4 x tolerance (optimize.py, step 5)


def default_parameters(contact_model: str, experiment: str) -> tuple:
    return DEFAULT_PARAMETERS.get((contact_model, experiment), FALLBACK_PARAMETERS)
