"""Headless matplotlib plots (Agg backend) of the post-processing results, labelled with units.

Inputs in SI (Pa, fractions); plots show kPa and percent. Every function writes one PNG
atomically and returns its path. No pyplot state is used, so the functions are thread-safe and
never open a window.
"""
from __future__ import annotations

import os
import tempfile

import matplotlib

matplotlib.use("Agg")
from matplotlib.figure import Figure  # noqa: E402

import numpy as np  # noqa: E402

from yade_lab.post import criteria as _criteria  # noqa: E402
from yade_lab.post import dilatancy as _dil  # noqa: E402
from yade_lab.post import fabric as _fabric  # noqa: E402

KPA = 1e-3


def _save(fig, path):
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".png", dir=directory)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def _fig(ncols=1, nrows=1, size=(6.0, 4.5), **kw):
    fig = Figure(figsize=(size[0] * ncols, size[1] * nrows))
    axes = fig.subplots(nrows, ncols, **kw)
    return fig, axes


def plot_curves(series, xlabel, ylabel, path, title="", x_scale=1.0, y_scale=1.0):
    """Several curves on one axis: series = [(label, x, y), ...]; x and y multiplied by the scales."""
    fig, ax = _fig()
    for label, x, y in series:
        ax.plot(np.asarray(x) * x_scale, np.asarray(y) * y_scale, marker="." if len(x) < 30 else None,
                label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    if series:
        ax.legend(fontsize=8)
    return _save(fig, path)


def plot_qp_lines(paths_pq, lines, path, title="q-p' plane"):
    """Stress paths and strength lines: paths_pq = [(label, p, q)], lines = {label: (M, points_p, points_q)}."""
    fig, ax = _fig()
    pmax = 1.0
    for label, p, q in paths_pq:
        ax.plot(np.asarray(p) * KPA, np.asarray(q) * KPA, lw=1, label=label)
        pmax = max(pmax, float(np.max(p)))
    for label, (M, pp, qq) in lines.items():
        ax.plot(np.asarray(pp) * KPA, np.asarray(qq) * KPA, "o")
        pmax = max(pmax, float(np.max(pp)))
        x = np.array([0.0, pmax * 1.1])
        ax.plot(x * KPA, M * x * KPA, "--", label=f"{label}: M = {M:.3f}")
    ax.set_xlabel("mean effective stress p' (kPa)")
    ax.set_ylabel("deviator stress q (kPa)")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_stress_dilatancy(eta, d, fits, path, title="stress-dilatancy"):
    """d against eta with each fitted model (fits: name -> FitResult)."""
    fig, ax = _fig()
    eta, d = np.asarray(eta), np.asarray(d)
    ax.plot(eta, d, ".", ms=3, label="data", color="0.4")
    lo, hi = float(np.min(eta)), float(np.max(eta))
    x = np.linspace(max(lo, 1e-3), hi, 200)
    for name, fit in fits.items():
        model = _dil.STRESS_DILATANCY_MODELS[name]
        args = [fit.params[k] for k in {"roscoe": ["M"], "rowe": ["M"], "nova": ["M", "lambda"],
                                        "lagioia": ["M", "lambda", "alpha"]}[name]]
        ax.plot(x, model(x, *args), label=f"{name} " + ", ".join(f"{k}={v:.3g}" for k, v in fit.params.items()))
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("stress ratio eta = q/p' (-)")
    ax.set_ylabel("dilatancy d = d(eps_v)/d(eps_d) (-, contraction > 0)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    return _save(fig, path)


def plot_mohr_coulomb(envelopes, path, title="Mohr-Coulomb envelope"):
    """Strength points and envelopes: envelopes = {label: (normal_pa, shear_pa, mohr_coulomb_envelope dict)}."""
    fig, ax = _fig()
    smax = max([float(np.max(sn)) for sn, _, _ in envelopes.values()] + [1.0])
    for label, (sn, tau, env) in envelopes.items():
        line = ax.plot(np.asarray(sn) * KPA, np.asarray(tau) * KPA, "o")[0]
        x = np.array([0.0, smax * 1.15])
        ax.plot(x * KPA, (env["c_pa"] + env["tan_phi"] * x) * KPA, "--", color=line.get_color(),
                label=f"{label}: c = {env['c_pa'] * KPA:.1f} kPa, phi = {env['phi_deg']:.1f} deg")
    ax.set_xlabel("normal stress (kPa)")
    ax.set_ylabel("shear strength (kPa)")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_friction_angle_b(b, phi_deg, criteria, p, path, title="friction angle against b"):
    """Measured phi(b) points and each criterion's prediction at mean stress p (criteria: name -> Criterion)."""
    fig, ax = _fig()
    ax.plot(b, phi_deg, "ko", label="measured")
    for name, crit in criteria.items():
        bb, ff = _criteria.friction_angle_curve(crit, p)
        ax.plot(bb, ff, label=crit.label)
    ax.set_xlabel("intermediate principal stress ratio b (-)")
    ax.set_ylabel("friction angle phi (deg)")
    ax.set_title(f"{title} (p = {p * KPA:.0f} kPa)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_pi_plane(criteria, p, s1, s2, s3, path, title="deviatoric (pi) plane"):
    """Traces of the criteria at mean stress p and the failure points (s1, s2, s3 in Pa)."""
    fig, ax = _fig(size=(5.5, 5.5))
    for name, crit in criteria.items():
        x, y = _criteria.pi_plane_trace(crit, p)
        ax.plot(x * KPA, y * KPA, label=crit.label)
    if len(s1):
        x, y = _criteria.pi_plane_coordinates(s1, s2, s3)
        ax.plot(x * KPA, y * KPA, "ko", label="failure points")
    r = 0.0
    for line in ax.get_lines():
        r = max(r, float(np.nanmax(np.hypot(line.get_xdata(), line.get_ydata()))))
    for ang, lab in zip(np.radians([90, 210, 330]), ("s1", "s2", "s3")):
        ax.plot([0, 1.1 * r * np.cos(ang)], [0, 1.1 * r * np.sin(ang)], color="0.7", lw=0.8)
        ax.text(1.15 * r * np.cos(ang), 1.15 * r * np.sin(ang), lab, ha="center", va="center")
    ax.set_aspect("equal")
    ax.set_xlabel("deviatoric plane coordinate (kPa)")
    ax.set_ylabel("deviatoric plane coordinate (kPa)")
    ax.set_title(f"{title}, p = {p * KPA:.0f} kPa")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    return _save(fig, path)


def plot_meridian(criteria, p_points, q_points, path, b=0.0, title="meridian (p-q) plane"):
    """q at failure against p for each criterion at ratio b, with the measured failure points."""
    fig, ax = _fig()
    pmax = float(np.max(p_points)) * 1.3 if len(p_points) else 1e5
    pp = np.linspace(pmax / 100, pmax, 100)
    for name, crit in criteria.items():
        _, qq = _criteria.meridian_trace(crit, pp, b)
        ax.plot(pp * KPA, qq * KPA, label=crit.label)
    ax.plot(np.asarray(p_points) * KPA, np.asarray(q_points) * KPA, "ko", label="failure points")
    ax.set_xlabel("mean stress p (kPa)")
    ax.set_ylabel("deviator stress q at failure (kPa)")
    ax.set_title(f"{title}, b = {b:g}")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_principal_strains(b, k2, k3, fit, path, title="principal deviatoric strain ratios (Eqs. 7-8)"):
    """k2 = e2/e1 and k3 = e3/e1 against b with the fitted Eqs. 7-8 (fit may be None)."""
    from yade_lab.post.strains import deviatoric_ratio_e2, deviatoric_ratio_e3
    fig, ax = _fig()
    ax.plot(b, k2, "o", label="e2/e1")
    ax.plot(b, k3, "s", label="e3/e1")
    if fit is not None:
        bb = np.linspace(0, 1, 101)
        ax.plot(bb, deviatoric_ratio_e2(bb, fit.params["A2"], fit.params["C"]), "-", label="Eq. 7 fit")
        ax.plot(bb, deviatoric_ratio_e3(bb, fit.params["A2"], fit.params["C"]), "--", label="Eq. 8 fit")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("intermediate principal stress ratio b (-)")
    ax.set_ylabel("deviatoric strain ratio (-)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_lode_dependence(theta, values, fit, path, name="M"):
    """values(theta) in polar coordinates with the fitted value0 g(theta) of Eq. 15 (fit may be None)."""
    fig = Figure(figsize=(5.5, 5.5))
    ax = fig.add_subplot(111, projection="polar")
    ax.plot(theta, values, "ko", label=f"{name} (data)")
    if fit is not None:
        th = np.linspace(0, np.pi / 3, 100)
        ax.plot(th, fit.params["value0"] * _dil.shape_function(th, fit.params["K"], fit.params["a"]),
                label=f"Eq. 15: K = {fit.params['K']:.3f}, a = {fit.params['a']:.3f}")
    ax.set_thetamin(0)
    ax.set_thetamax(60)
    ax.set_title(f"{name} against Lode angle (deg)")
    ax.legend(fontsize=8, loc="lower left")
    return _save(fig, path)


def plot_fabric_rose(normals, path, bins=36, title="contact orientations"):
    """Rose diagrams of contact normals in the XY, YZ and ZX planes with the fitted Eq. 1."""
    fig = Figure(figsize=(13.0, 4.5))
    th = np.linspace(-np.pi, np.pi, 361)
    for k, plane in enumerate(_fabric.PLANES):
        ax = fig.add_subplot(1, 3, k + 1, projection="polar")
        ang = _fabric.contact_angles(normals, plane)
        hist, edges = np.histogram(ang, bins=bins, range=(-np.pi, np.pi), density=True)
        ax.bar(edges[:-1], hist, width=np.diff(edges), align="edge", alpha=0.5, edgecolor="k")
        fit = _fabric.anisotropy_from_angles(ang)
        ax.plot(th, _fabric.orientation_density(th, fit["alpha"], fit["theta0_deg"]), "r-")
        ax.set_title(f"{plane}: alpha = {fit['alpha']:.3f}, theta0 = {fit['theta0_deg']:.0f} deg\n"
                     "(density per radian)", fontsize=9)
    fig.suptitle(title)
    return _save(fig, path)
