"""Where simulation and measurement disagree: region features of plain Curves, gaps and DEM noise.

Pure functions on ``yade_lab.measured.Curve`` objects (contract CSV format); no YADE.

Region features
---------------
Every feature is one number read off a curve (or a series of curves) in the same way for the
measured and the simulated data; the simulated curve is first cut to the measured range of the
loading axis (``calibration.objective._truncate``). A feature's signed **normalised residual** is
``r = (simulated - measured) / reference`` with the reference given below (the measured value
itself for a stress, so r = 0.1 reads "10 % too strong"); the contract's ``relative_error`` is
this r.

Per *dense* condition (at least ``MIN_DENSE`` = 5 points):

========================  =================================================  ==============================
region                    feature                                             reference
========================  =================================================  ==============================
``small_strain_stiffness`` secant slope of the stress from the first strain   the measured secant slope
                          to x0 + 10 % of the measured strain range
``peak``                  peak stress (``post.states.find_peak``: smoothed    the measured peak
                          maximum)
``post_peak``             softening: peak minus end stress                    the measured peak
``large_strain``          end (critical-state) stress, the mean over the      the measured end stress
                          last 10 % of the strain range
``volumetric``            end volumetric response: volumetric strain          max(max |measured|, floor)
                          (drained triaxial), p' (undrained triaxial),        (floor 1e-3 strain, 0.1 mm);
                          normal displacement (direct shear, dilation +)      p': the measured p'
``dilatancy``             change of that volumetric quantity over the second  the volumetric reference
                          half of the test (end mean minus mid-test mean):
                          the late dilatancy rate times the strain
========================  =================================================  ==============================

Per *sparse* condition (fewer than 5 points, e.g. one strength at 5 % shear strain): one feature
per point, the simulated stress interpolated at the measured strain, reference |measured stress|;
the measured curve's last point is the ``large_strain`` region (the end of the measured test),
earlier points the ``mobilised`` region (strength mobilised at that strain).

Per series (at least two conditions at different confining / normal stresses), region
``stress_dependence``: the straight line through the conditions' large-strain strengths (the last
point of a sparse curve) against the confining stress (triaxial: ``confining_stress_kpa``; direct
shear: ``normal_stress_kpa``): its slope (reference: max(|measured slope|, 0.05)) and its intercept
(reference: the mean measured strength). A cohesion shows as an intercept, a friction change as a
slope.

Gap
---
One dimensionless measure, per region and overall::

    gap_region = sqrt( mean over the region's features of r^2 )
    gap        = sqrt( mean over the regions present of gap_region^2 )

so every region the data support weighs the same whatever its number of features (three end
strengths do not outvote one slope), and gap = 0.1 reads "a typical region is off by 10 %".
``feature_weights`` gives the per-feature weights w_k with gap^2 = sum w_k r_k^2 (used by the
ranking, so its scores are fractions of gap^2). This is the **raw gap** (``gap``).

The diagnosis' headline measure is the **gap beyond noise** (``excess_gap``): the same RMS over
regions of the features' *excess* residuals ``e_k = sign(r_k) max(0, |r_k| - t_k)``, with t_k the
feature's significance threshold below (one ruler: the noise measured at the calibrated model).
A residual the packing scatter alone can produce counts zero, so the measure reads "how far beyond
the DEM noise a typical region is off". On small specimens the raw gap is dominated by the noisy
volumetric regions: the true card of the hidden-rolling proof has a raw gap of 60 % of the
friction-only model's (docs/diagnosis.md, "The gap beyond noise").

Noise
-----
The DEM noise of a feature is the sample standard deviation of its residual over the simulations
repeated with different packing seeds (``noise``), *pooled* over the conditions: sigma_k is the RMS of
the standard deviations of the features with the same region and name (the peak stress at 50, 75 and
100 kPa share one sigma, the relative scatter of one specimen type). Three seeds give a standard
deviation with two degrees of freedom, which falls below a quarter of the true one one time in ten
(the rolling proof's 75 kPa peak: 0.005 against 0.05 at its neighbours); pooled over three conditions
it has six. The simulated value in the
disagreement table is the mean over those seeds, and the measured value carries a specimen-to-
specimen scatter of its own, taken to be as large as the DEM's: so a difference is significant when
``|r_k| > Z_NOISE * sigma_k * sqrt(1 + 1/n_seeds)`` (Z_NOISE = 2), with sigma_k at least
``NOISE_FLOOR`` (0.5 %) so that two seeds agreeing by chance do not make every difference
"significant". A region is within noise when its gap is at most its noise gap (the same RMS of the
per-feature thresholds).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..calibration.objective import _truncate, axes_of, condition_label
from ..measured import Curve
from ..post.states import end_state, find_peak

MIN_DENSE = 5
SMALL_STRAIN_FRACTION = 0.10
END_FRACTION = 0.10
Z_NOISE = 2.0
NOISE_FLOOR = 0.005
FAILED_RESIDUAL = 1.0

REGIONS = ("small_strain_stiffness", "peak", "post_peak", "large_strain", "mobilised", "volumetric", "dilatancy",
           "stress_dependence")
REGION_TITLES = {
    "small_strain_stiffness": "small-strain stiffness",
    "peak": "peak strength",
    "post_peak": "post-peak softening",
    "large_strain": "large-strain (critical / end) strength",
    "mobilised": "strength mobilised before the end",
    "volumetric": "volumetric response at the end",
    "dilatancy": "dilatancy (largest dilation rate)",
    "stress_dependence": "dependence on the confining / normal stress",
}


@dataclass
class RegionFeature:
    """One comparison of measured and simulated data in one region of the response."""

    condition: str
    region: str
    name: str
    measured: float
    simulated: float | None
    reference: float
    unit: str = ""
    note: str = ""

    @property
    def residual(self) -> float:
        if self.simulated is None or not math.isfinite(self.simulated):
            return FAILED_RESIDUAL
        return float((self.simulated - self.measured) / self.reference)

    @property
    def relative_error(self) -> float | None:
        if self.simulated is None or not math.isfinite(self.simulated):
            return None
        return self.residual

    @property
    def key(self) -> str:
        return f"{self.condition}:{self.name}"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["relative_error"] = self.relative_error
        return d


# --- helpers -------------------------------------------------------------------------------------

def _sorted(curve: Curve, *cols):
    x = np.asarray(curve.columns[cols[0]], float)
    order = np.argsort(x, kind="stable")
    return [np.asarray(curve.columns[c], float)[order] for c in cols]


def _interp(xs, ys, x0):
    if len(xs) == 0 or x0 < xs[0] - 1e-12 or x0 > xs[-1] * (1 + 1e-9) + 1e-15:
        return None
    return float(np.interp(x0, xs, ys))


def stress_level(curve: Curve) -> float:
    """The condition's confining (triaxial), normal (direct shear) or mean (true triaxial) stress, kPa."""
    md = curve.metadata
    for key in ("confining_stress_kpa", "normal_stress_kpa", "mean_stress_kpa"):
        if md.get(key) is not None:
            return float(md[key])
    return float("nan")


def _volumetric_column(curve: Curve, vcol):
    """(column name, values transform, note, floor) of the volumetric response, or None."""
    if curve.kind == "triaxial" and str(curve.metadata.get("drainage", "")).lower() == "undrained":
        return ("p_kpa", "p' at the end (undrained: the excess pore pressure)", None) if "p_kpa" in curve.columns \
            else None
    if vcol is None:
        return None
    floor = 1e-3 if vcol == "volumetric_strain" else 0.1
    return (vcol, f"{vcol} at the end", floor)


def late_change(x, v):
    """Change of ``v`` over the second half of the strain range: the mean over the last END_FRACTION
    minus the mean over END_FRACTION of the range centred on its middle (None below MIN_DENSE points)."""
    x, v = np.asarray(x, float), np.asarray(v, float)
    if len(x) < MIN_DENSE:
        return None
    lo, hi = float(x[0]), float(x[-1])
    mid = 0.5 * (lo + hi)
    half = 0.5 * END_FRACTION * (hi - lo)
    sel_mid = (x >= mid - half) & (x <= mid + half)
    sel_end = x >= hi - END_FRACTION * (hi - lo)
    if not sel_mid.any() or not sel_end.any():
        return None
    return float(np.mean(v[sel_end]) - np.mean(v[sel_mid]))


# --- per-condition features ---------------------------------------------------------------------

def condition_features(measured: Curve, simulated: Curve | None, label: str | None = None) -> list:
    """Region features of one condition (see the module docstring)."""
    label = label or condition_label(measured)
    xcol, ycol, vcol = axes_of(measured)
    xm, ym = _sorted(measured, xcol, ycol)
    sim = None
    if simulated is not None and xcol in simulated.columns and ycol in simulated.columns:
        sim = _truncate(simulated, xcol, float(xm[-1]))
        if len(sim[xcol]) == 0:
            sim = None
    xs = sim[xcol] if sim else np.array([])
    ys = sim[ycol] if sim else np.array([])
    unit = "kPa" if ycol.endswith("_kpa") else ""
    feats = []
    if len(measured) < MIN_DENSE:
        for i, (x0, y0) in enumerate(zip(xm, ym)):
            region = "large_strain" if i == len(xm) - 1 else "mobilised"
            s = _interp(xs, ys, float(x0)) if sim else None
            feats.append(RegionFeature(label, region, f"{ycol}@{x0:g}", float(y0), s, abs(float(y0)) or 1.0, unit,
                                       f"{ycol} at {xcol} = {x0:g}"))
        return feats
    x0, x_range = float(xm[0]), float(xm[-1] - xm[0]) or 1.0
    # small-strain stiffness
    x_s = x0 + SMALL_STRAIN_FRACTION * x_range
    e_m = (float(np.interp(x_s, xm, ym)) - float(ym[0])) / (x_s - x0)
    e_s = None
    if sim:
        a, b = _interp(xs, ys, x0), _interp(xs, ys, x_s)
        if a is not None and b is not None:
            e_s = (b - a) / (x_s - x0)
    feats.append(RegionFeature(label, "small_strain_stiffness", "secant_stiffness", e_m, e_s, abs(e_m) or 1.0,
                               f"{unit}/-" if unit else "", f"secant {ycol}/{xcol} from {x0:g} to {x_s:g}"))
    # peak, post-peak, large strain
    pk_m = find_peak(xm, ym, end_fraction=END_FRACTION)
    pk_s = find_peak(xs, ys, end_fraction=END_FRACTION) if len(xs) else None
    en_m = end_state(xm, end_fraction=END_FRACTION, y=ym).mean["y"]
    en_s = end_state(xs, end_fraction=END_FRACTION, y=ys).mean["y"] if len(xs) else None
    ref_pk = abs(pk_m.value) or 1.0
    feats.append(RegionFeature(label, "peak", "peak_stress", pk_m.value, pk_s.value if pk_s else None, ref_pk, unit,
                               "smoothed maximum" + ("" if pk_m.has_peak else " (the measured curve has no distinct "
                                                                               "peak: its maximum)")))
    feats.append(RegionFeature(label, "post_peak", "softening", pk_m.value - en_m,
                               (pk_s.value - en_s) if pk_s is not None and en_s is not None else None, ref_pk, unit,
                               "peak minus end stress, relative to the measured peak"))
    feats.append(RegionFeature(label, "large_strain", "end_stress", en_m, en_s, abs(en_m) or 1.0, unit,
                               f"mean {ycol} over the last {END_FRACTION:.0%} of the strain range"))
    # volumetric response and dilatancy
    vc = _volumetric_column(measured, vcol)
    if vc is not None:
        col, note, floor = vc
        vm = _sorted(measured, xcol, col)[1]
        ev_m = end_state(xm, end_fraction=END_FRACTION, v=vm).mean["v"]
        ev_s = None
        if sim and col in sim:
            ev_s = end_state(xs, end_fraction=END_FRACTION, v=sim[col]).mean["v"]
        ref = abs(ev_m) if floor is None else max(float(np.max(np.abs(vm))), floor)
        feats.append(RegionFeature(label, "volumetric", f"end_{col}", ev_m, ev_s, ref or 1.0,
                                   "kPa" if col == "p_kpa" else ("mm" if col.endswith("_mm") else "-"), note))
        if col != "p_kpa":
            # dilatancy: the volumetric change over the second half of the test (dilation rate x strain),
            # in the volumetric reference; contraction positive for volumetric strain, dilation for dn
            d_m = late_change(xm, vm)
            d_s = late_change(xs, sim[col]) if sim and col in sim and len(xs) else None
            if d_m is not None:
                feats.append(RegionFeature(label, "dilatancy", f"late_change_{col}", d_m, d_s, ref or 1.0,
                                           "mm" if col.endswith("_mm") else "-",
                                           f"change of {col} from mid-test to the end (dilatancy rate x strain)"))
    return feats


def _strength_of(curve: Curve, sim_cols=None):
    """Large-strain strength of a curve (dense: end mean; sparse: the last point)."""
    xcol, ycol, _ = axes_of(curve)
    if sim_cols is None:
        x, y = _sorted(curve, xcol, ycol)
    else:
        x, y = sim_cols[xcol], sim_cols[ycol]
    if len(x) == 0:
        return None
    if len(x) < MIN_DENSE:
        return float(y[-1])
    return end_state(x, end_fraction=END_FRACTION, y=y).mean["y"]


def series_features(measured: list, simulated: list) -> list:
    """Stress-dependence features of the series (see the module docstring)."""
    if len(measured) < 2:
        return []
    sig = np.array([stress_level(m) for m in measured])
    if not np.all(np.isfinite(sig)) or len(set(sig.round(9))) < 2:
        return []
    tm, ts, failed = [], [], False
    for m, s in zip(measured, simulated):
        tm.append(_strength_of(m))
        xcol, ycol, _ = axes_of(m)
        xm = _sorted(m, xcol)[0]
        if s is None or xcol not in s.columns or ycol not in s.columns:
            failed = True
            ts.append(None)
            continue
        cols = _truncate(s, xcol, float(xm[-1]))
        if len(m) < MIN_DENSE:
            ts.append(_interp(cols[xcol], cols[ycol], float(xm[-1])) if len(cols[xcol]) else None)
        else:
            ts.append(_strength_of(m, cols) if len(cols[xcol]) else None)
        failed = failed or ts[-1] is None
    slope_m, icpt_m = np.polyfit(sig, tm, 1)
    slope_s = icpt_s = None
    if not failed:
        slope_s, icpt_s = np.polyfit(sig, ts, 1)
    unit = "kPa"
    mean_m = float(np.mean(np.abs(tm))) or 1.0
    return [
        RegionFeature("series", "stress_dependence", "strength_slope", float(slope_m),
                      None if slope_s is None else float(slope_s), max(abs(float(slope_m)), 0.05), "-",
                      f"slope of the large-strain strength against the {'confining' if measured[0].kind == 'triaxial' else 'normal'} "
                      "stress"),
        RegionFeature("series", "stress_dependence", "strength_intercept", float(icpt_m),
                      None if icpt_s is None else float(icpt_s), mean_m, unit,
                      "intercept of that line at zero stress, relative to the mean measured strength"),
    ]


def _unique_labels(curves):
    seen, out = {}, []
    for c in curves:
        lab = condition_label(c)
        n = seen.get(lab, 0)
        seen[lab] = n + 1
        out.append(lab if n == 0 else f"{lab}#{n + 1}")
    return out


def features(measured: list, simulated: list) -> list:
    """All region features of ``simulated`` (one Curve or None per measured curve)."""
    if len(measured) != len(simulated):
        raise ValueError("one simulated curve (or None) per measured curve")
    out = []
    for m, s, lab in zip(measured, simulated, _unique_labels(measured)):
        out += condition_features(m, s, lab)
    out += series_features(measured, simulated)
    return out


# --- gaps, weights, noise ---------------------------------------------------------------------------

def feature_weights(feats: list) -> np.ndarray:
    """w_k with gap^2 = sum w_k r_k^2: each region present weighs 1 / n_regions, shared by its features."""
    regions = [f.region for f in feats]
    present = sorted(set(regions))
    counts = {r: regions.count(r) for r in present}
    return np.array([1.0 / (len(present) * counts[r]) for r in regions], float)


def residuals(feats: list) -> np.ndarray:
    return np.array([f.residual for f in feats], float)


def gap_of(values, regions: list) -> dict:
    """{'overall': gap, 'regions': {region: gap}} of residuals ``values`` labelled with ``regions``."""
    r = np.asarray(values, float)
    per = {}
    for reg in dict.fromkeys(regions):
        sel = np.array([x == reg for x in regions])
        per[reg] = float(math.sqrt(np.mean(r[sel] ** 2)))
    overall = float(math.sqrt(np.mean([g * g for g in per.values()]))) if per else 0.0
    return {"overall": overall, "regions": per}


def gap(feats: list) -> dict:
    return gap_of(residuals(feats), [f.region for f in feats])


def mean_features(runs: list) -> list:
    """Features with the simulated value averaged over repeated runs (lists of the same features)."""
    base = runs[0]
    out = []
    for k, f in enumerate(base):
        vals = [r[k].simulated for r in runs if r[k].simulated is not None and math.isfinite(r[k].simulated)]
        out.append(RegionFeature(f.condition, f.region, f.name, f.measured,
                                 float(np.mean(vals)) if vals else None, f.reference, f.unit, f.note))
    return out


def noise(runs: list) -> np.ndarray:
    """sigma_k: sample standard deviation of each feature's residual over repeated runs, pooled (RMS) over
    the features of the same region and name (module docstring), at least NOISE_FLOOR."""
    if len(runs) < 2:
        return np.full(len(runs[0]), float("nan"))
    R = np.array([residuals(r) for r in runs])
    sd = R.std(axis=0, ddof=1)
    keys = [(f.region, f.name) for f in runs[0]]
    pooled = np.empty_like(sd)
    for key in dict.fromkeys(keys):
        sel = np.array([k == key for k in keys])
        ok = sel & np.isfinite(sd)
        pooled[sel] = math.sqrt(float(np.mean(sd[ok] ** 2))) if np.any(ok) else float("nan")
    return np.maximum(pooled, NOISE_FLOOR)


def thresholds(sigma, n_seeds: int) -> np.ndarray:
    """Per-feature significance threshold on |r| (module docstring)."""
    return Z_NOISE * np.asarray(sigma, float) * math.sqrt(1.0 + 1.0 / max(1, n_seeds))


def excess_residuals(feats: list, sigma, n_seeds: int) -> np.ndarray:
    """e_k = sign(r_k) max(0, |r_k| - t_k): the part of each residual beyond its noise threshold."""
    r = residuals(feats)
    t = thresholds(sigma, n_seeds)
    t = np.where(np.isfinite(t), t, 0.0)
    return np.sign(r) * np.maximum(0.0, np.abs(r) - t)


def excess_gap(feats: list, sigma, n_seeds: int) -> dict:
    """The gap beyond noise (module docstring): ``gap_of`` the excess residuals; {'overall', 'regions'}."""
    return gap_of(excess_residuals(feats, sigma, n_seeds), [f.region for f in feats])


def disagreement_table(feats: list, sigma=None, n_seeds: int = 1) -> list:
    """The contract's ``disagreement`` rows (with the noise, threshold and significance as extras)."""
    rows = []
    thr = thresholds(sigma, n_seeds) if sigma is not None else [None] * len(feats)
    exc = excess_residuals(feats, sigma, n_seeds) if sigma is not None else [None] * len(feats)
    for f, s, t, e in zip(feats, sigma if sigma is not None else [None] * len(feats), thr, exc):
        row = {"condition": f.condition, "region": f.region, "feature": f.name, "measured": f.measured,
               "simulated": f.simulated, "relative_error": f.relative_error, "unit": f.unit, "note": f.note}
        if s is not None and math.isfinite(s):
            row.update(noise=float(s), threshold=float(t), exceeds_noise=bool(abs(f.residual) > t),
                       excess=float(e))
        rows.append(row)
    return rows


def within_noise(feats: list, sigma, n_seeds: int) -> dict:
    """Per region: gap, noise gap (RMS of the thresholds) and whether the gap is within it."""
    regions = [f.region for f in feats]
    g = gap_of(residuals(feats), regions)
    t = gap_of(thresholds(sigma, n_seeds), regions)
    per = {reg: {"gap": g["regions"][reg], "noise_gap": t["regions"][reg],
                 "within_noise": bool(g["regions"][reg] <= t["regions"][reg])} for reg in g["regions"]}
    return {"regions": per, "gap": g["overall"], "noise_gap": t["overall"],
            "all_within_noise": all(v["within_noise"] for v in per.values())}
