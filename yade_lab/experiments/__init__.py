"""Experiment registry: name on the command line -> module with PARAMS, QUICK, series() and simulate()."""
from __future__ import annotations

import importlib

from ..errors import LabInputError

EXPERIMENTS = {
    "clay-triaxial": "yade_lab.experiments.clay_triaxial",
    "rockfill-shear": "yade_lab.experiments.rockfill_shear",
    "sand-shear": "yade_lab.experiments.sand_shear",
    "true-triaxial": "yade_lab.experiments.true_triaxial",
}


def get_experiment(name: str):
    if name not in EXPERIMENTS:
        raise LabInputError("<command line>", "experiment",
                            f"unknown experiment {name!r} (known: {', '.join(EXPERIMENTS)})")
    return importlib.import_module(EXPERIMENTS[name])
