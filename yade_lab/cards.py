"""Material cards: the micro-parameters of a DEM material, in the papers' units.

A card is a small YAML file (loaded with ``yaml.safe_load``)::

    card: 1                     # format version
    name: clay, seed 000 Table 1
    contact_model: linear       # linear spring contact (PFC "linear"), see docs/material-cards.md
    stiffness: 3.5e4            # N/m, particle normal stiffness k_n (PFC k)
    stiffness_ratio: 1.0        # -, k_s / k_n
    friction: 0.15              # -, inter-particle friction coefficient mu
    bond_strength: 1.1e5        # Pa, parallel-bond tensile = cohesive strength (0: no bonds)
    bond_stiffness: 1.0e9       # Pa/m, parallel-bond stiffness per unit area
    rolling_resistance: 0.0     # -, rolling-resistance coefficient mu_r (0: none)
    wall_friction: 0.0          # -, friction of the boundary walls
    diameter: 0.005             # m, particle diameter (uniform); or size_distribution
    bulk_density: 1900          # kg/m3, measured bulk density, particle density matched to it
    damping: 0.2                # -, YADE local non-viscous damping

Every key is checked against ``SCHEMA`` before any simulation starts; a bad card raises
``LabInputError`` naming the file, the key and the rule. The mapping of each key to YADE's
CohFrictMat / Ip2_CohFrictMat_CohFrictMat_CohFrictPhys / Law2_ScGeom6D_CohFrictPhys_CohesionMoment
lives in ``yade_lab.engine.contact`` and is documented in docs/material-cards.md.
"""
from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass, field

import yaml

from .errors import LabInputError

CARD_VERSION = 1

CONTACT_MODELS = ("linear", "hertz_mindlin")
#: keys a Hertz-Mindlin card (sand, seed 001) does not need: its stiffness comes from E and nu, its sizes
#: from a sieve table
HERTZ_OPTIONAL = ("stiffness", "diameter")
#: keys added for Hertz-Mindlin cards; a card of another contact model only holds them when it gives them
HERTZ_KEYS = ("young_modulus", "poisson_ratio", "rolling_damping", "sieve_table", "sieve_pan", "max_diameter",
              "fines_diameter")


@dataclass(frozen=True)
class Key:
    """One card key: its unit, rule and default (None: required)."""

    unit: str
    doc: str
    default: object = None
    kind: str = "float"  # float | str | int | dist
    minimum: float | None = None
    maximum: float | None = None
    exclusive_min: bool = False
    choices: tuple = ()


SCHEMA: dict[str, Key] = {
    "card": Key("-", "card format version", CARD_VERSION, kind="int", minimum=1, maximum=CARD_VERSION),
    "name": Key("-", "human-readable name", "", kind="str"),
    "source": Key("-", "where the numbers come from", "", kind="str"),
    "contact_model": Key("-", "contact model", "linear", kind="str", choices=CONTACT_MODELS),
    "stiffness": Key("N/m", "particle normal stiffness k_n", None, minimum=0.0, exclusive_min=True),
    "stiffness_ratio": Key("-", "k_s / k_n", 1.0, minimum=0.0, exclusive_min=True, maximum=10.0),
    "friction": Key("-", "inter-particle friction coefficient", None, minimum=0.0, maximum=100.0),
    "bond_strength": Key("Pa", "parallel-bond strength (tensile = cohesive); 0 = no bonds", 0.0, minimum=0.0),
    "bond_stiffness": Key("Pa/m", "parallel-bond stiffness per unit bond area", 0.0, minimum=0.0),
    "rolling_resistance": Key("-", "rolling-resistance coefficient mu_r; 0 = none", 0.0, minimum=0.0, maximum=10.0),
    "wall_friction": Key("-", "friction coefficient of the boundary walls", 0.0, minimum=0.0, maximum=100.0),
    "diameter": Key("m", "particle diameter (uniform size)", None, minimum=0.0, exclusive_min=True, maximum=10.0),
    "size_ratio": Key("-", "d_max / d_min of a uniform-by-volume spread around 'diameter' (1 = uniform)", 1.0,
                      minimum=1.0, maximum=20.0),
    "bulk_density": Key("kg/m3", "bulk density the particle density is matched to", None, minimum=0.0,
                        exclusive_min=True, maximum=30000.0),
    "density": Key("kg/m3", "particle density (instead of bulk_density)", None, minimum=0.0, exclusive_min=True,
                   maximum=30000.0),
    "particle_shape": Key("-", "sphere, or clump: each particle a rigid dyad of two equal overlapping spheres "
                                "of the same volume (irregular shape)", "sphere", kind="str",
                          choices=("sphere", "clump")),
    "clump_aspect_ratio": Key("-", "length / width of a clump particle (1 = sphere)", 1.0, minimum=1.0,
                              maximum=3.0),
    "damping": Key("-", "YADE local non-viscous damping coefficient", 0.2, minimum=0.0, maximum=0.99),
    # Hertz-Mindlin cards (contact_model: hertz_mindlin; sand, seed 001, docs/sand.md)
    "young_modulus": Key("Pa", "particle Young's modulus E (Hertz-Mindlin)", None, minimum=0.0, exclusive_min=True,
                         maximum=1e13),
    "poisson_ratio": Key("-", "particle Poisson's ratio nu (Hertz-Mindlin)", None, minimum=0.0, maximum=0.5),
    "rolling_damping": Key("-", "rolling viscous damping coefficient eta of Ai et al. (recorded; YADE's "
                                "Hertz-Mindlin law has no such term, docs/sand.md)", 0.0, minimum=0.0, maximum=10.0),
    "sieve_table": Key("mm", "sieve analysis: [opening_mm, retained_mass] rows, coarsest first, first row the top "
                             "sieve with 0 retained (yade_lab.gradation)", None, kind="sieve"),
    "sieve_pan": Key("-", "mass passing the last sieve (same unit as the table; left out as fines)", 0.0,
                     minimum=0.0),
    "max_diameter": Key("m", "cap on the coarsest modelled diameter", None, minimum=0.0, exclusive_min=True,
                        maximum=10.0),
    "fines_diameter": Key("m", "sieve classes finer than this are left out (fines)", 7.5e-5, minimum=0.0,
                          maximum=10.0),
}

#: keys without a default that every card must give (Hertz-Mindlin cards: see HERTZ_OPTIONAL)
REQUIRED_KEYS = ("stiffness", "friction", "diameter")

#: keys a calibration may vary (all floats with physical meaning)
PHYSICAL_KEYS = ("stiffness", "stiffness_ratio", "friction", "bond_strength", "bond_stiffness",
                 "rolling_resistance", "wall_friction", "damping")


@dataclass(frozen=True)
class MaterialCard:
    """A validated material card. ``values`` holds every schema key (defaults filled in), SI units."""

    values: dict = field(hash=False)
    path: str = ""

    def __getitem__(self, key):
        return self.values[key]

    def get(self, key, default=None):
        v = self.values.get(key)
        return default if v is None else v

    @property
    def has_bonds(self) -> bool:
        return self.values["bond_strength"] > 0.0

    @property
    def has_rolling_resistance(self) -> bool:
        return self.values["rolling_resistance"] > 0.0

    def with_values(self, **changes) -> "MaterialCard":
        """A new card with some values replaced (validated again)."""
        vals = copy.deepcopy(self.values)
        vals.update(changes)
        return validate_card(vals, source=self.path or "<card>")

    def to_dict(self) -> dict:
        return copy.deepcopy(self.values)


def _check_number(source, key, value, rule: Key):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise LabInputError(source, key, f"must be a number in {rule.unit}, got {value!r}") from None
        else:
            raise LabInputError(source, key, f"must be a number in {rule.unit}, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise LabInputError(source, key, f"must be a finite number in {rule.unit}, got {value}")
    if rule.minimum is not None:
        if rule.exclusive_min and value <= rule.minimum:
            raise LabInputError(source, key, f"must be > {rule.minimum:g} {rule.unit}, got {value:g}")
        if not rule.exclusive_min and value < rule.minimum:
            raise LabInputError(source, key, f"must be >= {rule.minimum:g} {rule.unit} (no negative {rule.doc}), "
                                             f"got {value:g}")
    if rule.maximum is not None and value > rule.maximum:
        raise LabInputError(source, key, f"must be <= {rule.maximum:g} {rule.unit}, got {value:g}")
    return value


def validate_card(raw, source="<card>") -> MaterialCard:
    """Check a card mapping against SCHEMA; return a MaterialCard with defaults filled in."""
    if not isinstance(raw, dict):
        raise LabInputError(source, "<top level>", "a material card must be a YAML mapping of key: value")
    values = {}
    for key in raw:
        if not isinstance(key, str) or key not in SCHEMA:
            known = ", ".join(SCHEMA)
            raise LabInputError(source, key, f"unknown key (known keys: {known})")
    hertz = raw.get("contact_model") == "hertz_mindlin"
    for key, rule in SCHEMA.items():
        if key in HERTZ_KEYS and key not in raw and not hertz:
            continue  # cards of the other contact models keep exactly their former keys (and run ids)
        value = raw.get(key, rule.default)
        if value is None:
            if key in ("density", "bulk_density") or key not in REQUIRED_KEYS or (
                    key in HERTZ_OPTIONAL and raw.get("contact_model") == "hertz_mindlin"):
                values[key] = None
                continue
            raise LabInputError(source, key, f"is required ({rule.doc}, in {rule.unit})")
        if rule.kind == "str":
            if not isinstance(value, str):
                raise LabInputError(source, key, f"must be text, got {type(value).__name__}")
            if rule.choices and value not in rule.choices:
                raise LabInputError(source, key, f"must be one of {', '.join(rule.choices)}, got {value!r}")
        elif rule.kind == "sieve":
            from .gradation import validate_sieve_table
            value = validate_sieve_table(source, key, value)
        elif rule.kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise LabInputError(source, key, f"must be an integer, got {value!r}")
            value = int(_check_number(source, key, value, rule))
        else:
            value = _check_number(source, key, value, rule)
        values[key] = value
    if (values["density"] is None) == (values["bulk_density"] is None):
        raise LabInputError(source, "density", "give exactly one of 'density' (particle) or 'bulk_density' "
                                               "(matched to the specimen), in kg/m3")
    if values["contact_model"] == "hertz_mindlin":
        for key in ("young_modulus", "poisson_ratio"):
            if values[key] is None:
                raise LabInputError(source, key, f"is required by contact_model hertz_mindlin ({SCHEMA[key].doc})")
        if values["sieve_table"] is None and values["diameter"] is None:
            raise LabInputError(source, "sieve_table", "a hertz_mindlin card needs a sieve_table (or a uniform "
                                                       "'diameter' in m)")
        if values["sieve_table"] is not None:
            from .gradation import size_classes
            size_classes(values["sieve_table"], values["max_diameter"], values["fines_diameter"], source=source)
    if values["bond_strength"] > 0 and values["bond_stiffness"] < 0:
        raise LabInputError(source, "bond_stiffness", "must be >= 0 Pa/m when bonds are on")
    return MaterialCard(values=values, path=str(source))


def load_card(path) -> MaterialCard:
    """Read and validate a YAML material card file."""
    path = os.fspath(path)
    from .fileio import read_yaml_file
    raw = read_yaml_file(path, "material card file")
    return validate_card(raw, source=path)


def dump_card(card: MaterialCard | dict, path, header: str = "") -> None:
    """Write a card as YAML, atomically (temp file + rename)."""
    values = card.to_dict() if isinstance(card, MaterialCard) else dict(card)
    values = {k: v for k, v in values.items() if v is not None}
    text = ""
    if header:
        text += "".join(f"# {line}\n" for line in header.splitlines())
    text += yaml.safe_dump(values, sort_keys=False)
    from .fileio import atomic_write_text
    atomic_write_text(path, text)


def parse_value(text: str):
    """Parse a command-line ``name=value`` value: number if it looks like one, else text."""
    try:
        return float(text)
    except ValueError:
        return text
