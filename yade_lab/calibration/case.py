"""Case files of ``calibrate`` / ``sensitivity`` (and later ``diagnose``): load and validate.

A case is a YAML mapping (``../shared/lab-contract.md`` gives the required part)::

    experiment: clay-triaxial          # the virtual test reproducing the measurements
    material: start-card.yaml          # the starting card; paths are relative to the case file
    measured: [ocr1.csv, ocr2.csv]     # one contract CSV per test condition
    quick: true                        # small specimens (the experiment's QUICK parameters)
    seed: 1                            # packing seed of the calibration runs
    # optional (the lab's, documented in docs/calibration.md):
    parameters:                        # what to fit; default: defaults.DEFAULT_PARAMETERS
      friction: [0.05, 1.0]            #   free, within bounds (scale from defaults.DEFAULT_BOUNDS)
      bond_strength: {bounds: [2e4, 2e6], scale: log, start: 3e5}
      stiffness: 3.5e4                 #   fixed at this value
    budget: 24                         # parameter points the optimiser may evaluate
    seeds: [2, 3]                      # extra packing seeds for the noise estimate
    weights: {peak: 1, curve: 0}       # feature weights (objective.py); unknown names fail
    sets: {n_particles: 300}           # test-parameter overrides for every run
    tolerance: 0.01                    # stop when the objective falls to this value
    batch: 2                           # points evaluated together (parallel) per iteration
    initial_points: 6                  # size of the Latin-hypercube start design
    restarts: 2                        # new local searches when one converges above 4 x tolerance
    replicates: 1                      # packings per optimiser point (seed, seed+1000, ...), features averaged
    store: store/                      # where evaluated points live (default: <OUT>/points)
    experiments:                       # further experiments on the same material (multi-experiment)
      - {experiment: ..., measured: [...], sets: {...}, quick: true, weight: 1.0}
    sensitivity: {levels: 5, trajectories: 4, features: [peak, end]}

Every problem raises ``LabInputError(file, key, rule)`` here, before any simulation.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field


from ..cards import PHYSICAL_KEYS, SCHEMA, MaterialCard, load_card
from ..errors import LabInputError
from ..experiments import EXPERIMENTS, get_experiment
from ..measured import kind_for_experiment, read_curve
from ..spec import validate_params
from . import defaults

TOP_KEYS = ("experiment", "material", "measured", "quick", "seed", "parameters", "budget", "seeds", "refine",
            "weights", "sets", "experiments", "tolerance", "batch", "initial_points", "store", "name",
            "sensitivity", "notes", "replicates", "restarts")
BLOCK_KEYS = ("experiment", "measured", "quick", "sets", "weight", "name")
SENSITIVITY_KEYS = ("parameters", "levels", "trajectories", "features", "method")


@dataclass
class FreeParameter:
    """A card key the calibration varies, within [lower, upper], on a linear or log10 scale."""

    name: str
    lower: float
    upper: float
    scale: str = "linear"
    start: float = 0.0

    def to_unit(self, value: float) -> float:
        """Physical value -> [0, 1]."""
        if self.scale == "log":
            return (math.log10(value) - math.log10(self.lower)) / (math.log10(self.upper) - math.log10(self.lower))
        return (value - self.lower) / (self.upper - self.lower)

    def from_unit(self, u: float) -> float:
        """[0, 1] -> physical value, rounded to 6 significant digits (stable spec hashes, readable cards)."""
        u = min(1.0, max(0.0, float(u)))
        if self.scale == "log":
            v = 10 ** (math.log10(self.lower) + u * (math.log10(self.upper) - math.log10(self.lower)))
        else:
            v = self.lower + u * (self.upper - self.lower)
        return float(f"{v:.6g}")

    def dvalue_du(self, u: float) -> float:
        """d(physical value)/du at u (for uncertainties in physical units)."""
        if self.scale == "log":
            return self.from_unit(u) * math.log(10) * (math.log10(self.upper) - math.log10(self.lower))
        return self.upper - self.lower

    def to_dict(self) -> dict:
        return {"name": self.name, "lower": self.lower, "upper": self.upper, "scale": self.scale, "start": self.start}


@dataclass
class Block:
    """One experiment of a case: its measured conditions and the test parameters reproducing each."""

    experiment: str
    measured: list
    measured_paths: list
    conditions: list          # test parameters of each measured curve (validated, defaults filled)
    sets: dict = field(default_factory=dict)
    quick: bool = False
    weight: float = 1.0
    name: str = ""


@dataclass
class Case:
    path: str
    name: str
    card: MaterialCard
    card_path: str
    blocks: list
    parameters: list
    fixed: dict
    seed: int = 1
    seeds: list = field(default_factory=list)
    budget: int = defaults.DEFAULT_BUDGET
    weights: dict = field(default_factory=dict)
    tolerance: float = defaults.DEFAULT_TOLERANCE
    batch: int = 2
    initial_points: int | None = None
    store: str | None = None
    sensitivity: dict = field(default_factory=dict)
    replicates: int = 1
    restarts: int = defaults.DEFAULT_RESTARTS
    refine: dict | None = None   # full-size refinement stage (``_refine``), or None

    @property
    def experiment(self) -> str:
        return self.blocks[0].experiment

    @property
    def measured(self) -> list:
        return [c for b in self.blocks for c in b.measured]

    @property
    def start_values(self) -> dict:
        return {p.name: p.start for p in self.parameters}

    @property
    def start_card(self) -> MaterialCard:
        """The card the calibration starts from (fixed values applied)."""
        return self.card.with_values(**self.fixed) if self.fixed else self.card

    def summary(self) -> dict:
        return {"case": self.path, "name": self.name, "material": self.card_path,
                "experiments": [{"experiment": b.experiment, "measured": b.measured_paths, "sets": b.sets,
                                 "quick": b.quick, "weight": b.weight} for b in self.blocks],
                "parameters": [p.to_dict() for p in self.parameters], "fixed": self.fixed, "seed": self.seed,
                "seeds": self.seeds, "budget": self.budget, "weights": self.weights, "tolerance": self.tolerance}


# --- loading --------------------------------------------------------------------------------------

def load_case(path, require_parameters: bool = True) -> Case:
    """Read and validate a case file (every check happens here, before any simulation)."""
    path = os.fspath(path)
    from ..fileio import read_yaml_file
    raw = read_yaml_file(path, "case file")
    return validate_case(raw, path, require_parameters=require_parameters)


def _resolve(base_dir, p):
    p = os.path.expanduser(str(p))
    return p if os.path.isabs(p) else os.path.normpath(os.path.join(base_dir, p))


def _int(src, key, value, minimum):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
        raise LabInputError(src, key, f"must be an integer, got {value!r}")
    if value < minimum:
        raise LabInputError(src, key, f"must be >= {minimum}, got {value}")
    return int(value)


def _float(src, key, value, minimum=None):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise LabInputError(src, key, f"must be a number, got {value!r}") from None
        else:
            raise LabInputError(src, key, f"must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise LabInputError(src, key, f"must be finite, got {value}")
    if minimum is not None and value < minimum:
        raise LabInputError(src, key, f"must be >= {minimum:g}, got {value:g}")
    return value


def _bool(src, key, value):
    if not isinstance(value, bool):
        raise LabInputError(src, key, f"must be true or false, got {value!r}")
    return value


def validate_case(raw, path="<case>", require_parameters: bool = True) -> Case:
    src = str(path)
    base = os.path.dirname(os.path.abspath(src)) if os.path.exists(src) else os.getcwd()
    if not isinstance(raw, dict):
        raise LabInputError(src, "<top level>", "a case file must be a YAML mapping of key: value")
    for key in raw:
        if key not in TOP_KEYS:
            raise LabInputError(src, key, f"unknown case key (known: {', '.join(TOP_KEYS)})")
    if "material" not in raw:
        raise LabInputError(src, "material", "is required: the path of the starting material card")
    card_path = _resolve(base, raw["material"])
    if not os.path.exists(card_path):
        raise LabInputError(src, "material", f"material card {card_path} does not exist")
    card = load_card(card_path)
    seed = _int(src, "seed", raw.get("seed", 1), 0)
    quick = _bool(src, "quick", raw.get("quick", False))
    top_sets = raw.get("sets", {}) or {}
    if not isinstance(top_sets, dict):
        raise LabInputError(src, "sets", "must be a mapping of test parameter: value")

    blocks = []
    if "experiment" in raw or "measured" in raw:
        blocks.append(_block(src, base, {k: raw[k] for k in ("experiment", "measured") if k in raw},
                             "<top level>", quick, top_sets))
    extra = raw.get("experiments", []) or []
    if not isinstance(extra, list):
        raise LabInputError(src, "experiments", "must be a list of {experiment, measured, ...} mappings")
    for i, item in enumerate(extra):
        if not isinstance(item, dict):
            raise LabInputError(src, f"experiments[{i}]", "must be a mapping {experiment, measured, ...}")
        for k in item:
            if k not in BLOCK_KEYS:
                raise LabInputError(src, f"experiments[{i}].{k}", f"unknown key (known: {', '.join(BLOCK_KEYS)})")
        blocks.append(_block(src, base, item, f"experiments[{i}]", quick, top_sets))
    if not blocks:
        raise LabInputError(src, "experiment", "is required (or an 'experiments' list): the virtual test to run")

    params, fixed = _parameters(src, raw.get("parameters"), card, blocks[0].experiment, require_parameters)
    seeds = raw.get("seeds", [seed + i for i in range(1, defaults.DEFAULT_NOISE_SEEDS + 1)])
    if not isinstance(seeds, list):
        raise LabInputError(src, "seeds", "must be a list of packing seeds (integers), e.g. [2, 3]")
    seeds = [_int(src, f"seeds[{i}]", s, 0) for i, s in enumerate(seeds)]
    if seed in seeds or len(set(seeds)) != len(seeds):
        raise LabInputError(src, "seeds", f"must be distinct and differ from seed {seed} (they are the extra "
                                          "packing seeds of the noise estimate)")
    weights = raw.get("weights", {}) or {}
    if not isinstance(weights, dict):
        raise LabInputError(src, "weights", "must be a mapping feature: weight")
    for k, v in weights.items():
        if k not in defaults.DEFAULT_WEIGHTS:
            raise LabInputError(src, f"weights.{k}", f"unknown feature (known: {', '.join(defaults.DEFAULT_WEIGHTS)})")
        weights[k] = _float(src, f"weights.{k}", v, 0.0)
    sens = raw.get("sensitivity", {}) or {}
    if not isinstance(sens, dict):
        raise LabInputError(src, "sensitivity", f"must be a mapping ({', '.join(SENSITIVITY_KEYS)})")
    for k in sens:
        if k not in SENSITIVITY_KEYS:
            raise LabInputError(src, f"sensitivity.{k}", f"unknown key (known: {', '.join(SENSITIVITY_KEYS)})")
    if "features" in sens:
        if not isinstance(sens["features"], list) or any(f not in defaults.DEFAULT_WEIGHTS for f in sens["features"]):
            raise LabInputError(src, "sensitivity.features",
                                f"must be a list of features from: {', '.join(defaults.DEFAULT_WEIGHTS)}")
    for k, lo in (("levels", 2), ("trajectories", 1)):
        if k in sens:
            sens[k] = _int(src, f"sensitivity.{k}", sens[k], lo)
    if "method" in sens and sens["method"] not in ("oat", "morris"):
        raise LabInputError(src, "sensitivity.method", "must be 'oat' or 'morris'")
    if "parameters" in sens:
        names = sens["parameters"]
        if not isinstance(names, list) or any(n not in PHYSICAL_KEYS for n in names):
            raise LabInputError(src, "sensitivity.parameters",
                                f"must be a list of card keys from: {', '.join(PHYSICAL_KEYS)}")
    store = raw.get("store")
    if store is not None:
        if not isinstance(store, str) or not store.strip():
            raise LabInputError(src, "store", "must be a directory path")
        store = _resolve(base, store)
    init = raw.get("initial_points")
    replicates = _int(src, "replicates", raw.get("replicates", 1), 1)
    clash = sorted(set(seeds) & {seed + 1000 * k for k in range(replicates)})
    if clash:
        raise LabInputError(src, "seeds", f"noise seeds {clash} coincide with replicate seeds (seed + 1000 k)")
    case = Case(path=src, name=str(raw.get("name", os.path.splitext(os.path.basename(src))[0])), card=card,
                card_path=card_path, blocks=blocks, parameters=params, fixed=fixed, seed=seed, seeds=seeds,
                budget=_int(src, "budget", raw.get("budget", defaults.DEFAULT_BUDGET), 1),
                weights=weights, tolerance=_float(src, "tolerance", raw.get("tolerance", defaults.DEFAULT_TOLERANCE), 0.0),
                batch=_int(src, "batch", raw.get("batch", 2), 1),
                initial_points=None if init is None else _int(src, "initial_points", init, 1),
                store=store, sensitivity=sens, replicates=replicates,
                restarts=_int(src, "restarts", raw.get("restarts", defaults.DEFAULT_RESTARTS), 0))
    case.refine = _refine(src, base, raw, case, extra)
    return case


REFINE_KEYS = ("quick", "sets", "steps", "tolerance", "step_limit", "replicates")


def _refine(src, base, raw, case, extra):
    """The optional ``refine`` block: after the (quick) calibration, correct the calibrated point on
    larger specimens by Gauss-Newton steps that use the quick response surfaces' Jacobian with the
    residuals measured at the larger size (output space mapping, docs/calibration.md)."""
    ref = raw.get("refine")
    if ref is None:
        return None
    if not isinstance(ref, dict):
        raise LabInputError(src, "refine", f"must be a mapping ({', '.join(REFINE_KEYS)})")
    for k in ref:
        if k not in REFINE_KEYS:
            raise LabInputError(src, f"refine.{k}", f"unknown key (known: {', '.join(REFINE_KEYS)})")
    quick = _bool(src, "refine.quick", ref.get("quick", False))
    sets = ref.get("sets", {}) or {}
    if not isinstance(sets, dict):
        raise LabInputError(src, "refine.sets", "must be a mapping of test parameter: value")
    steps = _int(src, "refine.steps", ref.get("steps", 2), 0)
    tol = _float(src, "refine.tolerance", ref.get("tolerance", case.tolerance), 0.0)
    limit = _float(src, "refine.step_limit", ref.get("step_limit", 0.15), 1e-6)
    replicates = _int(src, "refine.replicates", ref.get("replicates", 1), 1)
    if limit > 1.0:
        raise LabInputError(src, "refine.step_limit", f"must be at most 1 (a share of each parameter's range), got {limit}")
    blocks = []
    if "experiment" in raw or "measured" in raw:
        blocks.append(_block(src, base, {k: raw[k] for k in ("experiment", "measured") if k in raw},
                             "<top level>", quick, sets))
    for i, item in enumerate(extra):
        blocks.append(_block(src, base, dict(item, quick=quick, sets=dict(item.get("sets", {}) or {}, **sets)),
                             f"experiments[{i}]", quick, sets))
    return {"blocks": blocks, "quick": quick, "sets": sets, "steps": steps, "tolerance": tol, "step_limit": limit,
            "replicates": replicates}


def _block(src, base, item, where, quick_default, top_sets) -> Block:
    prefix = "" if where == "<top level>" else f"{where}."
    if "experiment" not in item:
        raise LabInputError(src, f"{prefix}experiment", "is required: the virtual test to run")
    name = item["experiment"]
    if not isinstance(name, str) or name not in EXPERIMENTS:
        raise LabInputError(src, f"{prefix}experiment", f"unknown experiment {name!r} (known: {', '.join(EXPERIMENTS)})")
    exp = get_experiment(name)
    measured = item.get("measured")
    if isinstance(measured, str):
        measured = [measured]
    if not isinstance(measured, list) or not measured:
        raise LabInputError(src, f"{prefix}measured", "is required: a non-empty list of measured CSV files, one per "
                                                      "test condition")
    kind = kind_for_experiment(name, src)
    curves, paths = [], []
    for i, m in enumerate(measured):
        if not isinstance(m, str):
            raise LabInputError(src, f"{prefix}measured[{i}]", f"must be a file path, got {m!r}")
        p = _resolve(base, m)
        if not os.path.exists(p):
            raise LabInputError(src, f"{prefix}measured[{i}]", f"measured file {p} does not exist")
        c = read_curve(p)  # raises LabInputError(file, key, rule) for a file in the wrong format
        if c.kind != kind:
            raise LabInputError(p, "kind", f"is a {c.kind} curve but the case's experiment {name} needs {kind} curves "
                                           f"(see the measured-data table of the lab contract)")
        curves.append(c)
        paths.append(p)
    quick = _bool(src, f"{prefix}quick", item.get("quick", quick_default))
    sets = dict(top_sets)
    block_sets = item.get("sets", {}) or {}
    if not isinstance(block_sets, dict):
        raise LabInputError(src, f"{prefix}sets", "must be a mapping of test parameter: value")
    sets.update(block_sets if where != "<top level>" else {})
    weight = _float(src, f"{prefix}weight", item.get("weight", 1.0), 0.0)
    conditions = []
    for c, p in zip(curves, paths):
        cond = condition_params(exp, c.metadata, p)
        given = dict(exp.QUICK) if quick else {}
        given.update(sets)
        given.update(cond)
        try:
            full = validate_params(exp.PARAMS, given, source=src)
        except LabInputError as exc:
            raise LabInputError(src, f"{prefix}sets.{exc.key}" if exc.key in sets else exc.key, exc.rule) from None
        _check_strain_range(src, prefix, name, full, c, p)
        conditions.append(full)
    return Block(experiment=name, measured=curves, measured_paths=paths, conditions=conditions,
                 sets=sets, quick=quick, weight=weight, name=str(item.get("name", name)))


def condition_params(exp, metadata: dict, source: str) -> dict:
    """Test parameters of one measured condition, from its CSV metadata (the experiment module's
    ``params_for_condition``; a direct shear module without one gets the normal stress only)."""
    fn = getattr(exp, "params_for_condition", None)
    if fn is not None:
        return fn(metadata, source)
    if getattr(exp, "KIND", "") == "direct_shear":
        try:
            return {"normal_stress_kpa": float(metadata["normal_stress_kpa"])}
        except (KeyError, TypeError, ValueError):
            raise LabInputError(source, "normal_stress_kpa", "a direct shear test needs its normal stress in kPa") from None
    raise LabInputError(source, "<metadata>", f"experiment {exp.NAME} cannot map measured metadata to test parameters")


def _check_strain_range(src, prefix, experiment, params, curve, path):
    spec = defaults.STRAIN_END.get(experiment)
    if not spec:
        return
    key, column = spec
    if column in curve.columns and key in params:
        xmax = float(max(curve.columns[column]))
        if xmax > params[key] * (1 + 1e-3):  # a run stops on the first record at or past its end
            raise LabInputError(src, f"{prefix}sets.{key}", f"the simulated test ends at {column} {params[key]:g} but "
                                                          f"{path} goes to {xmax:g}: set {key} >= {xmax:g}")


def _parameters(src, spec, card, experiment, require):
    free, fixed = [], {}
    if spec is None:
        spec = list(defaults.default_parameters(card["contact_model"], experiment))
    if isinstance(spec, list):
        spec = {k: None for k in spec}
    if not isinstance(spec, dict):
        raise LabInputError(src, "parameters", "must be a mapping name: [lower, upper] | {bounds, scale, start} | "
                                               "fixed value, or a list of names")
    for name, val in spec.items():
        key = f"parameters.{name}"
        if name not in PHYSICAL_KEYS:
            why = "is a card key that a calibration cannot vary" if name in SCHEMA else "is not a card key"
            raise LabInputError(src, key, f"unknown parameter: {name!r} {why} (calibratable: {', '.join(PHYSICAL_KEYS)})")
        lo_d, hi_d, scale_d = defaults.DEFAULT_BOUNDS[name]
        start = None
        if val is None or val == "default":
            lo, hi, scale = lo_d, hi_d, scale_d
        elif isinstance(val, (int, float)) and not isinstance(val, bool):
            fixed[name] = _float(src, key, val)
            continue
        elif isinstance(val, (list, tuple)):
            if len(val) != 2:
                raise LabInputError(src, key, "bounds must be [lower, upper]")
            lo, hi = _float(src, f"{key}[0]", val[0]), _float(src, f"{key}[1]", val[1])
            scale = scale_d if lo > 0 else "linear"
        elif isinstance(val, dict):
            for k in val:
                if k not in ("bounds", "scale", "start", "value"):
                    raise LabInputError(src, f"{key}.{k}", "unknown key (known: bounds, scale, start, value)")
            if "value" in val:
                fixed[name] = _float(src, f"{key}.value", val["value"])
                continue
            b = val.get("bounds", [lo_d, hi_d])
            if not isinstance(b, (list, tuple)) or len(b) != 2:
                raise LabInputError(src, f"{key}.bounds", "must be [lower, upper]")
            lo, hi = _float(src, f"{key}.bounds[0]", b[0]), _float(src, f"{key}.bounds[1]", b[1])
            scale = val.get("scale", scale_d if lo > 0 else "linear")
            if scale not in ("linear", "log"):
                raise LabInputError(src, f"{key}.scale", f"must be 'linear' or 'log', got {scale!r}")
            if "start" in val:
                start = _float(src, f"{key}.start", val["start"])
        else:
            raise LabInputError(src, key, f"must be [lower, upper], a mapping or a fixed number, got {val!r}")
        if not lo < hi:
            raise LabInputError(src, key, f"bounds reversed or empty: lower {lo:g} must be < upper {hi:g}")
        if scale == "log" and lo <= 0:
            raise LabInputError(src, key, f"log-scale bounds must be > 0, got lower {lo:g}")
        for v, what in ((lo, "lower"), (hi, "upper")):
            try:
                card.with_values(**{name: v})
            except LabInputError as exc:
                raise LabInputError(src, key, f"{what} bound {v:g} is not a valid card value: {exc.rule}") from None
        if start is None:
            start = float(card[name])
        if not lo <= start <= hi:
            raise LabInputError(src, key, f"start value {start:g} (from the card unless 'start' is given) lies "
                                          f"outside the bounds [{lo:g}, {hi:g}]")
        free.append(FreeParameter(name, lo, hi, scale, start))
    if require and not free:
        raise LabInputError(src, "parameters", "no free parameter to calibrate (all fixed)")
    try:
        card.with_values(**fixed)
    except LabInputError as exc:
        raise LabInputError(src, f"parameters.{exc.key}", exc.rule) from None
    return free, fixed
