"""Plots of the calibration and the sensitivity analysis (matplotlib, Agg backend, PNG)."""
from __future__ import annotations

import os

import numpy as np

from .objective import axes_of, condition_label


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_fit(measured: list, curves: dict, path: str, title: str = "") -> str:
    """Measured against simulated curves. ``curves``: label -> list of simulated Curve|None (one per
    measured curve), e.g. {'before': [...], 'after': [...]}. One panel per condition; for triaxial
    curves with p' a last panel with the q-p' paths."""
    plt = _plt()
    n = len(measured)
    qp = measured and measured[0].kind == "triaxial"
    ncols = n + (1 if qp else 0)
    fig, axes = plt.subplots(1, ncols, figsize=(4.2 * ncols, 3.6), squeeze=False)
    axes = axes[0]
    styles = {"before": dict(color="0.55", ls="--"), "after": dict(color="C3", ls="-")}
    for i, m in enumerate(measured):
        ax = axes[i]
        xcol, ycol, _ = axes_of(m)
        xs = np.asarray(m.columns[xcol])
        scale = 100.0 if "strain" in xcol else 1.0
        ax.plot(xs * scale, m.columns[ycol], "ko", ms=5 if len(m) < 5 else 2.5, label="measured", zorder=3)
        for j, (lab, sims) in enumerate(curves.items()):
            s = sims[i] if sims else None
            if s is None or xcol not in s.columns:
                continue
            st = styles.get(lab, dict(color=f"C{j}", ls="-"))
            ax.plot(np.asarray(s.columns[xcol]) * scale, s.columns[ycol], label=lab, **st)
        ax.set_xlabel(f"{xcol.replace('_', ' ')}{' (%)' if scale == 100 else ''}")
        ax.set_ylabel(ycol.replace("_kpa", " (kPa)").replace("_", " "))
        ax.set_title(condition_label(m), fontsize=9)
        ax.grid(alpha=0.3)
        if i == 0:
            ax.legend(fontsize=8)
    if qp:
        ax = axes[-1]
        for j, (lab, sims) in enumerate(curves.items()):
            st = styles.get(lab, dict(color=f"C{j}", ls="-"))
            for k, s in enumerate(sims or []):
                if s is not None and "p_kpa" in s.columns:
                    ax.plot(s.columns["p_kpa"], s.columns["q_kpa"], label=lab if k == 0 else None, **st)
        for k, m in enumerate(measured):
            if "p_kpa" in m.columns:
                ax.plot(m.columns["p_kpa"], m.columns["q_kpa"], "ko", ms=4, label="measured" if k == 0 else None)
        ax.set_xlabel("p' (kPa)")
        ax.set_ylabel("q (kPa)")
        ax.set_title("q-p' paths", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_history(objectives: list, path: str) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.5))
    j = np.asarray(objectives, float)
    ax.semilogy(np.arange(1, len(j) + 1), j, "o", ms=3, color="0.5", label="evaluated")
    ax.semilogy(np.arange(1, len(j) + 1), np.minimum.accumulate(j), "-", color="C3", label="best so far")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("objective J")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_oat(rows: list, path: str, features: list) -> str:
    """One-at-a-time sweeps: each feature's simulated value against each parameter (unit scale)."""
    plt = _plt()
    n = max(1, len(features))
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), squeeze=False)
    params = sorted({r["parameter"] for r in rows})
    for i, f in enumerate(features):
        ax = axes[0][i]
        for j, p in enumerate(params):
            pts = sorted((r["u"], r["features"].get(f)) for r in rows if r["parameter"] == p)
            pts = [(u, v) for u, v in pts if v is not None]
            if pts:
                ax.plot([a for a, _ in pts], [b for _, b in pts], "o-", color=f"C{j}", label=p)
        ax.set_xlabel("parameter (0 = lower bound, 1 = upper)")
        ax.set_title(f, fontsize=9)
        ax.grid(alpha=0.3)
        if i == 0:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_morris(table: list, path: str, features: list) -> str:
    """Morris screening: mu* against sigma of the elementary effects, per feature."""
    plt = _plt()
    n = max(1, len(features))
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), squeeze=False)
    for i, f in enumerate(features):
        ax = axes[0][i]
        for j, row in enumerate(r for r in table if r["feature"] == f):
            if row["mu_star"] is None or row["sigma"] is None:  # every point of this feature failed
                continue
            if row.get("mu_star_conf") is not None:
                ax.errorbar(row["mu_star"], row["sigma"], xerr=row["mu_star_conf"], fmt="o", color=f"C{j}",
                            capsize=3)
                ax.annotate(row["parameter"], (row["mu_star"], row["sigma"]), fontsize=8)
                continue
            ax.plot(row["mu_star"], row["sigma"], "o", color=f"C{j}")
            ax.annotate(row["parameter"], (row["mu_star"], row["sigma"]), fontsize=8)
        ax.set_xlabel("mu* (mean |elementary effect|, bars: 95 % bootstrap)")
        ax.set_ylabel("sigma")
        ax.set_title(f, fontsize=9)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
