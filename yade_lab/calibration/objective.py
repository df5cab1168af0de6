"""The calibration objective: features a geotechnical engineer judges a fit by, normalised and weighted.

Pure functions on ``yade_lab.measured.Curve`` objects (measured and simulated curves in the
contract CSV format); no YADE. Every feature is a *signed normalised residual*
``r = (simulated - measured) / scale`` (the whole-curve error is an RMS and so unsigned); the
objective of a set of conditions is the weighted RMS of the residuals::

    J = sqrt( sum_k w_k r_k^2 / sum_k w_k )

so J = 0.03 reads "a typical feature is off by 3 % of its measured value". The simulated curve is
first cut to the measured range of the loading axis (axial strain, shear strain or shear
displacement), so both are judged over the same strains.

Per condition (one measured curve), for a *dense* curve (at least ``MIN_DENSE`` = 5 points):

=================  ======================================================  ==========================
feature            definition                                              scale (normalisation)
=================  ======================================================  ==========================
``stiffness``      secant slope between the first measured strain x0 and   measured secant
                   x_s = x0 + 5 % of the measured strain range
``peak``           peak stress (``post.states.find_peak``: smoothed         measured peak
                   maximum)
``strain_at_peak`` strain at that peak (only if the measured curve has a   measured strain range
                   distinct peak)
``end``            large-strain / critical strength: mean stress over the  measured end strength
                   last 10 % of the strain range (``post.states.end_state``)
``volumetric``     end value of the volumetric response: volumetric strain max(max|measured|, 1e-3),
                   (triaxial, drained), p' (undrained: the excess pore     measured p',
                   pressure u = p0 + q/3 - p'), normal displacement        max(max|measured|, 0.1 mm)
                   (direct shear, dilation positive)
``curve``          RMS over the measured points of (sim - meas)            max |measured stress|
=================  ======================================================  ==========================

For a *sparse* curve (fewer than 5 points, e.g. a single strength at 5 % shear strain) only
``points``: one residual per measured point, the simulated stress interpolated at the measured
strain, scale |measured stress| at that point.

Per series (all conditions of one experiment together):

* triaxial: ``phi_peak`` and ``phi_cs``, the friction angles of the q-p' lines through the origin
  of the peak states and of the end (critical) states (M = 6 sin(phi) / (3 - sin(phi)),
  ``post.strength.friction_angle_from_qp``); p' from the ``p_kpa`` column (or sigma3 + q/3 for a
  drained test); scale: the measured angle.
* direct shear: ``mc_phi`` and ``mc_c``, the Mohr-Coulomb envelope of the end strengths
  (``post.shear.mohr_coulomb_envelope``, at least two normal stresses); scales: the measured
  angle and the mean measured strength.

Weights: ``defaults.DEFAULT_WEIGHTS``, overridable per feature (case key ``weights``). A feature's
weight is shared among the conditions that have it (``points``: among all points), so each
feature weighs the same whatever the number of conditions; a block (experiment) of a
multi-experiment case multiplies its features by its own weight. A simulation that failed, or a
feature that cannot be computed from the simulated curve, counts as a residual of
``FAILED_RESIDUAL`` = 1 (100 %).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import LabInputError
from ..measured import Curve
from ..post.shear import mohr_coulomb_envelope
from ..post.states import end_state, find_peak
from ..post.strength import friction_angle_from_qp
from .defaults import AXES, DEFAULT_WEIGHTS

MIN_DENSE = 5
SMALL_STRAIN_FRACTION = 0.05
END_FRACTION = 0.1
FAILED_RESIDUAL = 1.0

REGIONS = {"stiffness": "small-strain stiffness", "peak": "peak", "strain_at_peak": "peak",
           "end": "large-strain", "volumetric": "volumetric", "points": "points", "curve": "whole curve",
           "phi_peak": "peak", "phi_cs": "large-strain", "mc_phi": "strength envelope",
           "mc_c": "strength envelope"}


@dataclass
class Feature:
    """One normalised comparison between a measured and a simulated curve (or series)."""

    name: str
    condition: str
    measured: float
    simulated: float | None
    scale: float
    weight: float = 1.0
    signed: bool = True
    note: str = ""
    x: float | None = None     # strain of a 'points' feature

    @property
    def region(self) -> str:
        return REGIONS.get(self.name, self.name)

    @property
    def residual(self) -> float:
        if self.simulated is None or not math.isfinite(self.simulated):
            return FAILED_RESIDUAL
        if not self.signed:
            return float(self.simulated)
        return float((self.simulated - self.measured) / self.scale)

    @property
    def relative_error(self) -> float | None:
        if self.simulated is None:
            return None
        if not self.signed:
            return float(self.simulated)
        return float((self.simulated - self.measured) / abs(self.measured)) if self.measured else None

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(region=self.region, residual=self.residual, relative_error=self.relative_error)
        return d


@dataclass
class Evaluation:
    """The features of one simulated point against the measurements, and the objective J."""

    features: list

    @property
    def residuals(self) -> np.ndarray:
        return np.array([f.residual for f in self.features], float)

    @property
    def weights(self) -> np.ndarray:
        return np.array([f.weight for f in self.features], float)

    @property
    def names(self) -> list:
        return [f"{f.condition}:{f.name}" + (f"@{f.x:g}" if f.x is not None else "") for f in self.features]

    @property
    def value(self) -> float:
        return objective_value(self.residuals, self.weights)

    def to_dict(self) -> dict:
        return {"objective": self.value, "features": [f.to_dict() for f in self.features]}


def objective_value(residuals, weights) -> float:
    r, w = np.asarray(residuals, float), np.asarray(weights, float)
    if w.sum() <= 0:
        return 0.0
    return float(math.sqrt(np.sum(w * r * r) / np.sum(w)))


# --- helpers -------------------------------------------------------------------------------------------

def axes_of(curve: Curve):
    """(x column, y column, volumetric column or None) of a measured curve."""
    ax = AXES[curve.kind]
    x = next((c for c in ax["x"] if c in curve.columns), None)
    if x is None:
        raise LabInputError(curve.source or "<curve>", ax["x"][0], f"a {curve.kind} curve needs one of {ax['x']}")
    vol = next((c for c in ax["volumetric"] if c in curve.columns), None)
    return x, ax["y"], vol


def _sorted_xy(curve, xcol, ycol):
    x = np.asarray(curve.columns[xcol], float)
    y = np.asarray(curve.columns[ycol], float)
    order = np.argsort(x, kind="stable")
    return x[order], y[order]


def _truncate(sim: Curve, xcol, xmax):
    """The simulated curve's columns cut at x <= xmax (x made monotone; the end point interpolated)."""
    x = np.maximum.accumulate(np.asarray(sim.columns[xcol], float))
    keep = x <= xmax * (1 + 1e-9) + 1e-15
    out = {k: np.asarray(v, float)[keep] for k, v in sim.columns.items()}
    if keep.sum() and x[keep][-1] < xmax * (1 - 1e-9) and x[-1] >= xmax:
        for k, v in sim.columns.items():
            val = xmax if k == xcol else float(np.interp(xmax, x, np.asarray(v, float)))
            out[k] = np.append(out[k], val)
    return out


def _interp(xs, ys, x0):
    if len(xs) == 0 or x0 < xs[0] - 1e-12 or x0 > xs[-1] * (1 + 1e-9) + 1e-15:
        return None
    return float(np.interp(x0, xs, ys))


def is_dense(curve: Curve) -> bool:
    return len(curve) >= MIN_DENSE


def _p_of(curve_cols, metadata, drainage):
    if "p_kpa" in curve_cols:
        return np.asarray(curve_cols["p_kpa"], float)
    if drainage == "drained" and "q_kpa" in curve_cols:
        return float(metadata["confining_stress_kpa"]) + np.asarray(curve_cols["q_kpa"], float) / 3.0
    return None


# --- per-condition features --------------------------------------------------------------------------

def condition_label(curve: Curve) -> str:
    md = curve.metadata
    if curve.kind == "triaxial":
        return f"{md.get('drainage', '')}-ocr{float(md.get('ocr', 1) or 1):g}-{float(md['confining_stress_kpa']):g}kpa"
    if curve.kind == "direct_shear":
        return f"shear-{float(md['normal_stress_kpa']):g}kpa"
    return f"b{float(md.get('b', 0)):g}-{float(md.get('mean_stress_kpa', 0)):g}kpa"


def curve_features(measured: Curve, simulated: Curve | None, label: str | None = None) -> list:
    """Features of one condition (unit weights; ``weigh`` distributes the case's weights)."""
    label = label or condition_label(measured)
    xcol, ycol, vcol = axes_of(measured)
    xm, ym = _sorted_xy(measured, xcol, ycol)
    feats = []
    sim_cols = None
    if simulated is not None and xcol in simulated.columns and ycol in simulated.columns:
        sim_cols = _truncate(simulated, xcol, float(xm[-1]))
        if len(sim_cols[xcol]) == 0:
            sim_cols = None
    xs = sim_cols[xcol] if sim_cols else np.array([])
    ys = sim_cols[ycol] if sim_cols else np.array([])
    src = measured.source or label
    if not is_dense(measured):
        ref = float(np.max(np.abs(ym))) or 1.0
        for x0, y0 in zip(xm, ym):
            sim = _interp(xs, ys, float(x0)) if sim_cols else None
            feats.append(Feature("points", label, float(y0), sim, abs(float(y0)) or ref, x=float(x0),
                                 note=f"{ycol} at {xcol} = {x0:g}"))
        return feats
    x_range = float(xm[-1] - xm[0]) or 1.0
    # small-strain secant stiffness
    x0 = float(xm[0])
    x_s = x0 + SMALL_STRAIN_FRACTION * x_range
    if not np.any((xm > x0) & (xm <= x_s * (1 + 1e-9))):
        x_s = float(xm[1])
    e_meas = (float(np.interp(x_s, xm, ym)) - float(ym[0])) / (x_s - x0)
    e_sim = None
    if sim_cols:
        a, b = _interp(xs, ys, x0), _interp(xs, ys, x_s)
        if a is not None and b is not None:
            e_sim = (b - a) / (x_s - x0)
    feats.append(Feature("stiffness", label, e_meas, e_sim, abs(e_meas) or 1.0,
                         note=f"secant {ycol} / {xcol} from {x0:g} to {x_s:g}"))
    # peak and strain at the peak
    pk_m = find_peak(xm, ym, end_fraction=END_FRACTION, file=src)
    pk_s = find_peak(xs, ys, end_fraction=END_FRACTION, file=src) if len(xs) else None
    feats.append(Feature("peak", label, pk_m.value, pk_s.value if pk_s else None, abs(pk_m.value) or 1.0,
                         note="smoothed maximum" + ("" if pk_m.has_peak else " (measured curve has no distinct peak)")))
    if pk_m.has_peak:
        feats.append(Feature("strain_at_peak", label, pk_m.strain, pk_s.strain if pk_s else None, x_range,
                             note=f"{xcol} at the peak, relative to the measured range"))
    # end / critical state
    en_m = end_state(xm, end_fraction=END_FRACTION, file=src, y=ym)
    en_s = end_state(xs, end_fraction=END_FRACTION, file=src, y=ys) if len(xs) else None
    feats.append(Feature("end", label, en_m.mean["y"], en_s.mean["y"] if en_s else None, abs(en_m.mean["y"]) or 1.0,
                         note=f"mean {ycol} over the last {END_FRACTION:.0%} of the strain range"))
    # volumetric response
    vol = _volumetric(measured, sim_cols, xcol, vcol, xm, label, src)
    if vol is not None:
        feats.append(vol)
    # whole curve
    if sim_cols:
        inside = xm <= xs[-1] * (1 + 1e-9)
        err = np.interp(xm[inside], xs, ys) - ym[inside]
        rms = float(np.sqrt(np.mean(err ** 2))) / (float(np.max(np.abs(ym))) or 1.0) if inside.any() else None
    else:
        rms = None
    feats.append(Feature("curve", label, 0.0, rms, 1.0, signed=False,
                         note=f"RMS of {ycol} over the measured points / max |measured|"))
    return feats


def _volumetric(measured, sim_cols, xcol, vcol, xm, label, src):
    order = np.argsort(np.asarray(measured.columns[xcol], float), kind="stable")
    xs = sim_cols[xcol] if sim_cols else None
    if measured.kind == "triaxial" and str(measured.metadata.get("drainage", "")).lower() == "undrained":
        if "p_kpa" not in measured.columns:
            return None
        pm = np.asarray(measured.columns["p_kpa"], float)[order]
        em = end_state(xm, end_fraction=END_FRACTION, file=src, p=pm).mean["p"]
        es = None
        if sim_cols and "p_kpa" in sim_cols:
            es = end_state(xs, end_fraction=END_FRACTION, file=src, p=sim_cols["p_kpa"]).mean["p"]
        return Feature("volumetric", label, em, es, abs(em) or 1.0,
                       note="undrained: p' at the end (excess pore pressure u = p0 + q/3 - p')")
    if vcol is None:
        return None
    vm = np.asarray(measured.columns[vcol], float)[order]
    em = end_state(xm, end_fraction=END_FRACTION, file=src, v=vm).mean["v"]
    es = None
    if sim_cols and vcol in sim_cols:
        es = end_state(xs, end_fraction=END_FRACTION, file=src, v=sim_cols[vcol]).mean["v"]
    floor = 1e-3 if vcol == "volumetric_strain" else 0.1
    return Feature("volumetric", label, em, es, max(float(np.max(np.abs(vm))), floor),
                   note=f"{vcol} at the end")


# --- series features ---------------------------------------------------------------------------------

def _triaxial_states(curve_cols, metadata, xcol, src, xmax=None):
    """(peak (p, q), end (p, q)) of a triaxial curve, or None without p'."""
    drainage = str(metadata.get("drainage", "")).lower()
    x = np.asarray(curve_cols[xcol], float)
    q = np.asarray(curve_cols["q_kpa"], float)
    p = _p_of(curve_cols, metadata, drainage)
    if p is None or len(x) == 0:
        return None
    order = np.argsort(x, kind="stable")
    x, q, p = x[order], q[order], p[order]
    pk = find_peak(x, q, end_fraction=END_FRACTION, file=src)
    en = end_state(x, end_fraction=END_FRACTION, file=src, q=q, p=p)
    return (float(p[pk.index]), pk.value), (en.mean["p"], en.mean["q"])


def _phi(points):
    pts = [pq for pq in points if pq[0] > 0]
    if not pts:
        return None
    try:
        return friction_angle_from_qp(np.array([a for a, _ in pts]) * 1e3, np.array([b for _, b in pts]) * 1e3)["phi_deg"]
    except LabInputError:
        return None


def series_features(measured: list, simulated: list) -> list:
    """Series-level features of one experiment's conditions (see the module docstring)."""
    if not measured:
        return []
    kind = measured[0].kind
    feats = []
    if kind == "triaxial":
        mpk, mcs, spk, scs, failed = [], [], [], [], False
        for m, s in zip(measured, simulated):
            xcol, _, _ = axes_of(m)
            st = _triaxial_states(m.columns, m.metadata, xcol, m.source)
            if st is None:
                continue
            mpk.append(st[0])
            mcs.append(st[1])
            if s is None:
                failed = True
                continue
            cols = _truncate(s, xcol, float(np.max(m.columns[xcol])))
            ss = _triaxial_states(cols, s.metadata, xcol, m.source) if len(cols[xcol]) else None
            if ss is None:
                failed = True
                continue
            spk.append(ss[0])
            scs.append(ss[1])
        for name, mm, sm in (("phi_peak", mpk, spk), ("phi_cs", mcs, scs)):
            phi_m = _phi(mm)
            if phi_m is None:
                continue
            phi_s = None if failed else _phi(sm)
            feats.append(Feature(name, "series", phi_m, phi_s, abs(phi_m) or 1.0,
                                 note=f"friction angle (deg) of the q-p' line through the {len(mm)} "
                                      f"{'peak' if name == 'phi_peak' else 'end (critical)'} states"))
    elif kind == "direct_shear":
        sn, tm, ts, failed = [], [], [], False
        for m, s in zip(measured, simulated):
            xcol, ycol, _ = axes_of(m)
            xm, ym = _sorted_xy(m, xcol, ycol)
            sn.append(float(m.metadata["normal_stress_kpa"]))
            tm.append(end_state(xm, end_fraction=END_FRACTION, y=ym).mean["y"])
            if s is None or xcol not in s.columns:
                failed = True
                continue
            cols = _truncate(s, xcol, float(xm[-1]))
            if not len(cols[xcol]) or cols[xcol][-1] < xm[-1] * (1 - 1e-6):
                failed = True
                continue
            ts.append(end_state(cols[xcol], end_fraction=END_FRACTION, y=cols[ycol]).mean["y"])
        if len(set(sn)) >= 2:
            em = mohr_coulomb_envelope(np.array(sn) * 1e3, np.array(tm) * 1e3)
            es = None if failed else mohr_coulomb_envelope(np.array(sn) * 1e3, np.array(ts) * 1e3)
            feats.append(Feature("mc_phi", "series", em["phi_deg"], es["phi_deg"] if es else None,
                                 abs(em["phi_deg"]) or 1.0, note="Mohr-Coulomb friction angle (deg) of the end strengths"))
            feats.append(Feature("mc_c", "series", em["c_pa"] / 1e3, es["c_pa"] / 1e3 if es else None,
                                 float(np.mean(np.abs(tm))) or 1.0,
                                 note="Mohr-Coulomb cohesion (kPa), relative to the mean measured strength"))
    return feats


# --- weighting and the whole evaluation ----------------------------------------------------------------

def weigh(features: list, weights: dict | None = None, block_weight: float = 1.0) -> list:
    """Set each feature's weight: the feature's weight shared among its occurrences, times the block's."""
    w = dict(DEFAULT_WEIGHTS)
    w.update(weights or {})
    counts = {}
    for f in features:
        counts[f.name] = counts.get(f.name, 0) + 1
    for f in features:
        f.weight = block_weight * w.get(f.name, 0.0) / counts[f.name]
    return features


def evaluate(measured: list, simulated: list, weights: dict | None = None, blocks: list | None = None) -> Evaluation:
    """All features of ``simulated`` (one curve or None per measured curve) against ``measured``.

    ``blocks``: list of (start, stop, block_weight) slices of the lists that form one experiment
    each (default: one block of everything); series features are computed per block.
    """
    if len(measured) != len(simulated):
        raise ValueError("one simulated curve (or None) per measured curve")
    blocks = blocks or [(0, len(measured), 1.0)]
    feats = []
    for a, b, bw in blocks:
        block = []
        labels = _unique_labels(measured[a:b])
        for m, s, lab in zip(measured[a:b], simulated[a:b], labels):
            block += curve_features(m, s, lab)
        block += series_features(measured[a:b], simulated[a:b])
        feats += weigh(block, weights, bw)
    return Evaluation(feats)


def _unique_labels(curves):
    labels = [condition_label(c) for c in curves]
    seen = {}
    out = []
    for lab in labels:
        n = seen.get(lab, 0)
        seen[lab] = n + 1
        out.append(lab if n == 0 else f"{lab}#{n + 1}")
    return out
