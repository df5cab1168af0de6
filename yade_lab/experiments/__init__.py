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

#: experiments whose engine forms parallel bonds (the clay triaxial engine's BondBook); the others run
#: cohesionless and refuse a card with bonds (``refuse_bonds``), and the diagnosis offers bond_cohesion only here
BONDED_EXPERIMENTS = ("clay-triaxial",)


def refuse_bonds(card, experiment: str, source: str) -> None:
    """Input rule of a cohesionless engine: a card with ``bond_strength`` > 0 is an error (it would run unbonded)."""
    if card["bond_strength"] > 0:
        raise LabInputError(source, "bond_strength", f"the {experiment} engine forms no bonds (only "
                                                     f"{', '.join(BONDED_EXPERIMENTS)} does): must be 0")


def get_experiment(name: str):
    if name not in EXPERIMENTS:
        raise LabInputError("<command line>", "experiment",
                            f"unknown experiment {name!r} (known: {', '.join(EXPERIMENTS)})")
    return importlib.import_module(EXPERIMENTS[name])
