"""Input checks shared by the post-processing modules: every problem is a LabInputError."""
from __future__ import annotations

import numpy as np

from yade_lab.errors import LabInputError

ARRAY = "<array>"


def as_array(values, name, file=ARRAY, ndim=1, allow_nan=False) -> np.ndarray:
    """Float array of ``values``; raises LabInputError if not numeric, wrong rank, NaN or inf."""
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise LabInputError(file, name, "must be numeric") from None
    if ndim == 1 and arr.ndim == 0:
        arr = arr.reshape(1)
    if ndim is not None and arr.ndim != ndim:
        raise LabInputError(file, name, f"must be a {ndim}-dimensional array, got shape {arr.shape}")
    if not allow_nan and not np.all(np.isfinite(arr)):
        raise LabInputError(file, name, "contains NaN or infinity")
    return arr


def same_length(file=ARRAY, **arrays) -> int:
    """Common length of the named arrays; raises LabInputError when they differ."""
    lengths = {k: len(v) for k, v in arrays.items()}
    if len(set(lengths.values())) > 1:
        text = ", ".join(f"{k}: {n}" for k, n in lengths.items())
        raise LabInputError(file, "/".join(lengths), f"arrays must have the same length ({text})")
    return next(iter(lengths.values())) if lengths else 0


def at_least(n, minimum, what, file=ARRAY, key="points"):
    """Raise LabInputError when there are fewer than ``minimum`` points for ``what``."""
    if n < minimum:
        raise LabInputError(file, key, f"{what} needs at least {minimum} points, got {n}")


def arrays(file=ARRAY, minimum=1, what="this computation", **named):
    """Check several 1-D arrays: numeric, finite, same length, at least ``minimum`` points."""
    out = [as_array(v, k, file) for k, v in named.items()]
    n = same_length(file, **dict(zip(named, out)))
    at_least(n, minimum, what, file)
    return out if len(out) > 1 else out[0]
