"""Post-process contract CSV files (measured or simulated): fitted numbers as JSON, plots as PNG.

``main(files, out)`` reads every file, analyses each one, then each series (all files of one
kind together), writes ``<out>/post.json`` and PNG plots in ``<out>``, and returns the JSON
content as a dict. User-facing numbers are in kPa (keys ending ``_kpa``), degrees (``_deg``)
and strain fractions. Bad CSV files raise LabInputError; an analysis that the data do not allow
(too few points, undrained test without p', no b = 0 test, ...) is left out with a note in
``notes``. HDF5 run files are read with ``yade_lab.results.read_run`` when that exists, and
skipped with a message otherwise.

Command line: ``python -m yade_lab.post.cli FILE... --out DIR``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile

import numpy as np

from yade_lab.errors import LabError, LabInputError
from yade_lab.measured import Curve, read_curve
from yade_lab.post import plots
from yade_lab.post.criteria import criteria_table
from yade_lab.post.dilatancy import (dilatancy_angle_direct_shear, dilatancy_angle_triaxial,
                                     fit_all_stress_dilatancy, fit_lode_dependence,
                                     max_dilatancy_angle, stress_dilatancy_data)
from yade_lab.post.invariants import (deviatoric_strain, friction_angle_mobilised, lode_angle_from_b,
                                      octahedral_modulus, principal_stresses_from_pqb)
from yade_lab.post.shear import mohr_coulomb_envelope
from yade_lab.post.states import end_state, find_peak, value_at
from yade_lab.post.strains import deviatoric_strain_ratios, fit_principal_strain_relations, plane_strain_b
from yade_lab.post.strength import friction_angle_from_M, friction_angle_from_qp

KPA = 1e3
H5_SUFFIXES = (".h5", ".hdf5")
END_FRACTION = 0.1          # critical / end state: last 10 % of the strain range
DIRECT_SHEAR_STRAIN = 0.05  # the end shear strength of paper 000 is read at 5 % shear strain


def _clean(obj):
    """JSON-safe copy: numpy to Python, NaN/inf to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_clean(v) for v in obj.tolist()]
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def _write_json(path, obj):
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".post.json.", suffix=".part", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(obj, fh, indent=2, allow_nan=False)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def _fit_dict_kpa(d, pa_keys=("rmse_pa", "c_pa", "c_se_pa")):
    out = {}
    for k, v in d.items():
        if k in pa_keys:
            out[k[:-3] + "_kpa"] = v / KPA
        else:
            out[k] = v
    return out


def _phi_single(p, q, notes, what):
    """phi (compression) of one state through the origin, or None with a note."""
    if p is None or p <= 0:
        return None
    M = q / p
    try:
        return friction_angle_from_M(M, "compression")
    except LabInputError as exc:
        notes.append(f"{what}: {exc.rule}")
        return None


# --- per-file analyses ---------------------------------------------------------------------------

def _triaxial(c: Curve, notes: list) -> tuple[dict, dict]:
    eps_a = c.columns["axial_strain"]
    q = c.columns["q_kpa"] * KPA
    drainage = str(c.metadata["drainage"]).lower()
    sigma3 = float(c.metadata["confining_stress_kpa"]) * KPA
    if "p_kpa" in c.columns:
        p, p_source = c.columns["p_kpa"] * KPA, "column p_kpa"
    elif drainage == "drained":
        p, p_source = sigma3 + q / 3.0, "confining stress + q/3 (drained, constant cell pressure)"
    else:
        p, p_source = None, None
        notes.append(f"{c.label}: undrained test without p_kpa: p' unknown, no friction angles")
    res = {"kind": "triaxial", "source": c.source, "n_points": len(c), "drainage": drainage,
           "confining_stress_kpa": sigma3 / KPA, "ocr": c.metadata.get("ocr"), "p_source": p_source}
    peak = find_peak(eps_a, q, end_fraction=END_FRACTION, file=c.source)
    res["peak"] = {"has_peak": peak.has_peak, "reason": peak.reason, "axial_strain": peak.strain,
                   "q_kpa": peak.value / KPA, "q_raw_kpa": peak.raw_value / KPA,
                   "drop_to_end": peak.drop}
    quantities = {"q": q} if p is None else {"q": q, "p": p}
    end = end_state(eps_a, end_fraction=END_FRACTION, file=c.source, **quantities)
    res["critical_state"] = {"steady": end.steady, "axial_strain_from": end.strain_from,
                             "axial_strain_to": end.strain_to, "n_points": end.n_points,
                             "q_kpa": end.mean["q"] / KPA, "q_std_kpa": end.std["q"] / KPA,
                             "q_drift": end.drift["q"]}
    state = {"peak": None, "critical": None}
    if p is not None:
        # p at the peak: mean of p over the same smoothing window as q is not needed; use p there
        p_peak = float(p[peak.index])
        res["peak"]["p_kpa"] = p_peak / KPA
        res["peak"]["phi_deg"] = _phi_single(p_peak, peak.value, notes, f"{c.label} peak")
        res["critical_state"].update({"p_kpa": end.mean["p"] / KPA, "p_std_kpa": end.std["p"] / KPA,
                                      "p_drift": end.drift["p"]})
        res["critical_state"]["phi_deg"] = _phi_single(end.mean["p"], end.mean["q"], notes,
                                                       f"{c.label} critical state")
        state = {"peak": (p_peak, peak.value), "critical": (end.mean["p"], end.mean["q"])}
    eps_v = c.columns.get("volumetric_strain")
    if eps_v is None and drainage == "undrained":
        eps_v = np.zeros_like(eps_a)
    if eps_v is not None:
        eps_d = eps_a - eps_v / 3.0
        if len(c) >= 5:
            g = octahedral_modulus(q, eps_d)
            if np.isfinite(g[0]):
                res["initial_octahedral_modulus_kpa"] = float(g[0]) / KPA
        if "volumetric_strain" in c.columns and len(c) >= 3:
            res["dilatancy_angle"] = max_dilatancy_angle(dilatancy_angle_triaxial(eps_a, eps_v))
        if p is not None and "volumetric_strain" in c.columns and len(c) >= 5:
            try:
                eta, d = stress_dilatancy_data(p, q, eps_v, eps_d, file=c.source)
                fits = fit_all_stress_dilatancy(eta, d)
                res["stress_dilatancy"] = {k: f.to_dict() for k, f in fits.items()}
                state["dilatancy"] = (eta, d, fits)
            except LabInputError as exc:
                notes.append(f"{c.label}: stress-dilatancy fit skipped: {exc.rule}")
    state.update({"eps_a": eps_a, "q": q, "p": p, "eps_v": c.columns.get("volumetric_strain")})
    return res, state


def _direct_shear(c: Curve, notes: list) -> tuple[dict, dict]:
    tau = c.columns["shear_stress_kpa"] * KPA
    sigma_n = float(c.metadata["normal_stress_kpa"]) * KPA
    if "shear_strain" in c.columns:
        x, x_name = c.columns["shear_strain"], "shear_strain"
    else:
        x, x_name = c.columns["shear_displacement_mm"] * 1e-3, "shear_displacement_m"
    res = {"kind": "direct_shear", "source": c.source, "n_points": len(c), "normal_stress_kpa": sigma_n / KPA,
           "x": x_name}
    peak = find_peak(x, tau, end_fraction=END_FRACTION, file=c.source)
    res["peak"] = {"has_peak": peak.has_peak, "reason": peak.reason, x_name: peak.strain,
                   "shear_stress_kpa": peak.value / KPA, "shear_stress_raw_kpa": peak.raw_value / KPA}
    end = end_state(x, end_fraction=END_FRACTION, file=c.source, tau=tau)
    res["end"] = {"steady": end.steady, "shear_stress_kpa": end.mean["tau"] / KPA,
                  "shear_stress_std_kpa": end.std["tau"] / KPA, "drift": end.drift["tau"],
                  f"{x_name}_from": end.strain_from, f"{x_name}_to": end.strain_to}
    state = {"sigma_n": sigma_n, "peak": peak.value, "end": end.mean["tau"], "x": x, "x_name": x_name,
             "tau": tau, "at_5pct": None}
    if x_name == "shear_strain":
        if np.all(np.diff(x) >= 0) and x[0] <= DIRECT_SHEAR_STRAIN <= x[-1]:
            t5 = value_at(x, tau, DIRECT_SHEAR_STRAIN, file=c.source, key="shear_strain")
            res["shear_stress_at_5pct_strain_kpa"] = t5 / KPA
            state["at_5pct"] = t5
        else:
            notes.append(f"{c.label}: shear strain does not reach {DIRECT_SHEAR_STRAIN:.0%} (or is not "
                         "increasing): no strength at 5 % strain")
    if "normal_displacement_mm" in c.columns and "shear_displacement_mm" in c.columns and len(c) >= 3:
        psi = dilatancy_angle_direct_shear(c.columns["shear_displacement_mm"], c.columns["normal_displacement_mm"])
        res["dilatancy_angle"] = max_dilatancy_angle(psi)
        state["normal_displacement"] = (c.columns["shear_displacement_mm"], c.columns["normal_displacement_mm"])
    return res, state


def _true_triaxial(c: Curve, notes: list) -> tuple[dict, dict]:
    e1 = c.columns["major_strain"]
    q = c.columns["q_kpa"] * KPA
    b = float(c.metadata["b"])
    p_meta = float(c.metadata["mean_stress_kpa"]) * KPA
    p = c.columns["p_kpa"] * KPA if "p_kpa" in c.columns else np.full_like(q, p_meta)
    res = {"kind": "true_triaxial", "source": c.source, "n_points": len(c), "b": b,
           "mean_stress_kpa": p_meta / KPA, "lode_angle_deg": float(np.degrees(lode_angle_from_b(b)))}
    peak = find_peak(e1, q, end_fraction=END_FRACTION, file=c.source)
    pf, qf = float(p[peak.index]), peak.value
    s1, s2, s3 = principal_stresses_from_pqb(pf, qf, b)
    res["failure"] = {"has_peak": peak.has_peak, "reason": peak.reason, "major_strain": peak.strain,
                      "q_kpa": qf / KPA, "p_kpa": pf / KPA, "s1_kpa": s1 / KPA, "s2_kpa": s2 / KPA,
                      "s3_kpa": s3 / KPA, "phi_deg": friction_angle_mobilised(s1, s2, s3)}
    state = {"b": b, "failure": (s1, s2, s3), "e1": e1, "q": q, "p": p}
    eps2, eps3 = c.columns.get("strain_2"), c.columns.get("strain_3")
    eps_v = c.columns.get("volumetric_strain")
    if eps2 is not None and eps3 is not None:
        if eps_v is None:
            eps_v = e1 + eps2 + eps3
        eps_d = deviatoric_strain(e1, eps2, eps3)
        try:
            ratios = deviatoric_strain_ratios(e1, eps2, eps3, file=c.source)
            res["strain_ratios"] = ratios
            state["ratios"] = ratios
        except LabInputError as exc:
            notes.append(f"{c.label}: strain ratios skipped: {exc.rule}")
    elif eps_v is not None and b <= 1e-9:
        eps_d = e1 - eps_v / 3.0  # triaxial compression: e2 = e3
    else:
        eps_d = None
        if eps_v is not None:
            notes.append(f"{c.label}: no strain_2/strain_3 at b = {b:g}: eps_d unknown, no dilatancy fit")
    if eps_d is not None and eps_v is not None and len(c) >= 5:
        try:
            eta, d = stress_dilatancy_data(p, q, eps_v, eps_d, file=c.source)
            fits = fit_all_stress_dilatancy(eta, d)
            res["stress_dilatancy"] = {k: f.to_dict() for k, f in fits.items()}
            state["dilatancy"] = (eta, d, fits)
        except LabInputError as exc:
            notes.append(f"{c.label}: stress-dilatancy fit skipped: {exc.rule}")
    return res, state


# --- series ----------------------------------------------------------------------------------------

def _plot(filename, fn, *args, out, plots_done, notes, **kw):
    path = os.path.join(out, filename)
    try:
        fn(*args, path, **kw)
        plots_done.append(path)
    except (LabError, ValueError, np.linalg.LinAlgError) as exc:
        notes.append(f"plot {filename} skipped: {exc}")


def _triaxial_series(items, out, notes, plots_done):
    series = {"n_files": len(items)}
    for which, mode_key in (("peak", "peak"), ("critical", "critical_state")):
        pts = [(lab, st[which]) for lab, res, st in items if st[which] is not None]
        if not pts:
            notes.append(f"triaxial series: no {mode_key} point with p' known")
            continue
        p = np.array([v[0] for _, v in pts])
        q = np.array([v[1] for _, v in pts])
        try:
            fit = friction_angle_from_qp(p, q, "compression")
        except LabInputError as exc:
            notes.append(f"triaxial series {mode_key}: {exc.rule}")
            continue
        fit["rmse_kpa"] = fit.pop("rmse_pa") / KPA
        fit["files"] = [lab for lab, _ in pts]
        fit["points_p_kpa"] = (p / KPA).tolist()
        fit["points_q_kpa"] = (q / KPA).tolist()
        series[mode_key] = fit
    series["tests_without_peak"] = [lab for lab, res, _ in items if not res["peak"]["has_peak"]]
    # the end state is a critical state only where it is steady (see states.end_state)
    series["tests_end_state_not_steady"] = [lab for lab, res, _ in items if not res["critical_state"]["steady"]]
    _plot("triaxial_q_axial_strain.png", plots.plot_curves,
          [(lab, st["eps_a"], st["q"]) for lab, _, st in items], "axial strain (%)", "deviator stress q (kPa)",
          out=out, plots_done=plots_done, notes=notes, x_scale=100, y_scale=1e-3, title="triaxial tests")
    lines = {}
    for key, lab in (("peak", "peak"), ("critical_state", "critical state")):
        if key in series:
            lines[lab] = (series[key]["M"], np.array(series[key]["points_p_kpa"]) * KPA,
                          np.array(series[key]["points_q_kpa"]) * KPA)
    paths = [(lab, st["p"], st["q"]) for lab, _, st in items if st["p"] is not None]
    if lines or paths:
        _plot("triaxial_q_p.png", plots.plot_qp_lines, paths, lines, out=out, plots_done=plots_done, notes=notes)
    vol = [(lab, st["eps_a"], st["eps_v"]) for lab, _, st in items if st["eps_v"] is not None]
    if vol:
        _plot("triaxial_volumetric_strain.png", plots.plot_curves, vol, "axial strain (%)",
              "volumetric strain (%, contraction > 0)", out=out, plots_done=plots_done, notes=notes,
              x_scale=100, y_scale=100)
    for lab, _, st in items:
        if "dilatancy" in st:
            eta, d, fits = st["dilatancy"]
            _plot(f"triaxial_stress_dilatancy_{lab}.png", plots.plot_stress_dilatancy, eta, d, fits,
                  out=out, plots_done=plots_done, notes=notes, title=f"stress-dilatancy: {lab}")
    return series


def _direct_shear_series(items, out, notes, plots_done):
    series = {"n_files": len(items)}
    sn = np.array([st["sigma_n"] for _, _, st in items])
    envelopes = {}
    for key, label in (("peak", "peak (maximum) strength"), ("end", "end-of-test strength"),
                       ("at_5pct", "strength at 5 % shear strain")):
        vals = [st[key] for _, _, st in items]
        if any(v is None for v in vals):
            continue
        tau = np.array(vals, float)
        entry = {"normal_stress_kpa": (sn / KPA).tolist(), "shear_strength_kpa": (tau / KPA).tolist()}
        if len(np.unique(sn)) >= 2:
            env = mohr_coulomb_envelope(sn, tau)
            entry["envelope"] = _fit_dict_kpa(env)
            envelopes[label] = (sn, tau, env)
        else:
            notes.append(f"direct-shear series {key}: one normal stress only: c and phi cannot both be "
                         "fitted; only the envelope through the origin is given")
        entry["envelope_through_origin"] = _fit_dict_kpa(mohr_coulomb_envelope(sn, tau, through_origin=True))
        if label not in envelopes:
            envelopes[label + " (c = 0)"] = (sn, tau, mohr_coulomb_envelope(sn, tau, through_origin=True))
        series[key] = entry
    _plot("direct_shear_stress.png", plots.plot_curves,
          [(lab, st["x"], st["tau"]) for lab, _, st in items],
          "shear strain (%)" if all(st["x_name"] == "shear_strain" for _, _, st in items) else
          "shear displacement (mm)", "shear stress (kPa)", out=out, plots_done=plots_done, notes=notes,
          x_scale=100 if all(st["x_name"] == "shear_strain" for _, _, st in items) else 1000,
          y_scale=1e-3, title="direct shear tests")
    if any(st["x_name"] != "shear_strain" for _, _, st in items) and \
            not all(st["x_name"] != "shear_strain" for _, _, st in items):
        notes.append("direct-shear plot mixes shear strain and displacement files; x axis scaled per file")
    if envelopes:
        _plot("direct_shear_mohr_coulomb.png", plots.plot_mohr_coulomb, envelopes,
              out=out, plots_done=plots_done, notes=notes)
    nd = [(lab, st["normal_displacement"][0], st["normal_displacement"][1]) for lab, _, st in items
          if "normal_displacement" in st]
    if nd:
        _plot("direct_shear_normal_displacement.png", plots.plot_curves, nd, "shear displacement (mm)",
              "normal displacement (mm, dilation > 0)", out=out, plots_done=plots_done, notes=notes)
    return series


def _true_triaxial_series(items, out, notes, plots_done):
    series = {"n_files": len(items)}
    s1 = np.array([st["failure"][0] for _, _, st in items])
    s2 = np.array([st["failure"][1] for _, _, st in items])
    s3 = np.array([st["failure"][2] for _, _, st in items])
    bs = np.array([st["b"] for _, _, st in items])
    try:
        table = criteria_table(s1, s2, s3)
    except LabInputError as exc:
        notes.append(f"true-triaxial series: criteria table skipped: {exc.rule}")
        table = None
    if table is not None:
        objects = table.pop("objects")
        pts = table["points"]
        for pt, (lab, _, _) in zip(pts, items):
            pt["file"] = lab
            pt["p_kpa"], pt["q_kpa"] = pt.pop("p_pa") / KPA, pt.pop("q_pa") / KPA
        for name, entry in table["criteria"].items():
            cal = entry["calibration"]
            cal["p_kpa"] = [v / KPA for v in cal.pop("p_pa")]
            if "p_a" in entry:
                entry["p_a_kpa"] = entry.pop("p_a") / KPA
        for name, reason in table["skipped"].items():
            notes.append(f"criterion {name} skipped: {reason}")
        series["criteria"] = table
        p_ref = float(table["points"][int(np.argmin(bs))]["p_kpa"]) * KPA
        phi = np.array([pt["phi_deg"] for pt in pts])
        _plot("true_triaxial_phi_b.png", plots.plot_friction_angle_b, bs, phi, objects, p_ref,
              out=out, plots_done=plots_done, notes=notes)
        near = np.isclose(s1 + s2 + s3, 3 * p_ref, rtol=0.02)
        _plot("true_triaxial_pi_plane.png", plots.plot_pi_plane, objects, p_ref, s1[near], s2[near], s3[near],
              out=out, plots_done=plots_done, notes=notes)
        comp = bs <= 0.02
        _plot("true_triaxial_meridian.png", plots.plot_meridian, objects,
              (s1[comp] + s2[comp] + s3[comp]) / 3, np.sqrt(0.5 * ((s1 - s2) ** 2 + (s2 - s3) ** 2
                                                                  + (s3 - s1) ** 2))[comp],
              out=out, plots_done=plots_done, notes=notes)
    _plot("true_triaxial_q_major_strain.png", plots.plot_curves,
          [(f"{lab} (b = {st['b']:g})", st["e1"], st["q"]) for lab, _, st in items], "major principal strain (%)",
          "deviator stress q (kPa)", out=out, plots_done=plots_done, notes=notes, x_scale=100, y_scale=1e-3)
    # stress-dilatancy parameters against Lode angle (Eqs. 13-15)
    nova = [(st["b"], st["dilatancy"][2]["nova"]) for _, _, st in items
            if "dilatancy" in st and "nova" in st["dilatancy"][2]]
    if nova:
        theta = np.array([float(lode_angle_from_b(b)) for b, _ in nova])
        M = np.array([f.params["M"] for _, f in nova])
        lam = np.array([f.params["lambda"] for _, f in nova])
        entry = {"b": [b for b, _ in nova], "lode_angle_deg": np.degrees(theta).tolist(), "M": M.tolist(),
                 "lambda": lam.tolist()}
        if len(np.unique(theta)) >= 3:
            for name, values in (("M", M), ("lambda", lam)):
                try:
                    fit = fit_lode_dependence(theta, values, name=name)
                    entry[f"{name}_shape"] = fit.to_dict()
                    _plot(f"true_triaxial_{name}_lode.png", plots.plot_lode_dependence, theta, values, fit,
                          out=out, plots_done=plots_done, notes=notes, name=name)
                except LabInputError as exc:
                    notes.append(f"Lode-angle fit of {name} skipped: {exc.rule}")
        else:
            notes.append("Lode-angle fits of M and lambda need Nova fits at three or more b values")
        series["stress_dilatancy_vs_lode"] = entry
        for lab, _, st in items:
            if "dilatancy" in st:
                eta, d, fits = st["dilatancy"]
                _plot(f"true_triaxial_stress_dilatancy_{lab}.png", plots.plot_stress_dilatancy, eta, d, fits,
                      out=out, plots_done=plots_done, notes=notes, title=f"stress-dilatancy: {lab}")
    rat = [(st["b"], st["ratios"]) for _, _, st in items if "ratios" in st]
    if rat:
        b = np.array([x for x, _ in rat])
        k2 = np.array([r["k2"] for _, r in rat])
        k3 = np.array([r["k3"] for _, r in rat])
        r2 = np.array([r["eps2_ratio"] for _, r in rat])
        entry = {"b": b.tolist(), "k2": k2.tolist(), "k3": k3.tolist(), "eps2_ratio": r2.tolist()}
        fit = None
        try:
            fit = fit_principal_strain_relations(b, k2)
            entry["fit"] = fit.to_dict()
        except LabInputError as exc:
            notes.append(f"principal strain relations (Eqs. 7-8) skipped: {exc.rule}")
        try:
            entry["b_ps"] = plane_strain_b(b, r2)
        except LabInputError as exc:
            notes.append(f"b_PS not found: {exc.rule}")
        series["principal_strains"] = entry
        _plot("true_triaxial_principal_strains.png", plots.plot_principal_strains, b, k2, k3, fit,
              out=out, plots_done=plots_done, notes=notes)
    return series


def _curves_from_run(path, messages):
    """Contract curves of a HDF5 run file, or [] with a message in ``messages``.

    Uses yade_lab.results.read_run when it exists (a bad run file then raises LabInputError),
    and yade_lab.results.run_curves(run) -> list[Curve] when the lead provides it; without it,
    a run whose series already carry the contract column names is converted directly, and any
    other run is skipped with a message (post-process the run's CSV exports instead).
    """
    try:
        from yade_lab import results  # type: ignore
        read_run = results.read_run
    except (ImportError, AttributeError):
        messages.append(f"{path}: skipped: HDF5 result files need yade_lab.results.read_run, which is not "
                        "available yet; post-process the run's CSV exports instead")
        return []
    run = read_run(path)
    converter = getattr(results, "run_curves", None)
    if callable(converter):
        candidates = converter(run)
    elif isinstance(run, Curve):
        candidates = [run]
    elif hasattr(run, "curves"):
        candidates = run.curves
    else:
        candidates = [_curve_from_series(run)]
    if isinstance(candidates, dict):
        candidates = list(candidates.values())
    curves = [c for c in (candidates or []) if isinstance(c, Curve)]
    if not curves:
        messages.append(f"{path}: skipped: the run file holds no curves in the contract format; "
                        "post-process the run's CSV exports instead")
    for c in curves:
        if not c.source:
            c.source = os.fspath(path)
        c.validate()
    return curves


def _curve_from_series(run):
    """A Curve from a run whose series use contract column names, else None."""
    from yade_lab.measured import CONTRACT, kind_for_experiment
    series = getattr(run, "series", None) or {}
    spec = getattr(run, "spec", None)
    try:
        kind = kind_for_experiment(getattr(spec, "experiment", ""))
    except LabInputError:
        return None
    contract = CONTRACT[kind]
    if not all(name in series for name in contract["columns"]):
        return None
    meta = {}
    summary = getattr(run, "summary", None) or {}
    for key in contract["metadata"] + contract["optional_metadata"]:
        if key in summary:
            meta[key] = summary[key]
    names = contract["columns"] + contract["optional_columns"] + tuple(x for g in contract["one_of"] for x in g)
    columns = {n: np.asarray(series[n], float) for n in names if n in series}
    return Curve(kind, meta, columns, getattr(run, "path", ""))


def _unique_labels(curves):
    labels, seen = [], {}
    for c in curves:
        lab = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in c.label)
        if lab in seen:
            seen[lab] += 1
            lab = f"{lab}_{seen[lab]}"
        else:
            seen[lab] = 1
        labels.append(lab)
    return labels


def main(files: list[str], out: str) -> dict:
    """Post-process contract CSV files (and HDF5 runs when possible); write <out>/post.json and PNGs."""
    if not files:
        raise LabInputError("<command line>", "FILES", "give at least one CSV file to post-process")
    out = os.fspath(out)
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise LabInputError(out, "OUT", f"cannot create the output directory: {exc.strerror or exc}") from None
    messages, notes, plots_done = [], [], []
    curves = []
    for f in files:
        f = os.fspath(f)
        if f.lower().endswith(H5_SUFFIXES):
            curves.extend(_curves_from_run(f, messages))
        else:
            curves.append(read_curve(f))
    labels = _unique_labels(curves)
    per_file, groups = {}, {"triaxial": [], "direct_shear": [], "true_triaxial": []}
    analyse = {"triaxial": _triaxial, "direct_shear": _direct_shear, "true_triaxial": _true_triaxial}
    for lab, c in zip(labels, curves):
        c_notes = []
        res, state = analyse[c.kind](c, c_notes)
        res["label"] = lab
        notes.extend(c_notes)
        per_file[c.source] = res
        groups[c.kind].append((lab, res, state))
    series = {}
    if groups["triaxial"]:
        series["triaxial"] = _triaxial_series(groups["triaxial"], out, notes, plots_done)
    if groups["direct_shear"]:
        series["direct_shear"] = _direct_shear_series(groups["direct_shear"], out, notes, plots_done)
    if groups["true_triaxial"]:
        series["true_triaxial"] = _true_triaxial_series(groups["true_triaxial"], out, notes, plots_done)
    result = _clean({"units": {"stress": "kPa", "strain": "fraction (compression/contraction positive)",
                               "angle": "deg"},
                     "files": per_file, "series": series, "skipped": messages, "notes": notes,
                     "plots": [os.path.basename(p) for p in plots_done]})
    _write_json(os.path.join(out, "post.json"), result)
    return result


def run(argv=None) -> int:
    """Command-line entry: python -m yade_lab.post.cli FILE... --out DIR; returns the exit code."""
    parser = argparse.ArgumentParser(prog="yade-lab post", description=__doc__.split("\n")[0])
    parser.add_argument("files", nargs="+", help="contract CSV files (or HDF5 run files)")
    parser.add_argument("--out", "-o", required=True, help="output directory for post.json and PNG plots")
    args = parser.parse_args(argv)
    try:
        result = main(args.files, args.out)
    except LabInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for msg in result["skipped"]:
        print(msg, file=sys.stderr)
    print(f"wrote {os.path.join(args.out, 'post.json')} and {len(result['plots'])} plots")
    return 0


if __name__ == "__main__":
    sys.exit(run())
