"""Run specifications: material card + test parameters + seed, immutable, with a content hash as identity."""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field

from .errors import LabInputError


@dataclass(frozen=True)
class Param:
    """One test parameter of an experiment: default, unit, rule."""

    default: object
    unit: str
    doc: str
    minimum: float | None = None
    maximum: float | None = None
    choices: tuple = ()
    kind: str = "float"  # float | int | str | bool | floats


def validate_params(schema: dict, given: dict, source: str = "<parameters>") -> dict:
    """Fill defaults from ``schema`` and check ``given`` against it; returns a new dict."""
    out = {}
    for key in given:
        if key not in schema:
            raise LabInputError(source, key, f"unknown test parameter (known: {', '.join(schema)})")
    for key, rule in schema.items():
        value = given.get(key, rule.default)
        if rule.kind == "str":
            if not isinstance(value, str):
                raise LabInputError(source, key, f"must be text, got {value!r}")
            if rule.choices and value not in rule.choices:
                raise LabInputError(source, key, f"must be one of {', '.join(rule.choices)}, got {value!r}")
        elif rule.kind == "bool":
            if isinstance(value, str) and value.lower() in ("true", "1", "yes", "false", "0", "no"):
                value = value.lower() in ("true", "1", "yes")
            if not isinstance(value, bool):
                raise LabInputError(source, key, f"must be true or false, got {value!r}")
        elif rule.kind == "floats":
            if isinstance(value, str):
                value = [v for v in value.replace(",", " ").split() if v]
            elif isinstance(value, (int, float)) and not isinstance(value, bool):
                value = [value]  # one number (e.g. a batch table cell)
            if not isinstance(value, (list, tuple)) or not value:
                raise LabInputError(source, key, f"must be a non-empty list of numbers in {rule.unit}")
            value = tuple(_number(source, key, v, rule) for v in value)
        else:
            value = _number(source, key, value, rule)
            if rule.kind == "int":
                if value != int(value):
                    raise LabInputError(source, key, f"must be an integer, got {value}")
                value = int(value)
        out[key] = value
    return out


def _number(source, key, value, rule: Param) -> float:
    if isinstance(value, bool):
        raise LabInputError(source, key, f"must be a number in {rule.unit}, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise LabInputError(source, key, f"must be a number in {rule.unit}, got {value!r}") from None
    if not math.isfinite(x):
        raise LabInputError(source, key, f"must be finite, got {value!r}")
    if rule.minimum is not None and x < rule.minimum:
        raise LabInputError(source, key, f"must be >= {rule.minimum:g} {rule.unit}, got {x:g}")
    if rule.maximum is not None and x > rule.maximum:
        raise LabInputError(source, key, f"must be <= {rule.maximum:g} {rule.unit}, got {x:g}")
    return x


def canonical_json(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=_default)


def _default(obj):
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(type(obj).__name__)


@dataclass(frozen=True)
class RunSpec:
    """Everything that determines one simulation. Identity = hash of its canonical JSON."""

    experiment: str
    material: dict = field(hash=False)
    params: dict = field(hash=False)
    seed: int = 1

    def to_dict(self) -> dict:
        return {"experiment": self.experiment, "material": dict(self.material), "params": dict(self.params),
                "seed": int(self.seed)}

    def to_json(self) -> str:
        return canonical_json(self.to_dict())

    @property
    def run_id(self) -> str:
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]

    @classmethod
    def from_dict(cls, d: dict) -> "RunSpec":
        params = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d["params"].items()}
        return cls(experiment=d["experiment"], material=dict(d["material"]), params=params, seed=int(d["seed"]))

    @classmethod
    def from_json(cls, text: str) -> "RunSpec":
        return cls.from_dict(json.loads(text))
