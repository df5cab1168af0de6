"""Peak and critical (end-of-test) states of a loading curve, robust to DEM noise.

Peak rule (find_peak):
  1. smooth the stress with a centred moving average over ``window`` points (default
     dilatancy.default_window(n): 5 % of the points, at least 5, odd; no smoothing below 5 points);
  2. the candidate peak is the first maximum of the smoothed curve;
  3. the end state is the mean of the raw stress over the last ``end_fraction`` (10 %) of the
     strain range;
  4. it is a peak only if it lies before that end window and the end state is at least
     ``min_drop`` (2 %) of the peak below it. Otherwise the result is a documented "no peak"
     (``has_peak`` False, with ``reason``), e.g. when the maximum is at the end of the test
     (still hardening). The maximum itself is still reported (``value``, ``index``), since the
     maximum is the strength when a curve has no peak.

Critical-state rule (end_state): the mean over the points whose strain lies in the last
``end_fraction`` of the strain range (at least one point), with its spread (sample standard
deviation, 0 for one point) and its drift (least-squares slope over the window times the
window's strain width, relative to |mean|). The state counts as ``steady`` (a critical state)
when every quantity drifts by at most ``steady_tolerance`` (5 %); otherwise it is only an
end-of-test state and is reported as such.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from yade_lab.errors import LabInputError
from yade_lab.post._checks import ARRAY, arrays, as_array, same_length
from yade_lab.post.dilatancy import default_window, moving_average


@dataclass
class PeakState:
    """Result of find_peak; ``value`` is the smoothed maximum, ``raw_value`` the data at that index."""

    has_peak: bool
    index: int
    strain: float
    value: float
    raw_value: float
    end_value: float
    drop: float
    reason: str

    def to_dict(self):
        return asdict(self)


@dataclass
class EndState:
    """Result of end_state: mean, std and relative drift of each quantity over the end window."""

    index_from: int
    n_points: int
    strain_from: float
    strain_to: float
    mean: dict = field(default_factory=dict)
    std: dict = field(default_factory=dict)
    drift: dict = field(default_factory=dict)
    steady: bool = False

    def to_dict(self):
        return asdict(self)


def _end_window(strain, end_fraction, file):
    if not 0 < end_fraction <= 1:
        raise LabInputError(file, "end_fraction", "must lie in (0, 1]")
    lo, hi = float(np.min(strain)), float(np.max(strain))
    start = hi - end_fraction * (hi - lo)
    below = np.nonzero(strain < start - 1e-12 * max(abs(hi), abs(lo), 1e-300))[0]
    # the window is the tail of the curve after the last point below its start
    first = int(below[-1]) + 1 if len(below) else 0
    return min(first, len(strain) - 1), start


def find_peak(strain, stress, window=None, end_fraction=0.1, min_drop=0.02, file=ARRAY) -> PeakState:
    """Peak of ``stress`` (any unit) against ``strain`` by the rule in the module docstring."""
    strain, stress = arrays(file, 1, "peak detection", strain=strain, stress=stress)
    n = len(strain)
    if n == 1:
        return PeakState(False, 0, float(strain[0]), float(stress[0]), float(stress[0]), float(stress[0]),
                         0.0, "a single point: no peak can be told from the end of the test")
    w = (default_window(n) if n >= 5 else 1) if window is None else int(window)
    smooth = moving_average(stress, w)
    i = int(np.argmax(smooth))
    first, start = _end_window(strain, end_fraction, file)
    end_value = float(np.mean(stress[first:]))
    peak = float(smooth[i])
    drop = (peak - end_value) / abs(peak) if peak != 0 else 0.0
    if i >= first or strain[i] >= start:
        return PeakState(False, i, float(strain[i]), peak, float(stress[i]), end_value, drop,
                         f"the maximum lies in the last {end_fraction:.0%} of the strain range "
                         "(still hardening or steady): no peak")
    if drop < min_drop:
        return PeakState(False, i, float(strain[i]), peak, float(stress[i]), end_value, drop,
                         f"the end state is only {drop:.1%} below the maximum (< {min_drop:.0%}): no "
                         "distinct peak")
    return PeakState(True, i, float(strain[i]), peak, float(stress[i]), end_value, drop, "peak")


def end_state(strain, end_fraction=0.1, steady_tolerance=0.05, file=ARRAY, **quantities) -> EndState:
    """Critical / end-of-test state of each named quantity (rule in the module docstring).

    Example: end_state(axial_strain, q=q, p=p) -> EndState with mean['q'], std['q'], drift['q'].
    """
    strain = as_array(strain, "strain", file)
    if not quantities:
        raise LabInputError(file, "quantities", "give at least one quantity, e.g. q=...")
    arrs = {k: as_array(v, k, file) for k, v in quantities.items()}
    same_length(file, strain=strain, **arrs)
    if len(strain) == 0:
        raise LabInputError(file, "points", "the end state needs at least 1 point")
    first, _ = _end_window(strain, end_fraction, file)
    xs = strain[first:]
    out = EndState(first, len(xs), float(xs[0]), float(xs[-1]))
    steady = True
    for k, v in arrs.items():
        ys = v[first:]
        mean = float(np.mean(ys))
        out.mean[k] = mean
        out.std[k] = float(np.std(ys, ddof=1)) if len(ys) > 1 else 0.0
        width = float(xs.max() - xs.min())
        if len(ys) > 2 and width > 0:
            slope = float(np.polyfit(xs, ys, 1)[0])
            drift = slope * width / abs(mean) if mean != 0 else float("inf")
        else:
            drift = float("nan")
        out.drift[k] = drift
        if not (np.isfinite(drift) and abs(drift) <= steady_tolerance):
            steady = False
    out.steady = steady
    return out


def value_at(x, y, x_at, file=ARRAY, key="x"):
    """y interpolated linearly at ``x_at`` (x must be increasing); no extrapolation (LabInputError)."""
    x, y = arrays(file, 1, "interpolation", x=x, y=y)
    if np.any(np.diff(x) < 0):
        raise LabInputError(file, key, "must be non-decreasing for interpolation")
    if x_at < x[0] - 1e-12 * max(1.0, abs(x[0])) or x_at > x[-1] + 1e-12 * max(1.0, abs(x[-1])):
        raise LabInputError(file, key, f"{x_at!r} lies outside the measured range [{x[0]!r}, {x[-1]!r}]")
    return float(np.interp(x_at, x, y))
