"""One HDF5 file per run: inputs, outputs and provenance, written atomically.

Layout (format ``yade-lab-run`` version 1)::

    /                attrs: format, format_version, status, run_id, experiment, spec (JSON),
                            provenance (JSON), summary (JSON), checks (JSON)
    /series/<name>   1-D float64 datasets sharing one length (time series of the run), SI units,
                     YADE sign convention for tensors (compression negative) unless named *_geo.
    /series attrs    units (JSON: name -> unit)

Identity lives in the data (``run_id`` is the hash of the spec), never in the file name.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .errors import LabInputError
from .fileio import atomic_path, _json_default
from .spec import RunSpec

FORMAT = "yade-lab-run"
FORMAT_VERSION = 1
STATUSES = ("running", "completed", "failed", "interrupted")


@dataclass
class RunResult:
    """A run in memory: spec, status, time series (SI), summary numbers, self-checks and provenance."""

    spec: RunSpec
    status: str = "completed"
    series: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    checks: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)
    path: str = ""

    @property
    def run_id(self) -> str:
        return self.spec.run_id

    def __getitem__(self, name):
        return self.series[name]


def _dumps(obj) -> str:
    return json.dumps(obj, default=_json_default, sort_keys=True)


def write_run(path, result: RunResult) -> str:
    """Write ``result`` to ``path`` atomically; returns the path."""
    import h5py
    if result.status not in STATUSES:
        raise ValueError(f"unknown status {result.status!r}")
    lengths = {len(np.asarray(v)) for v in result.series.values()}
    if len(lengths) > 1:
        raise ValueError(f"series of unequal length: { {k: len(v) for k, v in result.series.items()} }")
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as h5:
            h5.attrs["format"] = FORMAT
            h5.attrs["format_version"] = FORMAT_VERSION
            h5.attrs["status"] = result.status
            h5.attrs["run_id"] = result.spec.run_id
            h5.attrs["experiment"] = result.spec.experiment
            h5.attrs["spec"] = result.spec.to_json()
            h5.attrs["provenance"] = _dumps(result.provenance)
            h5.attrs["summary"] = _dumps(result.summary)
            h5.attrs["checks"] = _dumps(result.checks)
            grp = h5.create_group("series")
            grp.attrs["units"] = _dumps(result.units)
            for name, values in result.series.items():
                grp.create_dataset(name, data=np.asarray(values, dtype=np.float64))
    result.path = os.fspath(path)
    return result.path


def read_run(path, require_completed: bool = True) -> RunResult:
    """Read a run file; a truncated, foreign or unfinished file gives LabInputError."""
    import h5py
    path = os.fspath(path)
    if not os.path.exists(path):
        raise LabInputError(path, "<file>", "run file does not exist")
    try:
        h5 = h5py.File(path, "r")
    except OSError as exc:
        raise LabInputError(path, "<file>", f"is not a readable HDF5 file (truncated or foreign: {exc})") from None
    with h5:
        fmt = h5.attrs.get("format")
        if isinstance(fmt, bytes):
            fmt = fmt.decode()
        if fmt != FORMAT:
            raise LabInputError(path, "format", f"is not a yade-lab run file (format attribute {fmt!r})")
        version = int(h5.attrs.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise LabInputError(path, "format_version", f"version {version} is not supported "
                                                        f"(this lab reads {FORMAT_VERSION})")
        status = str(h5.attrs.get("status"))
        if require_completed and status != "completed":
            raise LabInputError(path, "status", f"run is '{status}', not completed")
        try:
            spec = RunSpec.from_json(h5.attrs["spec"])
            result = RunResult(
                spec=spec, status=status,
                provenance=json.loads(h5.attrs["provenance"]), summary=json.loads(h5.attrs["summary"]),
                checks=json.loads(h5.attrs["checks"]), units=json.loads(h5["series"].attrs["units"]),
                series={k: np.array(v) for k, v in h5["series"].items()}, path=path)
        except (KeyError, ValueError, TypeError) as exc:
            raise LabInputError(path, "<content>", f"run file is incomplete or corrupt ({exc})") from None
    if spec.run_id != result_run_id(path):
        raise LabInputError(path, "run_id", "stored run_id does not match the hash of the stored spec")
    return result


def result_run_id(path) -> str:
    import h5py
    with h5py.File(path, "r") as h5:
        return str(h5.attrs["run_id"])


def run_curves(run: RunResult) -> list:
    """The contract curves of a run (as its CSV export), for post-processing result files directly."""
    from .experiments import get_experiment
    return [get_experiment(run.spec.experiment).to_curve(run)]
