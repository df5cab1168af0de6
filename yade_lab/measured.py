"""Measured (or exported simulated) curves in the lab's contract CSV format.

One file per test condition. Lines starting with ``#`` before the header carry metadata as
``# key: value``; then one header line of comma-separated column names with the unit in the
name (``q_kpa``, ``shear_displacement_mm``; strains are fractions); then one row of numbers per
point. Geotechnical sign convention: compression and contraction positive (for direct shear,
``normal_displacement_mm`` is dilation positive). Sparse data (a single row) is valid.

The metadata key ``kind`` is reserved: it names the curve kind (``triaxial``,
``direct_shear``, ``true_triaxial`` or an experiment name such as ``clay-triaxial``) and is
stored in ``Curve.kind``, not in ``Curve.metadata``. Without it the kind is taken from an
``experiment`` metadata value or, failing that, from the columns. Metadata values that parse
as finite numbers are stored as floats, everything else as stripped strings.

Every problem raises :class:`yade_lab.errors.LabInputError` naming the file, the key and the
rule.
"""
from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field

import numpy as np

from yade_lab.errors import LabInputError

KINDS = ("triaxial", "direct_shear", "true_triaxial")

_EXPERIMENT_KINDS = {
    "clay-triaxial": "triaxial",
    "triaxial": "triaxial",
    "rockfill-shear": "direct_shear",
    "sand-shear": "direct_shear",
    "direct-shear": "direct_shear",
    "direct_shear": "direct_shear",
    "true-triaxial": "true_triaxial",
    "true_triaxial": "true_triaxial",
}

# kind -> (required metadata, optional metadata, required columns, alternatives (one of each
# group required), optional columns)
CONTRACT = {
    "triaxial": {
        "metadata": ("drainage", "confining_stress_kpa"),
        "optional_metadata": ("ocr",),
        "columns": ("axial_strain", "q_kpa"),
        "one_of": (),
        "optional_columns": ("p_kpa", "volumetric_strain"),
    },
    "direct_shear": {
        "metadata": ("normal_stress_kpa",),
        "optional_metadata": (),
        "columns": ("shear_stress_kpa",),
        "one_of": (("shear_displacement_mm", "shear_strain"),),
        "optional_columns": ("normal_displacement_mm",),
    },
    "true_triaxial": {
        "metadata": ("mean_stress_kpa", "b"),
        "optional_metadata": (),
        "columns": ("major_strain", "q_kpa"),
        "one_of": (),
        "optional_columns": ("p_kpa", "volumetric_strain", "strain_2", "strain_3"),
    },
}

DRAINAGE_VALUES = ("undrained", "drained")


def kind_for_experiment(name: str, file: str = "<argument>") -> str:
    """Curve kind ('triaxial', 'direct_shear', 'true_triaxial') for a kind or experiment name."""
    key = str(name).strip().lower()
    if key in _EXPERIMENT_KINDS:
        return _EXPERIMENT_KINDS[key]
    raise LabInputError(file, "kind", f"unknown kind or experiment '{name}'; expected one of "
                        f"{', '.join(sorted(_EXPERIMENT_KINDS))}")


@dataclass
class Curve:
    """One test condition: kind, metadata (numbers as float), columns (name -> float array)."""

    kind: str
    metadata: dict = field(default_factory=dict)
    columns: dict = field(default_factory=dict)
    source: str = ""

    def get(self, name, default=None):
        """Column ``name`` as a float array, else metadata ``name``, else ``default``."""
        if name in self.columns:
            return self.columns[name]
        return self.metadata.get(name, default)

    def __len__(self):
        """Number of rows (points)."""
        if not self.columns:
            return 0
        return len(next(iter(self.columns.values())))

    def __contains__(self, name):
        return name in self.columns or name in self.metadata

    def has_column(self, name) -> bool:
        return name in self.columns

    @property
    def label(self) -> str:
        """A short name for plots and JSON: the file stem, or the kind."""
        if self.source:
            return os.path.splitext(os.path.basename(self.source))[0]
        return self.kind

    def validate(self) -> "Curve":
        """Check this curve against the contract; raises LabInputError. Returns self."""
        _validate(self, self.source or "<curve>")
        return self


def _parse_number(text):
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def _infer_kind(metadata, columns, file):
    if "experiment" in metadata and isinstance(metadata["experiment"], str):
        lowered = metadata["experiment"].strip().lower()
        if lowered in _EXPERIMENT_KINDS:
            return _EXPERIMENT_KINDS[lowered]
    if "major_strain" in columns:
        return "true_triaxial"
    if "axial_strain" in columns:
        return "triaxial"
    if "shear_stress_kpa" in columns:
        return "direct_shear"
    raise LabInputError(file, "kind", "cannot tell the test kind: give '# kind: triaxial|direct_shear|"
                        "true_triaxial' or the columns of one of them (axial_strain, "
                        "shear_stress_kpa or major_strain)")


def _validate(curve: Curve, file: str) -> None:
    if curve.kind not in CONTRACT:
        raise LabInputError(file, "kind", f"unknown kind '{curve.kind}'; expected one of {', '.join(KINDS)}")
    spec = CONTRACT[curve.kind]
    meta = curve.metadata
    for key in spec["metadata"]:
        if key not in meta:
            raise LabInputError(file, key, f"required metadata line '# {key}: ...' is missing "
                                f"for a {curve.kind} curve")
    if curve.kind == "triaxial":
        drainage = meta["drainage"]
        if not isinstance(drainage, str) or drainage.lower() not in DRAINAGE_VALUES:
            raise LabInputError(file, "drainage", f"must be 'undrained' or 'drained', not '{drainage}'")
        _number_meta(meta, "confining_stress_kpa", file, minimum=0.0)
        if "ocr" in meta:
            _number_meta(meta, "ocr", file, minimum=0.0, strict=True)
    elif curve.kind == "direct_shear":
        _number_meta(meta, "normal_stress_kpa", file, minimum=0.0)
    else:
        _number_meta(meta, "mean_stress_kpa", file, minimum=0.0, strict=True)
        b = _number_meta(meta, "b", file)
        if not 0.0 <= b <= 1.0:
            raise LabInputError(file, "b", f"intermediate principal stress ratio must lie in [0, 1], not {b!r}")
    for name in spec["columns"]:
        if name not in curve.columns:
            raise LabInputError(file, name, f"required column '{name}' is missing for a {curve.kind} curve")
    for group in spec["one_of"]:
        if not any(name in curve.columns for name in group):
            raise LabInputError(file, group[0], f"one of the columns {' or '.join(group)} is required "
                                f"for a {curve.kind} curve")
    n = None
    for name, values in curve.columns.items():
        arr = np.asarray(values, dtype=float)
        if arr.ndim != 1:
            raise LabInputError(file, name, "a column must be one-dimensional")
        if not np.all(np.isfinite(arr)):
            raise LabInputError(file, name, "contains NaN or infinity")
        if n is None:
            n = arr.size
        elif arr.size != n:
            raise LabInputError(file, name, f"column has {arr.size} values, others have {n}")
    if not n:
        raise LabInputError(file, "rows", "no data rows (at least one point is needed)")


def _number_meta(meta, key, file, minimum=None, strict=False):
    value = meta[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise LabInputError(file, key, f"must be a finite number, not '{value}'")
    if minimum is not None and (value < minimum or (strict and value == minimum)):
        raise LabInputError(file, key, f"must be {'>' if strict else '>='} {minimum:g}, not {value!r}")
    return float(value)


def read_curve(path, kind=None) -> Curve:
    """Read one contract CSV file; ``kind`` (kind or experiment name) overrides the file's own.

    Raises LabInputError for a missing/unreadable/binary/empty file, bad metadata, a missing,
    empty or duplicated column name, a ragged row, a non-numeric cell, NaN or infinity.
    """
    file = os.fspath(path)
    try:
        with open(file, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise LabInputError(file, "file", "file does not exist") from None
    except IsADirectoryError:
        raise LabInputError(file, "file", "is a directory, not a CSV file") from None
    except OSError as exc:
        raise LabInputError(file, "file", f"cannot be read: {exc.strerror or exc}") from None
    if b"\x00" in raw:
        raise LabInputError(file, "file", "binary content (NUL bytes): not a CSV text file")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise LabInputError(file, "file", f"not UTF-8 text (byte {exc.start}): not a CSV text file") from None
    if not text.strip():
        raise LabInputError(file, "file", "file is empty")

    metadata: dict = {}
    file_kind = None
    header = None
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            if header is not None:
                continue  # comments after the header are ignored
            body = stripped[1:].strip()
            if not body:
                continue
            if ":" not in body:
                continue  # a free comment line, not metadata
            key, value = body.split(":", 1)
            key, value = key.strip(), value.strip()
            if not key:
                raise LabInputError(file, f"line {lineno}", "metadata line has an empty key ('# key: value')")
            if key == "kind":
                file_kind = value
                continue
            if key in metadata:
                raise LabInputError(file, key, f"metadata key given twice (line {lineno})")
            number = _parse_number(value)
            metadata[key] = number if number is not None else value
            continue
        cells = [c.strip() for c in stripped.split(",")]
        if header is None:
            header = [c.strip('"').strip() for c in cells]
            if len(header) == 1 and (";" in header[0] or "\t" in header[0]):
                raise LabInputError(file, "header", f"columns must be separated by commas, not ';' or tabs "
                                    f"(line {lineno})")
            seen = set()
            for i, name in enumerate(header):
                if not name:
                    raise LabInputError(file, f"column {i + 1}", f"empty column name in the header (line {lineno})")
                if name in seen:
                    raise LabInputError(file, name, "column name appears twice in the header")
                seen.add(name)
            continue
        if len(cells) != len(header):
            raise LabInputError(file, f"line {lineno}", f"row has {len(cells)} cells, the header has "
                                f"{len(header)} columns")
        row = []
        for name, cell in zip(header, cells):
            try:
                value = float(cell)
            except ValueError:
                raise LabInputError(file, name, f"non-numeric cell '{cell}' on line {lineno}") from None
            if not math.isfinite(value):
                raise LabInputError(file, name, f"NaN or infinity on line {lineno}")
            row.append(value)
        rows.append(row)
    if header is None:
        raise LabInputError(file, "header", "no header line with column names")
    if not rows:
        raise LabInputError(file, "rows", "no data rows (at least one point is needed)")
    data = np.asarray(rows, dtype=float)
    columns = {name: data[:, i].copy() for i, name in enumerate(header)}

    if kind is not None:
        resolved = kind_for_experiment(kind, file)
    elif file_kind is not None:
        resolved = kind_for_experiment(file_kind, file)
    else:
        resolved = _infer_kind(metadata, columns, file)
    curve = Curve(kind=resolved, metadata=metadata, columns=columns, source=file)
    _validate(curve, file)
    return curve


def read_curves(paths, kind=None) -> list:
    """Read several contract CSV files (see read_curve)."""
    return [read_curve(p, kind=kind) for p in paths]


def _format_meta_value(value, file, key):
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, (int, float, np.integer, np.floating)):
        number = float(value)
        if not math.isfinite(number):
            raise LabInputError(file, key, "metadata value must be finite")
        return repr(number)
    text = str(value)
    if "\n" in text or "\r" in text:
        raise LabInputError(file, key, "metadata value must fit on one line")
    return text.strip()


def write_curve(path, curve: Curve) -> str:
    """Write ``curve`` atomically (temp file in the same directory, fsync, rename); returns the path.

    Floats are written with repr precision, so read_curve gives back exactly the same numbers.
    """
    file = os.fspath(path)
    _validate(curve, file)
    lines = [f"# kind: {curve.kind}"]
    for key, value in curve.metadata.items():
        key = str(key)
        if not key.strip() or ":" in key or "\n" in key or key.strip() == "kind" or key != key.strip():
            raise LabInputError(file, key, "metadata key must be non-empty, one line, without ':' "
                                "or surrounding spaces, and not 'kind'")
        lines.append(f"# {key}: {_format_meta_value(value, file, key)}")
    names = list(curve.columns)
    for name in names:
        if "," in name or "\n" in name or name.startswith("#") or name != name.strip() or not name:
            raise LabInputError(file, name, "column name must be non-empty, without commas, newlines, "
                                "a leading '#' or surrounding spaces")
    lines.append(",".join(names))
    arrays = [np.asarray(curve.columns[n], dtype=float) for n in names]
    for i in range(len(arrays[0])):
        lines.append(",".join(repr(float(a[i])) for a in arrays))
    text = "\n".join(lines) + "\n"

    directory = os.path.dirname(os.path.abspath(file))
    try:
        os.makedirs(directory, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(file) + ".", suffix=".part", dir=directory)
    except OSError as exc:
        raise LabInputError(file, "file", f"cannot be written: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, file)
    except BaseException:
        try:
            os.remove(tmp)
        except FileNotFoundError:
            pass
        raise
    return file
