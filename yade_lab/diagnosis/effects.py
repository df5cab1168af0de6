"""The registry of physical effects the lab can add to a material card.

Each effect is a set of card keys that are *off* in a card without it (rolling resistance 0, no
bonds, spherical particles) and that the engine implements for real. An effect documents:

* the parameters it adds: card key, bounds and scale for the calibration, the *probe* value (the
  small-to-moderate value at which the workflow measures the effect's signature by simulation) and
  whether the recalibration frees it (``free``) or holds it at its documented start value;
* its *expected* signature on the response regions, in words. This is documentation for the
  engineer reading the report only: the ranking never reads it, it uses the signature the
  workflow computes by simulation around the calibrated model (``workflow.py``).

Probe and start values may depend on the card (a bond as stiff as the contact) and on the measured
data's stress level (a bond strength of the order of the confining stress), never on how the data
were produced.

The effect parameter's estimate from the ranking (the best non-negative step along the signature,
``workflow.score_candidate``) is ``off + alpha * (probe - off)`` for each free parameter, clipped to
its bounds and to ``ALPHA_MAX`` probe steps: it is the start value of the recalibration.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..cards import SCHEMA
from ..experiments import BONDED_EXPERIMENTS

#: the linear extrapolation of a signature is trusted at most this many probe steps
ALPHA_MAX = 4.0


@dataclass(frozen=True)
class EffectParameter:
    """One card key an effect adds."""

    name: str
    unit: str
    lower: float
    upper: float
    scale: str                 # linear | log (the calibration's unit box)
    off: float                 # the value that switches the effect off (the card without it)
    probe: object              # number, or callable(card, measured) -> number
    start: object = None       # number or callable; None: from the ranking's estimate
    free: bool = True          # calibrated together with the existing parameters
    doc: str = ""

    def probe_value(self, card, measured) -> float:
        return float(self.probe(card, measured) if callable(self.probe) else self.probe)

    def start_value(self, card, measured):
        if self.start is None:
            return None
        return float(self.start(card, measured) if callable(self.start) else self.start)

    def clip(self, value: float) -> float:
        return float(min(self.upper, max(self.lower, value)))

    def to_dict(self, card=None, measured=None) -> dict:
        d = {"name": self.name, "unit": self.unit, "bounds": [self.lower, self.upper], "scale": self.scale,
             "off": self.off, "free": self.free, "doc": self.doc}
        if card is not None:
            d["probe"] = self.probe_value(card, measured or [])
            s = self.start_value(card, measured or [])
            if s is not None:
                d["start"] = s
        return d


@dataclass(frozen=True)
class Effect:
    name: str
    title: str
    physics: str
    parameters: tuple
    switch: dict = field(default_factory=dict)   # non-numeric card values that switch the effect on
    off_switch: dict = field(default_factory=dict)
    expected_signature: str = ""
    required_keys: tuple = ()
    experiments: tuple = ()                      # experiments whose engine implements it (empty: all)

    def supports(self, experiment: str) -> bool:
        return not self.experiments or experiment in self.experiments

    @property
    def available(self) -> bool:
        """The lab's card schema has this effect's keys (the engine implements it)."""
        return all(k in SCHEMA for k in self.required_keys or [p.name for p in self.parameters])

    def is_on(self, card) -> bool:
        for k, v in self.off_switch.items():
            if card.get(k) is not None and card.get(k) != v:
                return True
        if self.off_switch:
            return False
        return any(float(card.get(p.name, p.off) or 0.0) != p.off for p in self.parameters if p.free)

    def is_off_at(self, values: dict) -> bool:
        """True when a recalibration left every free parameter of the effect at its off value (or, where
        the off value lies below the calibration box, at the box's lower bound): the effect is then not
        in the model, and whatever that recalibration gained came from the existing parameters."""
        free = [p for p in self.parameters if p.free and p.name in values]
        if not free:
            return False
        for p in free:
            v = float(values[p.name])
            if v == p.off:
                continue
            if p.off < p.lower and v <= p.lower * (1 + 1e-6):
                continue
            if p.off == p.lower and abs(v - p.off) <= 1e-6 * (p.upper - p.lower):
                continue
            return False
        return True

    def probe_values(self, card, measured) -> dict:
        """Card values switching the effect on at its probe level (the signature run)."""
        vals = dict(self.switch)
        vals.update({p.name: p.probe_value(card, measured) for p in self.parameters})
        return vals

    def on_values(self, card, measured, alpha: float | None = None) -> dict:
        """Card values of the effect at ``alpha`` probe steps (start of the recalibration)."""
        vals = dict(self.switch)
        for p in self.parameters:
            start = p.start_value(card, measured)
            probe = p.probe_value(card, measured)
            if not p.free and start is not None:
                vals[p.name] = start
            elif alpha is None:
                vals[p.name] = start if start is not None else probe
            else:
                a = min(ALPHA_MAX, max(0.0, alpha))
                if p.scale == "log" and p.off <= 0:
                    v = a * probe  # off = 0: linear in the value itself
                else:
                    v = p.off + a * (probe - p.off)
                vals[p.name] = p.clip(v if v > 0 or p.scale != "log" else p.lower)
        return vals

    def off_values(self) -> dict:
        vals = dict(self.off_switch)
        vals.update({p.name: p.off for p in self.parameters})
        return vals

    def to_dict(self, card=None, measured=None) -> dict:
        return {"name": self.name, "title": self.title, "physics": self.physics,
                "experiments": list(self.experiments) or "all",
                "parameters": [p.to_dict(card, measured) for p in self.parameters],
                "switch": self.switch, "expected_signature": self.expected_signature, "available": self.available}


# --- probe / start helpers ----------------------------------------------------------------------------

def _stress_level_pa(measured) -> float:
    """Mean confining / normal / mean stress of the measured conditions (Pa); 100 kPa if unknown."""
    from .regions import stress_level
    vals = [stress_level(c) for c in measured or []]
    vals = [v for v in vals if math.isfinite(v) and v > 0]
    return 1e3 * (sum(vals) / len(vals) if vals else 100.0)


def bond_strength_probe(card, measured) -> float:
    """Half the mean stress level of the data: a bond that matters but does not dominate."""
    return float(f"{0.5 * _stress_level_pa(measured):.3g}")


def bond_stiffness_default(card, measured) -> float:
    """k_n / (pi R^2): a bond disk as stiff per unit area as the particle contact."""
    r = 0.5 * float(card["diameter"])
    return float(f"{float(card['stiffness']) / (math.pi * r * r):.3g}")


EFFECTS = {
    "rolling_resistance": Effect(
        name="rolling_resistance",
        title="rolling resistance (grain shape and angularity)",
        physics="A contact moment up to mu_r * Rbar * Fn resists the relative rolling of two spheres, standing "
                "in for the interlocking of angular, non-spherical grains (PFC's rolling-resistance linear model; "
                "docs/material-cards.md).",
        parameters=(EffectParameter("rolling_resistance", "-", 0.0, 0.6, "linear", off=0.0, probe=0.1,
                                    doc="rolling-resistance coefficient mu_r"),),
        expected_signature="Raises the large-strain (critical) strength and the peak, roughly in proportion to "
                           "the confining stress (a steeper strength line, no intercept), makes the specimen "
                           "dilate more; hardly changes the small-strain stiffness (the paper: 'increases the "
                           "end shear strength but does not significantly affect the material shear "
                           "stiffness').",
    ),
    "bond_cohesion": Effect(
        name="bond_cohesion",
        title="bond cohesion (bonding, cementation)",
        physics="Parallel bonds of tensile = cohesive strength sigma_c and stiffness k_b per unit area on the "
                "contacts present before shear, removed when they break (PFC's linear parallel-bond model; "
                "docs/material-cards.md).",
        parameters=(
            EffectParameter("bond_strength", "Pa", 2.0e4, 2.0e6, "log", off=0.0, probe=bond_strength_probe,
                            doc="bond strength sigma_c; probe: half the mean confining / normal stress of the data"),
            EffectParameter("bond_stiffness", "Pa/m", 1.0e7, 1.0e11, "log", off=0.0, probe=bond_stiffness_default,
                            start=bond_stiffness_default, free=False,
                            doc="bond stiffness per unit area, held at k_n / (pi R^2) (a bond disk as stiff as "
                                "the contact): the end strengths and the peak do not identify it apart from "
                                "sigma_c on a small budget"),
        ),
        expected_signature="Adds a strength that does not grow with the confining stress (an intercept of the "
                           "strength line, a cohesion), most at the peak and at small strains: a stiffer start, "
                           "a higher and earlier peak, brittle post-peak softening as the bonds break, and less "
                           "of it at large strains; in undrained tests a higher p' path.",
        # only where the engine forms bonds: the other engines refuse bonded cards (signature exactly 0 in the
        # session-6 Table 4 diagnosis, before they did)
        experiments=BONDED_EXPERIMENTS,
    ),
    "particle_shape": Effect(
        name="particle_shape",
        title="irregular particle shape (two-sphere clumps)",
        physics="Every particle a rigid dyad of two equal overlapping spheres of length/width "
                "clump_aspect_ratio, keeping the particle's volume: real interlocking of elongated grains "
                "instead of a rolling moment.",
        parameters=(EffectParameter("clump_aspect_ratio", "-", 1.05, 2.0, "linear", off=1.0, probe=1.3,
                                    doc="length / width of a particle (1 = sphere)"),),
        switch={"particle_shape": "clump"},
        off_switch={"particle_shape": "sphere"},
        required_keys=("particle_shape", "clump_aspect_ratio"),
        experiments=("clay-triaxial",),   # the triaxial engine builds clumps; the direct shear engine not yet
        expected_signature="Like rolling resistance it raises the friction angle (peak and large-strain "
                           "strength in proportion to the confining stress) and the dilatancy, through "
                           "interlocking rather than a contact moment; it also changes the packing (porosity, "
                           "coordination) and so can stiffen or soften the small-strain response.",
    ),
}


def available_effects() -> list:
    return [e for e in EFFECTS.values() if e.available]


def get_effect(name: str) -> Effect:
    if name not in EFFECTS:
        raise KeyError(f"unknown effect {name!r} (known: {', '.join(EFFECTS)})")
    return EFFECTS[name]


def effect_parameter_names() -> set:
    return {p.name for e in EFFECTS.values() for p in e.parameters}


def off_effects(card, experiment: str | None = None) -> list:
    """Available effects that are off in ``card`` (and that ``experiment``'s engine implements): the candidates."""
    return [e for e in available_effects() if not e.is_on(card) and (experiment is None or e.supports(experiment))]
