"""Failure criteria fitted in triaxial compression (b = 0) and used to predict other b (paper 002, Sec. 4.3).

Stresses in Pa, geotechnical signs (compression positive), s1 >= s2 >= s3; friction angles in
degrees, phi = asin((s1 - s3) / (s1 + s3)).

Criteria (name: failure condition; parameters):
  drucker_prager:  q = M p                                  (M; a circle in the pi plane)
  mohr_coulomb:    (s1 - s3) / (s1 + s3) = sin(phi)          (phi_deg; phi independent of b)
  matsuoka_nakai:  I1 I2 / I3 = k2                           (k2, Eq. 17)
  lade_duncan:     I1^3 / I3 = k1                            (k1, Eq. 16)
  lade:            (I1^3 / I3 - 27) (I1 / p_a)^m = eta1      (m, eta1, p_a; Lade 1977: the curved
                   form of Eq. 16, k1 = 27 + eta1 (p_a / I1)^m falls with the mean stress)
All criteria are cohesionless (they pass through the origin). Each is calibrated so that it
passes exactly through a single calibration point; with several calibration points it is a
least-squares fit (DP and MC: line through the origin; MN and LD: mean of the invariant ratio;
Lade: straight line of log(k1 - 27) against log(I1 / p_a), which needs two mean stresses).

For given p and b the failure state is found on the ray s = p + t (s1 - s3 direction) with
t = s1 - s3: s1 = p + t(2 - b)/3, s2 = p + t(2b - 1)/3, s3 = p - t(1 + b)/3, solving the
criterion for t (closed form for DP and MC, Brent's method on (0, 3p/(1+b)) otherwise).
Documented result: NaN when a criterion has no failure state with s3 >= 0 (Drucker-Prager with
a large M in extension, the 'non-sensible predictions' of the paper).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from yade_lab.errors import LabInputError
from yade_lab.post._checks import ARRAY, arrays, as_array
from yade_lab.post.fitting import line_through_origin, straight_line
from yade_lab.post.invariants import b_value, deviator_stress, friction_angle_mobilised, mean_stress

ATMOSPHERIC_PRESSURE = 101.325e3  # Pa
CRITERIA = ("drucker_prager", "mohr_coulomb", "matsuoka_nakai", "lade_duncan", "lade")
LABELS = {"drucker_prager": "Drucker-Prager", "mohr_coulomb": "Mohr-Coulomb",
          "matsuoka_nakai": "Matsuoka-Nakai", "lade_duncan": "Lade-Duncan", "lade": "Lade (curved)"}


def stress_state(p, b, t):
    """Principal stresses (s1, s2, s3) for mean stress p, ratio b and difference t = s1 - s3."""
    return p + t * (2 - b) / 3.0, p + t * (2 * b - 1) / 3.0, p - t * (1 + b) / 3.0


def _measure(name, s1, s2, s3):
    s1, s2, s3 = (np.asarray(x, float) for x in (s1, s2, s3))
    with np.errstate(invalid="ignore", divide="ignore"):
        if name == "drucker_prager":
            q = np.sqrt(0.5 * ((s1 - s2) ** 2 + (s2 - s3) ** 2 + (s3 - s1) ** 2))
            return q / ((s1 + s2 + s3) / 3.0)
        if name == "mohr_coulomb":
            hi, lo = np.maximum(np.maximum(s1, s2), s3), np.minimum(np.minimum(s1, s2), s3)
            return (hi - lo) / (hi + lo)
        i1, i2, i3 = s1 + s2 + s3, s1 * s2 + s2 * s3 + s3 * s1, s1 * s2 * s3
        if name == "matsuoka_nakai":
            return i1 * i2 / i3
        return i1 ** 3 / i3  # lade_duncan and lade


@dataclass
class Criterion:
    """A calibrated failure criterion; see the module docstring for names and parameters."""

    name: str
    params: dict
    calibration: dict = field(default_factory=dict)

    @property
    def label(self):
        return LABELS.get(self.name, self.name)

    def measure(self, s1, s2, s3):
        """The criterion's stress measure (q/p, sin(phi_mob), I1 I2/I3 or I1^3/I3) at a state."""
        return _measure(self.name, s1, s2, s3)

    def target(self, p):
        """Value of the measure at failure for mean stress p (Pa)."""
        P = self.params
        if self.name == "drucker_prager":
            return P["M"]
        if self.name == "mohr_coulomb":
            return np.sin(np.radians(P["phi_deg"]))
        if self.name == "matsuoka_nakai":
            return P["k2"]
        if self.name == "lade_duncan":
            return P["k1"]
        return 27.0 + P["eta1"] * (P["p_a"] / (3.0 * np.asarray(p, float))) ** P["m"]

    def failure_ratio(self, s1, s2, s3):
        """measure / target - 1 at a stress state: 0 on the surface, > 0 outside it."""
        p = (np.asarray(s1, float) + s2 + s3) / 3.0
        return self.measure(s1, s2, s3) / self.target(p) - 1.0

    def strength_t(self, p, b):
        """s1 - s3 at failure for mean stress p (Pa) and ratio b; NaN if none with s3 >= 0."""
        p_arr, b_arr = np.broadcast_arrays(np.asarray(p, float), np.asarray(b, float))
        out = np.array([self._t(float(pp), float(bb)) for pp, bb in zip(p_arr.ravel(), b_arr.ravel())])
        out = out.reshape(p_arr.shape)
        return float(out) if out.ndim == 0 else out

    def _t(self, p, b):
        if p <= 0 or not 0 <= b <= 1:
            return float("nan")
        t_max = 3.0 * p / (1.0 + b)
        if self.name == "drucker_prager":
            t = self.params["M"] * p / np.sqrt(1.0 - b + b * b)
            return float(t) if t <= t_max * (1 + 1e-12) else float("nan")
        if self.name == "mohr_coulomb":
            s = np.sin(np.radians(self.params["phi_deg"]))
            return float(2 * p * s / (1 - s * (1 - 2 * b) / 3.0))
        target = float(self.target(p))

        def f(t):
            return float(_measure(self.name, *stress_state(p, b, t))) - target

        lo, hi = 1e-14 * p, t_max * (1 - 1e-13)
        if f(lo) > 0:
            return float("nan")  # the target lies below the isotropic value
        if f(hi) < 0:
            return float("nan")
        return float(optimize.brentq(f, lo, hi, xtol=1e-14 * p, rtol=4 * np.finfo(float).eps, maxiter=500))

    def failure_stresses(self, p, b):
        """(s1, s2, s3) at failure for mean stress p and ratio b."""
        return stress_state(np.asarray(p, float), np.asarray(b, float), self.strength_t(p, b))

    def q_at_failure(self, p, b):
        """Deviator stress q at failure (Pa); q = t sqrt(1 - b + b^2)."""
        b_arr = np.asarray(b, float)
        return self.strength_t(p, b) * np.sqrt(1 - b_arr + b_arr ** 2)

    def friction_angle(self, p, b):
        """Predicted phi = asin((s1 - s3) / (s1 + s3)) in degrees at failure for p and b."""
        s1, _, s3 = self.failure_stresses(p, b)
        with np.errstate(invalid="ignore"):
            out = np.degrees(np.arcsin((s1 - s3) / (s1 + s3)))
        return float(out) if np.ndim(out) == 0 else out

    def to_dict(self):
        return {"name": self.name, "label": self.label, **self.params, "calibration": self.calibration}


def _points(s1, s2, s3, file=ARRAY):
    a, b, c = arrays(file, 1, "a failure criterion", s1=s1, s2=s2, s3=s3)
    st = np.sort(np.vstack([a, b, c]), axis=0)[::-1]
    if np.any(st[2] < 0):
        raise LabInputError(file, "s3", "stress points must be compressive (s3 >= 0) for these criteria")
    if np.any(st[0] - st[2] <= 1e-12 * st[0]):
        raise LabInputError(file, "s1/s3", "an isotropic stress point cannot calibrate a failure criterion")
    return st[0], st[1], st[2]


def fit_criterion(name, s1, s2, s3, p_a=ATMOSPHERIC_PRESSURE, file=ARRAY) -> Criterion:
    """Calibrate criterion ``name`` on stress points at failure (normally the b = 0 tests)."""
    if name not in CRITERIA:
        raise LabInputError(file, "criterion", f"unknown criterion '{name}'; expected one of {', '.join(CRITERIA)}")
    s1, s2, s3 = _points(s1, s2, s3, file)
    n = len(s1)
    p = (s1 + s2 + s3) / 3.0
    calib = {"n_points": n, "p_pa": p.tolist(), "b": np.atleast_1d(b_value(s1, s2, s3)).tolist()}
    if name == "drucker_prager":
        q = np.sqrt(0.5 * ((s1 - s2) ** 2 + (s2 - s3) ** 2 + (s3 - s1) ** 2))
        M, se, _ = line_through_origin(p, q)
        return Criterion(name, {"M": M, "M_se": se}, calib)
    if name == "mohr_coulomb":
        s, se, _ = line_through_origin(s1 + s3, s1 - s3)
        return Criterion(name, {"phi_deg": float(np.degrees(np.arcsin(s)))}, calib)
    m = _measure(name, s1, s2, s3)
    if name == "matsuoka_nakai":
        return Criterion(name, {"k2": float(np.mean(m))}, calib)
    if name == "lade_duncan":
        return Criterion(name, {"k1": float(np.mean(m))}, calib)
    i1 = 3.0 * p
    if len(np.unique(np.round(i1 / i1.max(), 9))) < 2:
        raise LabInputError(file, "p", "Lade's curved criterion needs failure points at two or more mean "
                            "stresses (it fits k1 against p / p_a)")
    a, k, se_a, se_k, _, _ = straight_line(np.log(i1 / p_a), np.log(m - 27.0))
    return Criterion(name, {"m": float(-k), "eta1": float(np.exp(a)), "p_a": float(p_a),
                            "m_se": se_k}, calib)


def calibration_mask(b, b_tolerance=0.02):
    """True for points in triaxial compression: b <= b_tolerance."""
    return np.asarray(b, float) <= b_tolerance


def criteria_table(s1, s2, s3, b_tolerance=0.02, p_a=ATMOSPHERIC_PRESSURE, criteria=CRITERIA,
                   file=ARRAY) -> dict:
    """Calibrate every criterion on the b <= b_tolerance points and predict all points.

    Returns {'points': [{p_pa, q_pa, b, phi_deg}...], 'criteria': {name: {params..., 'phi_pred_deg',
    'phi_error_deg' (predicted - measured), 'q_relative_error', 'rmse_phi_deg', 'max_abs_phi_error_deg'}},
    'skipped': {name: reason}, 'objects': {name: Criterion}}. Lade's curved form is skipped
    (with the reason) when the compression points share one mean stress.
    """
    s1, s2, s3 = _points(s1, s2, s3, file)
    p = mean_stress(s1, s2, s3)
    q = deviator_stress(s1, s2, s3)
    b = np.atleast_1d(b_value(s1, s2, s3))
    p, q = np.atleast_1d(p), np.atleast_1d(q)
    phi = np.atleast_1d(friction_angle_mobilised(s1, s2, s3))
    mask = calibration_mask(b, b_tolerance)
    if not np.any(mask):
        raise LabInputError(file, "b", f"no triaxial-compression point (b <= {b_tolerance}) to calibrate the criteria")
    out = {"points": [{"p_pa": float(pp), "q_pa": float(qq), "b": float(bb), "phi_deg": float(ff)}
                      for pp, qq, bb, ff in zip(p, q, b, phi)],
           "criteria": {}, "skipped": {}, "objects": {}}
    for name in criteria:
        try:
            crit = fit_criterion(name, s1[mask], s2[mask], s3[mask], p_a=p_a, file=file)
        except LabInputError as exc:
            out["skipped"][name] = exc.rule
            continue
        phi_pred = np.atleast_1d(crit.friction_angle(p, b))
        q_pred = np.atleast_1d(crit.q_at_failure(p, b))
        err = phi_pred - phi
        finite = np.isfinite(err)
        out["objects"][name] = crit
        out["criteria"][name] = {
            **crit.to_dict(),
            "phi_pred_deg": phi_pred.tolist(),
            "phi_error_deg": err.tolist(),
            "q_relative_error": ((q_pred - q) / q).tolist(),
            "rmse_phi_deg": float(np.sqrt(np.mean(err[finite] ** 2))) if np.any(finite) else float("nan"),
            "max_abs_phi_error_deg": float(np.max(np.abs(err[finite]))) if np.any(finite) else float("nan"),
            "n_tensile_predictions": int(np.sum(~finite)),
        }
    return out


def friction_angle_curve(criterion: Criterion, p, b_values=None):
    """(b, phi_deg) of a criterion at mean stress p for b from 0 to 1 (101 values by default)."""
    b = np.linspace(0.0, 1.0, 101) if b_values is None else as_array(b_values, "b")
    return b, np.atleast_1d(criterion.friction_angle(np.full_like(b, float(p)), b))


_PI_ANGLES = np.radians([90.0, 210.0, 330.0])


def pi_plane_coordinates(s1, s2, s3):
    """(x, y) of stress states in the deviatoric (pi) plane, Pa; axis 1 points up (+y),
    axis 2 at 210 degrees, axis 3 at 330 degrees; radius sqrt(2/3) q."""
    s = np.vstack([np.atleast_1d(np.asarray(v, float)) for v in (s1, s2, s3)])
    k = np.sqrt(2.0 / 3.0)
    return k * (np.cos(_PI_ANGLES) @ s), k * (np.sin(_PI_ANGLES) @ s)


def pi_plane_trace(criterion: Criterion, p, n_per_sextant=61):
    """Closed trace (x, y) of a criterion in the pi plane at mean stress p (Pa).

    The surface is isotropic, so the sextant computed for b in [0, 1] is repeated for the six
    orderings of the principal stresses. NaN points (no failure state) are dropped, except that
    the Drucker-Prager circle is drawn in full even where it reaches tension (s3 < 0).
    """
    b = np.linspace(0.0, 1.0, n_per_sextant)
    if criterion.name == "drucker_prager":  # a circle; drawn in full, tension included
        t = criterion.params["M"] * float(p) / np.sqrt(1.0 - b + b * b)
        hi, mid, lo = stress_state(float(p), b, t)
    else:
        hi, mid, lo = criterion.failure_stresses(np.full_like(b, float(p)), b)
    xs, ys = [], []
    for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        axes = [None, None, None]
        for value, axis in zip((hi, mid, lo), perm):
            axes[axis] = value
        x, y = pi_plane_coordinates(*axes)
        xs.append(x)
        ys.append(y)
    x, y = np.concatenate(xs), np.concatenate(ys)
    keep = np.isfinite(x) & np.isfinite(y)
    x, y = x[keep], y[keep]
    order = np.argsort(np.arctan2(y, x))
    x, y = x[order], y[order]
    return np.append(x, x[:1]), np.append(y, y[:1])


def meridian_trace(criterion: Criterion, p_values, b=0.0):
    """q at failure (Pa) against p (Pa) at fixed b: the trace in the meridian (p-q) plane."""
    p = as_array(p_values, "p_values")
    return p, np.atleast_1d(criterion.q_at_failure(p, np.full_like(p, float(b))))
