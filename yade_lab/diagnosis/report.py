"""Outputs of a diagnosis: ``diagnosis.json`` (the contract's keys plus extras), ``report.md`` with
PNG plots (measured, before, after), and the extended card at ``material_out``.

``diagnosis.json`` keys (``../shared/lab-contract.md``): ``disagreement``, ``missing_effect``,
``candidates``, ``gap_before``, ``gap_after``, ``added_parameters``, ``material_out``; extras:
``explanation``, ``gap_definition``, ``gap_before_regions`` / ``gap_after_regions``, ``noise``,
``disagreement_after``, ``calibrated_existing``, ``stages``, ``thresholds``, ``effects``,
``simulations`` (runs and points simulated / reused), ``wall_time_s``, ``plots``, ``report``.
"""
from __future__ import annotations

import math
import os

import numpy as np

from ..calibration.objective import axes_of
from ..cards import dump_card
from ..fileio import atomic_write_json, atomic_write_text
from . import regions as rg

CONTRACT_KEYS = ("disagreement", "missing_effect", "candidates", "gap_before", "gap_after", "added_parameters",
                 "material_out")

GAP_DEFINITION = ("gap beyond noise: RMS over the response regions of each region's RMS excess residual, "
                  "sign(r) max(0, |r| - t) with r = (simulated - measured) / reference and t the feature's noise "
                  "threshold 2 sigma sqrt(1 + 1/n_seeds) at the calibrated model (docs/diagnosis.md); every region "
                  "the data support weighs the same; 0.1 reads 'a typical region is off by 10 % beyond the DEM "
                  "noise'. raw_gap_*: the same without subtracting the noise")


def _clean(x):
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _r(x, n=4):
    return None if x is None else float(f"{x:.{n}g}")


def build_json(result: dict, material_out: str, plots: list, report_path: str) -> dict:
    feats1, sigma, n = result["feats_before"], result["sigma"], len(result["seeds"])
    final = result["final"]
    missing = result["missing_effect"]
    added = dict(final.get("added") or {}) if missing else {}
    cands = []
    for c in result["candidates"]:
        d = {"effect": c["effect"], "score": c["score"], "gap_after": c["gap_after"]}
        d.update({k: v for k, v in c.items() if k not in d and k != "recalibrated"})
        cands.append(d)
    after_rows = None
    if missing:
        after_rows = rg.disagreement_table(final["feats"], final.get("sigma"), n)
    doc = {
        "disagreement": rg.disagreement_table(feats1, sigma, n),
        "missing_effect": missing,
        "candidates": cands,
        "gap_before": _r(result["gap_before"]["overall"], 6),
        "gap_after": _r(result["gap_after"]["overall"], 6),
        "added_parameters": added,
        "material_out": material_out,
        "explanation": result["explanation"],
        "gap_definition": GAP_DEFINITION,
        "gap_before_regions": result["gap_before"]["regions"],
        "gap_after_regions": result["gap_after"]["regions"],
        "raw_gap_before": _r(result["raw_gap_before"]["overall"], 6),
        "raw_gap_after": _r(result["raw_gap_after"]["overall"], 6),
        "raw_gap_before_regions": result["raw_gap_before"]["regions"],
        "raw_gap_after_regions": result["raw_gap_after"]["regions"],
        "noise": {"seeds": result["seeds"], "regions": result["noise_check"]["regions"],
                  "noise_gap": result["noise_check"]["noise_gap"],
                  "within_noise": result["noise_check"]["all_within_noise"],
                  "rule": f"|r| > {rg.Z_NOISE:g} sigma sqrt(1 + 1/n_seeds), sigma >= {rg.NOISE_FLOOR:g}; a region is "
                          "within noise when its gap is at most the RMS of its features' thresholds"},
        "disagreement_after": after_rows,
        "calibrated_existing": result["theta1"],
        "existing_parameters": result["existing"],
        "not_calibrated_effect_parameters": result["dropped"],
        "stages": result["stages"],
        "thresholds": result["thresholds"],
        "effects": result["candidate_effects"],
        "simulations": result["counts"],
        "wall_time_s": result["wall_time_s"],
        "plots": plots,
        "report": report_path,
        "case": result["case"].summary(),
        "store": result["store"],
    }
    return _clean(doc)


# --- plots ----------------------------------------------------------------------------------------

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_curves(measured, before, after, path, title=""):
    """One column per condition: stress (top) and volumetric response (bottom, if measured)."""
    plt = _plt()
    n = len(measured)
    vols = [axes_of(m)[2] for m in measured]
    undrained = [m.kind == "triaxial" and str(m.metadata.get("drainage", "")) == "undrained" for m in measured]
    has_vol = any((v is not None) or (u and "p_kpa" in m.columns) for v, u, m in zip(vols, undrained, measured))
    rows = 2 if has_vol else 1
    fig, axes = plt.subplots(rows, n, figsize=(4.0 * n, 3.3 * rows), squeeze=False)
    for i, m in enumerate(measured):
        xcol, ycol, vcol = axes_of(m)
        scale = 100.0 if "strain" in xcol else 1.0
        sparse = len(m) < rg.MIN_DENSE
        ax = axes[0][i]
        ax.plot(np.asarray(m.columns[xcol]) * scale, m.columns[ycol], "ko", ms=6 if sparse else 2.5, label="measured",
                zorder=3)
        for lab, sims, st in (("before (existing parameters calibrated)", before, dict(color="0.5", ls="--")),
                              ("after (effect added, recalibrated)", after, dict(color="C3", ls="-"))):
            s = sims[i] if sims else None
            if s is not None and xcol in s.columns:
                ax.plot(np.asarray(s.columns[xcol]) * scale, s.columns[ycol], label=lab, **st)
        ax.set_xlabel(xcol.replace("_", " ") + (" (%)" if scale == 100 else ""))
        ax.set_ylabel(ycol.replace("_kpa", " (kPa)").replace("_", " "))
        ax.set_title(rg.condition_label(m), fontsize=9)
        ax.grid(alpha=0.3)
        if i == 0:
            ax.legend(fontsize=7)
        if rows == 2:
            ax = axes[1][i]
            col = "p_kpa" if undrained[i] else vcol
            ylab = {"p_kpa": "p' (kPa)", "volumetric_strain": "volumetric strain (contraction +)",
                    "normal_displacement_mm": "normal displacement (mm, dilation +)"}.get(col, col or "")
            if col and col in m.columns:
                ax.plot(np.asarray(m.columns[xcol]) * scale, m.columns[col], "ko", ms=6 if sparse else 2.5)
            for sims, st in ((before, dict(color="0.5", ls="--")), (after, dict(color="C3", ls="-"))):
                s = sims[i] if sims else None
                if s is not None and col and col in s.columns:
                    ax.plot(np.asarray(s.columns[xcol]) * scale, s.columns[col], **st)
            ax.set_xlabel(xcol.replace("_", " ") + (" (%)" if scale == 100 else ""))
            ax.set_ylabel(ylab)
            ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_gaps(before: dict, after: dict | None, path, noise: dict | None = None, raw_before: dict | None = None):
    """Gaps beyond noise before (grey) and after (red) per region; the raw gap before (outline) and the
    noise gap (marks) beside them."""
    plt = _plt()
    regs = list(before["regions"])
    x = np.arange(len(regs) + 1)
    b = [before["regions"][k] for k in regs] + [before["overall"]]
    fig, ax = plt.subplots(figsize=(1.3 * len(x) + 2, 3.4))
    if raw_before is not None:
        rb = [raw_before["regions"].get(k, float("nan")) for k in regs] + [raw_before["overall"]]
        ax.bar(x - 0.2, rb, 0.4, fill=False, edgecolor="0.3", label="raw gap before")
    ax.bar(x - 0.2, b, 0.4, color="0.6", label="before, beyond noise (existing parameters calibrated)")
    if after is not None:
        a = [after["regions"].get(k, float("nan")) for k in regs] + [after["overall"]]
        ax.bar(x + 0.2, a, 0.4, color="C3", label="after, beyond noise (effect added)")
    if noise is not None:
        ng = [noise["regions"][k]["noise_gap"] for k in regs] + [noise["noise_gap"]]
        ax.plot(x, ng, "k_", ms=22, mew=2, label="noise gap")
    ax.set_xticks(x)
    ax.set_xticklabels([k.replace("_", "\n") for k in regs] + ["overall"], fontsize=8)
    ax.set_ylabel("gap (RMS normalised residual)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_signatures(feats, residual, candidates, path):
    """The residual per feature beside each candidate's best step along its simulated signature."""
    plt = _plt()
    ranked = [c for c in candidates if c.get("signature")]
    if not ranked:
        return None
    keys = [f.key for f in feats]
    x = np.arange(len(keys))
    width = 0.8 / (1 + len(ranked))
    fig, ax = plt.subplots(figsize=(max(6, 0.45 * len(keys) + 2), 3.8))
    ax.bar(x - 0.4 + width / 2, -np.asarray(residual), width, color="k", label="needed: -(residual)")
    for j, c in enumerate(ranked):
        s = np.array([c["signature"][k] for k in keys]) * c["alpha"]
        ax.bar(x - 0.4 + width * (j + 1.5), s, width, label=f"{c['effect']} x {c['alpha']:.2g} (score {c['score']:.2f})")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xticks(x)
    ax.set_xticklabels([f"{f.condition}\n{f.region}" for f in feats], rotation=90, fontsize=6)
    ax.set_ylabel("normalised change")
    ax.legend(fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --- Markdown ---------------------------------------------------------------------------------------

def _f(x, fmt=".3g"):
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    return format(float(x), fmt)


def _pct(x):
    return "-" if x is None else f"{100 * float(x):+.1f} %"


def build_markdown(result: dict, doc: dict, plots: dict) -> str:
    case = result["case"]
    L = []
    missing = result["missing_effect"]
    L.append(f"# Diagnosis: {case.name}")
    L.append("")
    L.append(f"**Answer:** {'the missing effect is `' + missing + '`' if missing else 'no missing effect (`null`)'}. "
             f"{result['explanation']}")
    L.append("")
    L.append(f"Gap (dimensionless, {GAP_DEFINITION}): **{doc['gap_before']:.3g} before -> {doc['gap_after']:.3g} after**"
             + (f" ({doc['gap_after'] / doc['gap_before']:.0%} of before)" if doc["gap_before"] else "")
             + f"; raw gap {doc['raw_gap_before']:.3g} -> {doc['raw_gap_after']:.3g}.")
    c = result["counts"]
    L.append(f"Cost: {c['runs_simulated']} simulations run ({c['points_simulated']} parameter points x conditions x "
             f"seeds), {c['runs_reused']} reused from the store, {c['runs_failed']} failed; wall time "
             f"{result['wall_time_s'] / 60:.1f} min (simulation {c['simulation_wall_time_s'] / 60:.1f} min).")
    L.append("")
    L.append("## 1. Data and starting model")
    L.append("")
    L.append(f"- experiment `{case.experiment}`, {len(result['measured'])} measured condition(s): "
             + ", ".join(f"`{os.path.basename(p)}`" for b in case.blocks for p in b.measured_paths))
    L.append(f"- starting card `{case.card_path}`; specimens {'quick' if case.blocks[0].quick else 'full size'}"
             f"{', sets ' + str(case.blocks[0].sets) if case.blocks[0].sets else ''}; packing seed {case.seed}, noise seeds "
             f"{', '.join(map(str, case.seeds))}")
    L.append(f"- existing parameters calibrated: {', '.join(p['name'] for p in result['existing']) or 'none'}"
             + (f"; not calibrated because their effect is off in the card: {', '.join(result['dropped'])}"
                if result["dropped"] else ""))
    L.append(f"- candidate effects (off in the card): {', '.join(e['name'] for e in result['candidate_effects']) or 'none'}")
    L.append("")
    L.append("## 2. Calibrating the existing parameters")
    L.append("")
    st = result["stages"].get("calibrate_existing", {})
    if st.get("parameters"):
        L.append("| parameter | start | calibrated | bounds | at a bound |")
        L.append("| --- | --- | --- | --- | --- |")
        for k, v in st["parameters"].items():
            L.append(f"| {k} | {_f(v['start'], '.4g')} | {_f(v['calibrated'], '.4g')} | "
                     f"{_f(v['bounds'][0], '.3g')} - {_f(v['bounds'][1], '.3g')} | {'yes' if v.get('at_bound') else 'no'} |")
        L.append("")
        L.append(f"{st['points']} of {st['budget']} parameter points; calibration objective J "
                 f"{_f(st['objective']['before'])} -> {_f(st['objective']['after'])} ({st['stop_reason']}).")
    else:
        L.append(st.get("note", ""))
    L.append("")
    L.append("## 3. Where the calibrated model disagrees")
    L.append("")
    L.append(f"Simulated values are the mean over the packing seeds {', '.join(map(str, result['seeds']))}; a difference "
             f"counts as real when |relative error| exceeds {rg.Z_NOISE:g} x the seed-to-seed noise x "
             f"sqrt(1 + 1/{len(result['seeds'])}) (the measurement scatters too).")
    L.append("")
    L.append("| region | raw gap | noise gap | beyond noise | gap beyond noise |")
    L.append("| --- | --- | --- | --- | --- |")
    for reg, v in result["noise_check"]["regions"].items():
        L.append(f"| {rg.REGION_TITLES.get(reg, reg)} | {_f(v['gap'])} | {_f(v['noise_gap'])} | "
                 f"{'**yes**' if not v['within_noise'] else 'no'} | {_f(result['gap_before']['regions'].get(reg))} |")
    L.append(f"| **overall** | {_f(result['raw_gap_before']['overall'])} | {_f(result['noise_check']['noise_gap'])} | | "
             f"**{_f(result['gap_before']['overall'])}** |")
    L.append("")
    L.append("| condition | region | feature | measured | simulated | relative error | noise | beyond noise |")
    L.append("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for row in doc["disagreement"]:
        L.append(f"| {row['condition']} | {row['region']} | {row['feature']} | {_f(row['measured'], '.4g')} {row['unit']} | "
                 f"{_f(row['simulated'], '.4g')} | {_pct(row['relative_error'])} | {_f(row.get('noise'), '.2g')} | "
                 f"{'**yes**' if row.get('exceeds_noise') else 'no'} |")
    L.append("")
    L.append("## 4. Which effect explains it")
    L.append("")
    L.append("Each candidate was switched on at a small probe value in the calibrated model (existing parameters "
             "held, same packing seeds) and its change of every region feature simulated: its *signature*. The score "
             "is the fraction of the remaining disagreement (squared gap) that the best non-negative step along the "
             "signature removes, the existing parameters free to re-adjust within their bounds (linearised: "
             "`linear score`). Because the existing parameters may have compensated for the missing effect, every "
             "candidate is then also tried in a short recalibration with its parameters freed (`score` = 1 - "
             "(gap after / gap before)^2 beyond noise at the main seed). "
             f"An effect is added only if it scores at least {result['thresholds']['min_score']:.0%} and, fully "
             f"recalibrated, cuts the gap beyond noise by at least {result['thresholds']['min_reduction']:.0%} and "
             f"leaves a raw gap of at most {result['thresholds'].get('max_noise_ratio', 2.0):g} noise gaps.")
    L.append("")
    if result["candidates"]:
        L.append("| rank | effect | score | linear score | step (probe units) | estimate | gap after | status |")
        L.append("| --- | --- | --- | --- | --- | --- | --- | --- |")
        for i, cd in enumerate(result["candidates"], 1):
            est = ", ".join(f"{k}={_f(v, '.3g')}" for k, v in (cd.get("estimate") or {}).items())
            L.append(f"| {i} | `{cd['effect']}` | {_f(cd['score'], '.2f')} | {_f(cd.get('linear_score'), '.2f')} | "
                     f"{_f(cd.get('alpha'), '.2g')} | {est or '-'} | "
                     f"{_f(cd['gap_after'])} ({cd.get('gap_after_kind', '-')}) | {cd['status']} |")
        L.append("")
        for cd in result["candidates"]:
            if cd.get("status") == "rejected" and cd.get("note"):
                L.append(f"- `{cd['effect']}` rejected: {cd['note']}.")
        L.append("")
        L.append("Signatures per region (RMS change of the normalised features at the probe value):")
        L.append("")
        regs = list(result["gap_before"]["regions"])
        L.append("| effect | " + " | ".join(regs) + " |")
        L.append("| --- |" + " --- |" * len(regs))
        for cd in result["candidates"]:
            sr = cd.get("signature_regions") or {}
            L.append(f"| `{cd['effect']}` | " + " | ".join(_f(sr.get(r)) for r in regs) + " |")
        L.append("")
        for cd in result["candidates"]:
            e = next((e for e in result["candidate_effects"] if e["name"] == cd["effect"]), None)
            if e:
                L.append(f"- `{e['name']}` ({e['title']}), expected (documentation, not used by the ranking): "
                         f"{e['expected_signature']}")
        L.append("")
    else:
        L.append("No candidate was ranked." if not result["candidate_effects"] else
                 "The candidates were not ranked (the data are explained within noise).")
        L.append("")
    if plots.get("signatures"):
        L.append(f"![signatures]({os.path.basename(plots['signatures'])})")
        L.append("")
    L.append("## 5. The effect added and the gap after")
    L.append("")
    if missing:
        st = result["stages"][f"calibrate_{missing}"]
        L.append(f"`{missing}` added; all free parameters recalibrated together ({st['points']} of {st['budget']} points, "
                 f"{st['stop_reason']}):")
        L.append("")
        chosen = result["final"]["params"]
        minimised = ("the diagnosis' raw gap" if st.get("objective_kind") == "gap"
                     else "the case's calibration objective")
        L.append(f"The recalibration minimised {minimised}; the extended card takes "
                 f"{st.get('chosen_by', 'its answer')}.")
        L.append("")
        L.append("| parameter | start | the calibration's answer | in the extended card | bounds |")
        L.append("| --- | --- | --- | --- | --- |")
        for k, v in st["parameters"].items():
            L.append(f"| {k} | {_f(v['start'], '.4g')} | {_f(v['calibrated'], '.4g')} | {_f(chosen.get(k), '.4g')} | "
                     f"{_f(v['bounds'][0], '.3g')} - {_f(v['bounds'][1], '.3g')} |")
        for k, v in st.get("fixed_effect_parameters", {}).items():
            L.append(f"| {k} (held) | {_f(v, '.4g')} | {_f(v, '.4g')} | {_f(v, '.4g')} | - |")
        L.append("")
        L.append(f"Extended card: `{doc['material_out']}`.")
    else:
        L.append(f"Nothing added; `{doc['material_out']}` is the card with the existing parameters calibrated.")
    L.append("")
    L.append("| region | gap beyond noise before | after | raw gap before | after |")
    L.append("| --- | --- | --- | --- | --- |")
    rb, ra = result["raw_gap_before"]["regions"], result["raw_gap_after"]["regions"]
    for reg, g in result["gap_before"]["regions"].items():
        L.append(f"| {rg.REGION_TITLES.get(reg, reg)} | {_f(g)} | {_f(result['gap_after']['regions'].get(reg))} | "
                 f"{_f(rb.get(reg))} | {_f(ra.get(reg))} |")
    L.append(f"| **overall** | **{_f(result['gap_before']['overall'])}** | **{_f(result['gap_after']['overall'])}** | "
             f"{_f(result['raw_gap_before']['overall'])} | {_f(result['raw_gap_after']['overall'])} |")
    L.append("")
    if plots.get("gaps"):
        L.append(f"![gaps]({os.path.basename(plots['gaps'])})")
        L.append("")
    if plots.get("curves"):
        L.append(f"![measured, before, after]({os.path.basename(plots['curves'])})")
        L.append("")
    L.append("## 6. Cost")
    L.append("")
    L.append(f"- simulations run: {c['runs_simulated']} (reused from `{result['store']}`: {c['runs_reused']}); failed: "
             f"{c['runs_failed']}")
    for k, v in result["stages"].items():
        if isinstance(v, dict) and "points" in v:
            L.append(f"- {k}: {v['points']} parameter points, {_f(v.get('wall_time_s'), '.0f')} s")
    L.append(f"- total wall time {result['wall_time_s']:.0f} s")
    L.append("")
    L.append("Method, regions, gap, thresholds and budgets: `docs/diagnosis.md`.")
    return "\n".join(L) + "\n"


def write_outputs(result: dict) -> dict:
    out = result["out"]
    final = result["final"]
    missing = result["missing_effect"]
    material_out = os.path.join(out, "material-diagnosed.yaml")
    card = final["card"] if missing else result["card1"]
    header = (f"yade-lab diagnose {result['case'].path}\n"
              + (f"effect added: {missing} ({', '.join(f'{k}={v}' for k, v in (final.get('added') or {}).items())})\n"
                 if missing else "no effect added: the existing parameters calibrated\n")
              + f"gap beyond noise {result['gap_before']['overall']:.4g} -> {result['gap_after']['overall']:.4g}")
    dump_card(card, material_out, header=header)
    plots = {}
    try:
        plots["curves"] = plot_curves(result["measured"], result["sims_before"][0], final["sims"][0] if missing else None,
                                      os.path.join(out, "curves.png"),
                                      title=f"{result['case'].experiment}: measured, before and after"
                                            + (f" ({missing})" if missing else ""))
        plots["gaps"] = plot_gaps(result["gap_before"], result["gap_after"] if missing else None,
                                  os.path.join(out, "gaps.png"), result["noise_check"],
                                  raw_before=result.get("raw_gap_before"))
        sig = plot_signatures(result["feats_before"], rg.residuals(result["feats_before"]), result["candidates"],
                              os.path.join(out, "signatures.png"))
        if sig:
            plots["signatures"] = sig
    except Exception as exc:  # plots are a convenience: never lose the diagnosis for a plotting error
        plots["error"] = f"{type(exc).__name__}: {exc}"
    report_path = os.path.join(out, "report.md")
    doc = build_json(result, material_out, [p for k, p in plots.items() if k != "error"], report_path)
    atomic_write_json(os.path.join(out, "diagnosis.json"), doc)
    atomic_write_text(report_path, build_markdown(result, doc, plots))
    result["json"] = doc
    result["report"] = report_path
    return doc
