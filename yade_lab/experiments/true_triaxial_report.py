"""Series report of the true-triaxial experiment (seed 002, Sec. 4): pure post-processing, no YADE.

Input: the post package's ``post.json`` content (per-file failure states, strain ratios, stress-dilatancy
fits) and the contract CSVs it names. Per mean stress p: phi against b with each criterion calibrated
at b = 0 of that p and its prediction error (Fig. 14); Eqs. 7-8 and b_PS (Figs. 9-10); Nova's M and
lambda against the Lode angle with Eq. 15 (Figs. 12-13); the pi-plane trace at p (Fig. 16a). Across p:
the meridian trace (Fig. 16b) and Lade's k1 against p with m and eta (Eq. 16, Fig. 17). Plots (PNG) go
to ``out``; the table sets the lab's numbers beside the paper's (``PAPER`` in true_triaxial).
"""
from __future__ import annotations

import math
import os

import numpy as np

from ..errors import LabInputError

KPA = 1e3
REFERENCE_P_KPA = 2400.0  # the paper's detailed figures (7-13, 16a) are at p = 2.4 MPa


def _files(post):
    out = []
    for src, res in post.get("files", {}).items():
        if res.get("kind") == "true_triaxial" and res.get("failure"):
            out.append((src, res))
    return out


def _group_by_p(files):
    groups = {}
    for src, res in files:
        groups.setdefault(round(float(res["mean_stress_kpa"]), 6), []).append((src, res))
    for p in groups:
        groups[p].sort(key=lambda x: x[1]["b"])
    return dict(sorted(groups.items()))


def _failure(res):
    f = res["failure"]
    return f["s1_kpa"] * KPA, f["s2_kpa"] * KPA, f["s3_kpa"] * KPA


def _per_p(p_kpa, items, out, notes):
    from ..post.criteria import criteria_table
    from ..post.dilatancy import fit_lode_dependence
    from ..post.invariants import lode_angle_from_b
    from ..post.strains import fit_principal_strain_relations, plane_strain_b
    b = np.array([r["b"] for _, r in items])
    phi = np.array([r["failure"]["phi_deg"] for _, r in items])
    s = np.array([_failure(r) for _, r in items])
    entry = {"b": b.tolist(), "phi_deg": phi.tolist(), "q_failure_kpa": [r["failure"]["q_kpa"] for _, r in items],
             "major_strain_at_failure": [r["failure"]["major_strain"] for _, r in items],
             "has_peak": [r["failure"]["has_peak"] for _, r in items]}
    entry["b_at_phi_max"] = float(b[int(np.argmax(phi))])
    if np.any(b <= 0.02) and np.any(b >= 0.98):
        entry["phi_extension_minus_compression_deg"] = float(phi[b >= 0.98][0] - phi[b <= 0.02][0])
    objects = {}
    try:
        table = criteria_table(s[:, 0], s[:, 1], s[:, 2])
        objects = table.pop("objects")
        crit = {}
        for name, c in table["criteria"].items():
            pred = np.array(c["phi_pred_deg"], float)
            err = np.array(c["phi_error_deg"], float)
            other = (b > 0.02) & np.isfinite(err)
            crit[name] = {"phi_pred_deg": pred.tolist(), "phi_error_deg": err.tolist(),
                          "rmse_phi_deg_b_gt_0": float(np.sqrt(np.mean(err[other] ** 2))) if np.any(other) else None,
                          "n_tensile_predictions": c["n_tensile_predictions"],
                          "params": {k: v for k, v in c.items() if k in ("M", "phi_deg", "k2", "k1", "m", "eta1")}}
        entry["criteria"] = crit
        ranked = sorted((v["rmse_phi_deg_b_gt_0"], k) for k, v in crit.items()
                        if v["rmse_phi_deg_b_gt_0"] is not None and v["n_tensile_predictions"] == 0)
        entry["closest_criterion"] = ranked[0][1] if ranked else None
        entry["criteria_ranked"] = [k for _, k in ranked]
    except LabInputError as exc:
        notes.append(f"p = {p_kpa:g} kPa: criteria skipped: {exc.rule}")
    # Eqs. 7-8 and b_PS
    rat = [(r["b"], r["strain_ratios"]) for _, r in items if r.get("strain_ratios")]
    fit = None
    if len(rat) >= 2:
        bb = np.array([x for x, _ in rat])
        k2 = np.array([x["k2"] for _, x in rat])
        k3 = np.array([x["k3"] for _, x in rat])
        r2 = np.array([x["eps2_ratio"] for _, x in rat])
        ps = {"b": bb.tolist(), "k2": k2.tolist(), "k3": k3.tolist(), "eps2_ratio": r2.tolist()}
        try:
            fit = fit_principal_strain_relations(bb, k2)
            ps["eq7_8"] = {"A2": fit.params["A2"], "A3": fit.params["A3"], "C": fit.params["C"], "rmse": fit.rmse,
                           "b_ps_isochoric": fit.extra.get("b_ps_isochoric")}
        except LabInputError as exc:
            notes.append(f"p = {p_kpa:g} kPa: Eqs. 7-8 skipped: {exc.rule}")
        try:
            ps["b_ps"] = plane_strain_b(bb, r2)
        except LabInputError as exc:
            notes.append(f"p = {p_kpa:g} kPa: b_PS not found: {exc.rule}")
        entry["principal_strains"] = ps
    # M and lambda against the Lode angle (Nova, Eqs. 11, 13-15)
    nova = [(r["b"], r["stress_dilatancy"]["nova"]) for _, r in items
            if r.get("stress_dilatancy", {}).get("nova")]
    lode = {}
    if nova:
        theta = np.array([float(lode_angle_from_b(x)) for x, _ in nova])
        lode = {"b": [x for x, _ in nova], "lode_angle_deg": np.degrees(theta).tolist(),
                "M": [f["M"] for _, f in nova], "lambda": [f["lambda"] for _, f in nova]}
        if len(np.unique(theta)) >= 3:
            for name in ("M", "lambda"):
                try:
                    f = fit_lode_dependence(theta, np.array(lode[name], float), name=name)
                    lode[f"{name}_eq15"] = {"value0": f.params["value0"], "K": f.params["K"], "a": f.params["a"],
                                            "rmse": f.rmse}
                    if out:
                        from ..post import plots
                        plots.plot_lode_dependence(theta, np.array(lode[name], float), f,
                                                   os.path.join(out, f"tt_p{p_kpa:g}_{name}_lode.png"), name=name)
                except LabInputError as exc:
                    notes.append(f"p = {p_kpa:g} kPa: Eq. 15 fit of {name} skipped: {exc.rule}")
        entry["stress_dilatancy_vs_lode"] = lode
    if out:
        _plots_for_p(p_kpa, items, objects, fit, out, notes)
    return entry, objects


def _plots_for_p(p_kpa, items, objects, fit, out, notes):
    from ..measured import read_curve
    from ..post import plots
    from ..post.invariants import deviatoric_principal_strains
    curves = []
    for src, res in items:
        try:
            curves.append((res["b"], read_curve(src)))
        except (LabInputError, OSError) as exc:
            notes.append(f"{src}: not read for plots ({exc})")
    if curves:
        fig, axes = plots._fig(ncols=2, nrows=3, size=(5.5, 3.8))
        for b, c in curves:
            col = c.columns
            e1, q, ev = col["major_strain"] * 100, col["q_kpa"], col["volumetric_strain"] * 100
            e2, e3 = col["strain_2"] * 100, col["strain_3"] * 100
            ed = np.sqrt(2.0) / 3.0 * np.sqrt((e1 - e2) ** 2 + (e2 - e3) ** 2 + (e3 - e1) ** 2)
            lab = f"b = {b:g}"
            axes[0, 0].plot(e1, q, label=lab)
            axes[0, 1].plot(e1, ev, label=lab)
            axes[1, 0].plot(ed, q, label=lab)
            axes[1, 1].plot(ed, ev, label=lab)
            line = axes[2, 0].plot(e1, e2, label=f"eps2, {lab}")[0]
            axes[2, 0].plot(e1, e3, "--", color=line.get_color())
            d1, d2, d3 = deviatoric_principal_strains(e1, e2, e3)
            line = axes[2, 1].plot(d1, d2, label=f"e2, {lab}")[0]
            axes[2, 1].plot(d1, d3, "--", color=line.get_color())
        labels = [("major principal strain (%)", "q (kPa)"), ("major principal strain (%)",
                                                                "volumetric strain (%, contraction +)"),
                  ("deviatoric strain (%)", "q (kPa)"), ("deviatoric strain (%)", "volumetric strain (%)"),
                  ("eps1 (%)", "eps2 (solid), eps3 (dashed) (%)"), ("e1 (%)", "e2 (solid), e3 (dashed) (%)")]
        for ax, (xl, yl) in zip(axes.flat, labels):
            ax.set_xlabel(xl)
            ax.set_ylabel(yl)
            ax.grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=7)
        fig.suptitle(f"true triaxial, p = {p_kpa:g} kPa (Figs. 7-10)")
        plots._save(fig, os.path.join(out, f"tt_p{p_kpa:g}_curves.png"))
    if objects:
        b = np.array([r["b"] for _, r in items])
        phi = np.array([r["failure"]["phi_deg"] for _, r in items])
        plots.plot_friction_angle_b(b, phi, objects, p_kpa * KPA, os.path.join(out, f"tt_p{p_kpa:g}_phi_b.png"))
        s = np.array([_failure(r) for _, r in items])
        plots.plot_pi_plane(objects, p_kpa * KPA, s[:, 0], s[:, 1], s[:, 2],
                            os.path.join(out, f"tt_p{p_kpa:g}_pi_plane.png"))
    if fit is not None:
        rat = [(r["b"], r["strain_ratios"]) for _, r in items if r.get("strain_ratios")]
        plots.plot_principal_strains(np.array([x for x, _ in rat]), np.array([x["k2"] for _, x in rat]),
                                     np.array([x["k3"] for _, x in rat]), fit,
                                     os.path.join(out, f"tt_p{p_kpa:g}_eq7_8.png"))


def _lade(groups, out, notes):
    """k1 = I1^3 / I3 at failure in triaxial compression at each p; Eq. 16 fitted across p (m, eta)."""
    from ..post.criteria import ATMOSPHERIC_PRESSURE, fit_criterion
    pts = []
    for p_kpa, items in groups.items():
        for _, r in items:
            if r["b"] <= 0.02:
                pts.append((p_kpa, _failure(r)))
    if not pts:
        notes.append("Lade k1(p): no b = 0 tests")
        return {}, None
    p = np.array([x for x, _ in pts])
    s = np.array([x for _, x in pts])
    i1, i3 = s.sum(axis=1), s.prod(axis=1)
    k1 = i1 ** 3 / i3
    res = {"p_kpa": p.tolist(), "k1": k1.tolist(), "p_a_kpa": ATMOSPHERIC_PRESSURE / KPA}
    crit = None
    if len(np.unique(p)) >= 2:
        crit = fit_criterion("lade", s[:, 0], s[:, 1], s[:, 2])
        res["m"], res["eta"] = crit.params["m"], crit.params["eta1"]
        res["equation"] = "(I1^3 / I3 - 27) (I1 / p_a)^m = eta (Eq. 16)"
    else:
        notes.append("Lade m and eta need b = 0 tests at two or more mean stresses")
    if out:
        from ..post import plots
        fig, ax = plots._fig()
        ax.plot(p, k1, "ko", label="k1 = I1^3/I3 at failure, b = 0")
        if crit is not None:
            pp = np.linspace(p.min() * 0.8, p.max() * 1.2, 100)
            ax.plot(pp, 27 + crit.params["eta1"] * (3 * pp * KPA / ATMOSPHERIC_PRESSURE) ** (-crit.params["m"]),
                    label=f"Eq. 16: m = {crit.params['m']:.3f}, eta = {crit.params['eta1']:.3g}")
        ax.set_xlabel("mean stress p (kPa)")
        ax.set_ylabel("k1 (-)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title("Lade-Duncan k1 against p (Fig. 17)")
        plots._save(fig, os.path.join(out, "tt_lade_k1_p.png"))
    return res, crit


def _table(by_p, lade, fabric, paper):
    ref = min(by_p, key=lambda p: abs(p - REFERENCE_P_KPA)) if by_p else None
    rows = []
    if ref is None:
        return rows
    e = by_p[ref]
    shape = f"b at phi max {e['b_at_phi_max']:g}"
    if "phi_extension_minus_compression_deg" in e:
        shape += f"; phi(1) - phi(0) = {e['phi_extension_minus_compression_deg']:+.2f} deg"
    rows.append({"quantity": f"phi against b (p = {ref:g} kPa)", "lab": shape, "paper": paper["phi_b_shape"]})
    rows.append({"quantity": "b at maximum phi", "lab": e["b_at_phi_max"], "paper": paper["b_phi_max"]})
    ps = e.get("principal_strains", {})
    rows.append({"quantity": "b_PS (eps2 = 0)", "lab": ps.get("b_ps"), "paper": paper["b_ps"]})
    for k in ("A2", "A3", "C"):
        rows.append({"quantity": f"Eqs. 7-8 {k}", "lab": ps.get("eq7_8", {}).get(k), "paper": paper["eq7_8"][k]})
    rows.append({"quantity": "closest criterion (RMSE of phi, b > 0)", "lab": e.get("closest_criterion"),
                 "paper": paper["closest_criterion"]})
    for name, c in e.get("criteria", {}).items():
        rows.append({"quantity": f"RMSE phi {name} (deg)", "lab": c["rmse_phi_deg_b_gt_0"], "paper": None})
    if lade.get("m") is not None:
        rows.append({"quantity": "Lade m", "lab": lade["m"], "paper": None})
        rows.append({"quantity": "Lade eta", "lab": lade["eta"], "paper": None})
    for plane in ("XY", "YZ", "ZX"):
        rows.append({"quantity": f"fabric alpha {plane} (prepared)", "lab": fabric.get(plane),
                     "paper": paper["fabric_alpha"][plane]})
    rows.append({"quantity": "void ratio after frictionless compression", "lab": fabric.get("void_ratio"),
                 "paper": paper["void_ratio"]})
    return rows


def _fabric_from_csvs(files):
    from ..measured import read_curve
    for src, _ in files:
        try:
            meta = read_curve(src).metadata
        except (LabInputError, OSError):
            continue
        out = {plane: meta.get(f"fabric_alpha_{plane.lower()}") for plane in ("XY", "YZ", "ZX")}
        out["void_ratio"] = meta.get("void_ratio_prepared")
        return out
    return {}


def series_report(post: dict, out=None, paper=None) -> dict:
    notes = []
    files = _files(post)
    if not files:
        return {"notes": ["no true-triaxial files with a failure state"]}
    if out:
        os.makedirs(out, exist_ok=True)
    groups = _group_by_p(files)
    by_p, objects_ref = {}, None
    for p_kpa, items in groups.items():
        entry, objects = _per_p(p_kpa, items, out, notes)
        by_p[p_kpa] = entry
    lade, lade_crit = _lade(groups, out, notes)
    if out and lade_crit is not None:
        # meridian (Fig. 16b): the b = 0 failure points across p with the criteria calibrated on all of them
        from ..post import plots
        from ..post.criteria import fit_criterion
        pts = np.array([_failure(r) for items in groups.values() for _, r in items if r["b"] <= 0.02])
        crits = {"lade": lade_crit}
        for name in ("drucker_prager", "mohr_coulomb", "matsuoka_nakai", "lade_duncan"):
            crits[name] = fit_criterion(name, pts[:, 0], pts[:, 1], pts[:, 2])
        p_pts = pts.sum(axis=1) / 3.0
        q_pts = np.sqrt(0.5 * ((pts[:, 0] - pts[:, 1]) ** 2 + (pts[:, 1] - pts[:, 2]) ** 2
                               + (pts[:, 2] - pts[:, 0]) ** 2))
        plots.plot_meridian(crits, p_pts, q_pts, os.path.join(out, "tt_meridian.png"))
    fabric = _fabric_from_csvs(files)
    report = {"by_mean_stress_kpa": {f"{p:g}": v for p, v in by_p.items()}, "lade_k1_p": lade,
              "fabric_prepared": fabric, "notes": notes}
    if paper:
        report["table"] = _table(by_p, lade, fabric, paper)
        report["paper"] = paper
    report["reference_p_kpa"] = min(by_p, key=lambda p: abs(p - REFERENCE_P_KPA))
    return _clean(report)


def _clean(obj):
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj
