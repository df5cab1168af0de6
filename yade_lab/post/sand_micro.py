"""Micromechanics of a sand direct shear run (seed 001, Figs. 8-11) from its snapshot file: plain numpy.

Input: ``<label>-micro.npz`` written by ``yade_lab.engine.sandshear`` (positions at the start of shear, after
``window`` of displacement, ``window`` before the end and at the end; sphere-sphere contacts at the start
and end: centres, normal, |Fn|, |Fs|). Velocities are displacement over the window / its duration.

Outputs (PNG, headless) and numbers:

- contact force network at the start and end (xz projection, line width ~ |Fn|, contacts above the mean);
- polar distribution of contact orientation and mean normal force magnitude in the shear plane (xz):
  orientation theta = atan2(n_z, n_x) folded into [0, 180) deg, 10 deg bins; the ratio of the mean force
  of near-vertical (60-120 deg) to near-horizontal (0-30, 150-180 deg) contacts, and the major principal
  direction of the force tensor sum(|Fn| n n) in xz, from +x (the paper: vertical forces ~2x horizontal at
  the start, a strut near 19.5 deg at the end);
- velocity fields on a grid of cells of 3 x 1.2 mm x upscale (the paper's cell), in the imposed
  displacement plane (xz, averaged over y) and out of it (yz, averaged over x);
- shear band thickness: the z range over which the x velocity, averaged in slabs of d_mean / 2, falls
  from 90 % to 10 % of the lower box velocity, in mean diameters (the paper: about 2.5).
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

from yade_lab.post.plots import Figure, _save


def load(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    d["meta"] = json.loads(str(d["meta"]))
    return d


def velocities(d) -> tuple[np.ndarray, np.ndarray]:
    ta, tb, tc, td = d["times"]
    v0 = (d["pos_start_window"] - d["pos_start"]) / max(tb - ta, 1e-30)
    v1 = (d["pos_end"] - d["pos_end_window"]) / max(td - tc, 1e-30)
    return v0, v1


def orientation_distribution(contacts, bin_deg=10.0) -> dict:
    """Contact orientations in xz folded to [0, 180) deg: counts and mean |Fn| per bin."""
    n = contacts[:, 6:9]
    fn = contacts[:, 9]
    th = np.degrees(np.arctan2(n[:, 2], n[:, 0])) % 180.0
    edges = np.arange(0.0, 180.0 + 1e-9, bin_deg)
    idx = np.clip(np.digitize(th, edges) - 1, 0, len(edges) - 2)
    count = np.bincount(idx, minlength=len(edges) - 1)
    fsum = np.bincount(idx, weights=fn, minlength=len(edges) - 1)
    mean_f = np.where(count > 0, fsum / np.maximum(count, 1), 0.0)
    vert = (th >= 60) & (th <= 120)
    hor = (th <= 30) | (th >= 150)
    # force tensor in xz: sum |Fn| n n
    nx, nz = n[:, 0], n[:, 2]
    t = np.array([[np.sum(fn * nx * nx), np.sum(fn * nx * nz)], [np.sum(fn * nx * nz), np.sum(fn * nz * nz)]])
    w, vec = np.linalg.eigh(t)
    major = vec[:, int(np.argmax(w))]
    ang = math.degrees(math.atan2(major[1], major[0])) % 180.0
    return {"bin_edges_deg": edges.tolist(), "count": count.tolist(), "mean_normal_force_n": mean_f.tolist(),
            "vertical_over_horizontal_mean_force": float(fn[vert].mean() / fn[hor].mean())
            if vert.any() and hor.any() else None,
            "major_force_direction_deg": float(ang), "anisotropy": float((w.max() - w.min()) / (w.max() + w.min())),
            "mean_normal_force_n_all": float(fn.mean()) if len(fn) else None, "contacts": int(len(fn))}


def cell_field(pos, vel, a_axis, b_axis, a_size, b_size, a_range, b_range) -> dict:
    """Mean velocity components (a, b) of the particles in each cell of an (a, b) grid."""
    na = max(1, int(round((a_range[1] - a_range[0]) / a_size)))
    nb = max(1, int(round((b_range[1] - b_range[0]) / b_size)))
    ia = np.clip(((pos[:, a_axis] - a_range[0]) / (a_range[1] - a_range[0]) * na).astype(int), 0, na - 1)
    ib = np.clip(((pos[:, b_axis] - b_range[0]) / (b_range[1] - b_range[0]) * nb).astype(int), 0, nb - 1)
    k = ia * nb + ib
    cnt = np.bincount(k, minlength=na * nb)
    va = np.bincount(k, weights=vel[:, a_axis], minlength=na * nb) / np.maximum(cnt, 1)
    vb = np.bincount(k, weights=vel[:, b_axis], minlength=na * nb) / np.maximum(cnt, 1)
    ca = a_range[0] + (np.arange(na) + 0.5) * (a_range[1] - a_range[0]) / na
    cb = b_range[0] + (np.arange(nb) + 0.5) * (b_range[1] - b_range[0]) / nb
    A, B = np.meshgrid(ca, cb, indexing="ij")
    return {"a": A, "b": B, "va": va.reshape(na, nb), "vb": vb.reshape(na, nb), "count": cnt.reshape(na, nb)}


def shear_band(pos, vel, v_box, d_mean, height) -> dict:
    """x-velocity profile over z (slabs of d_mean / 2) and the 90 %-10 % band thickness (m and in d_mean)."""
    dz = d_mean / 2.0
    edges = np.arange(0.0, height + dz, dz)
    idx = np.clip(np.digitize(pos[:, 2], edges) - 1, 0, len(edges) - 2)
    cnt = np.bincount(idx, minlength=len(edges) - 1)
    vx = np.bincount(idx, weights=vel[:, 0], minlength=len(edges) - 1) / np.maximum(cnt, 1) / v_box
    zc = 0.5 * (edges[1:] + edges[:-1])
    ok = cnt >= 3
    z, u = zc[ok], vx[ok]
    out = {"z_m": z.tolist(), "vx_over_v_box": u.tolist()}
    if len(z) < 3:
        return out

    def crossing(level):
        # highest z below which the profile stays above level (profile falls with z)
        above = u >= level
        for j in range(len(z) - 1):
            if above[j] and not above[j + 1]:
                return float(z[j] + (u[j] - level) / (u[j] - u[j + 1]) * (z[j + 1] - z[j]))
        return None
    z90, z10 = crossing(0.9), crossing(0.1)
    if z90 is not None and z10 is not None and z10 > z90:
        out.update(z90_m=z90, z10_m=z10, thickness_m=z10 - z90, thickness_in_mean_diameters=(z10 - z90) / d_mean)
    return out


def analyse(path, out_dir, label="run") -> dict:
    d = load(path)
    m = d["meta"]
    v0, v1 = velocities(d)
    s = float(m["upscale"])
    L, W, H = m["box_length"], m["box_width"], m["height"]
    res = {"file": os.path.basename(path)}
    res["polar_start"] = orientation_distribution(d["contacts_start"])
    res["polar_end"] = orientation_distribution(d["contacts_end"])
    res["shear_band_start"] = shear_band(d["pos_start"], v0, m["shear_velocity"], m["d_mean"], H)
    res["shear_band_end"] = shear_band(d["pos_end_window"], v1, m["shear_velocity"], m["d_mean"], H)
    cell = (3e-3 * s, 1.2e-3 * s)
    res["cell_size_m"] = list(cell)
    fields = {}
    for tag, pos, v in (("start", d["pos_start"], v0), ("end", d["pos_end_window"], v1)):
        fields[tag] = {"in_plane": cell_field(pos, v, 0, 2, cell[0], cell[1], (0.0, L), (0.0, H)),
                       "out_of_plane": cell_field(pos, v, 1, 2, cell[0], cell[1], (0.0, W), (0.0, H))}
        ip, op = fields[tag]["in_plane"], fields[tag]["out_of_plane"]
        mag_in = np.hypot(ip["va"], ip["vb"])[ip["count"] > 0]
        mag_out = np.abs(op["va"])[op["count"] > 0]
        res[f"velocity_{tag}"] = {"mean_particles_per_in_plane_cell": float(ip["count"][ip["count"] > 0].mean()),
                                  "mean_in_plane_speed_m_per_s": float(mag_in.mean()),
                                  "mean_out_of_plane_speed_m_per_s": float(mag_out.mean()),
                                  "in_over_out_of_plane": float(mag_in.mean() / max(mag_out.mean(), 1e-30))}
    figs = []
    figs.append(_force_network(d, os.path.join(out_dir, f"{label}-force-network.png"), L, H))
    figs.append(_polar(res, os.path.join(out_dir, f"{label}-polar-forces.png")))
    figs.append(_fields(fields, "in_plane", os.path.join(out_dir, f"{label}-velocity-in-plane.png"), "x (mm)"))
    figs.append(_fields(fields, "out_of_plane", os.path.join(out_dir, f"{label}-velocity-out-of-plane.png"),
                        "y (mm)"))
    figs.append(_profile(res, os.path.join(out_dir, f"{label}-velocity-profile.png")))
    res["figures"] = [os.path.basename(f) for f in figs]
    return res


def _force_network(d, path, L, H):
    from matplotlib.collections import LineCollection
    fig = Figure(figsize=(10, 4))
    for k, (tag, c) in enumerate((("start", d["contacts_start"]), ("end", d["contacts_end"]))):
        ax = fig.add_subplot(1, 2, k + 1)
        fn = c[:, 9]
        sel = fn > fn.mean()
        segs = [[(a[0] * 1e3, a[2] * 1e3), (a[3] * 1e3, a[5] * 1e3)] for a in c[sel]]
        lc = LineCollection(segs, linewidths=0.3 + 2.5 * fn[sel] / fn.max(), colors="k")
        ax.add_collection(lc)
        ax.set_xlim(-2, L * 1e3 + 10)
        ax.set_ylim(0, H * 1e3 + 1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("z (mm)")
        ax.set_title(f"contact forces > mean, {tag} of shear (max {fn.max():.2g} N)")
    _save(fig, path)
    return path


def _polar(res, path):
    fig = Figure(figsize=(9, 4.5))
    for k, tag in enumerate(("start", "end")):
        p = res[f"polar_{tag}"]
        ax = fig.add_subplot(1, 2, k + 1, projection="polar")
        e = np.radians(np.array(p["bin_edges_deg"]))
        f = np.array(p["mean_normal_force_n"])
        w = e[1] - e[0]
        ax.bar(np.concatenate([e[:-1], e[:-1] + np.pi]), np.concatenate([f, f]), width=w, align="edge",
               edgecolor="k", color="0.7")
        ax.set_title(f"{tag}: mean |Fn| (N) by orientation in xz\nmajor direction {p['major_force_direction_deg']:.1f} deg")
    _save(fig, path)
    return path


def _fields(fields, which, path, xlabel):
    fig = Figure(figsize=(10, 4))
    for k, tag in enumerate(("start", "end")):
        f = fields[tag][which]
        ax = fig.add_subplot(1, 2, k + 1)
        ax.quiver(f["a"] * 1e3, f["b"] * 1e3, f["va"], f["vb"], angles="xy")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("z (mm)")
        ax.set_aspect("equal")
        ax.set_title(f"{tag} of shear: cell-averaged velocity ({which.replace('_', ' ')})")
    _save(fig, path)
    return path


def _profile(res, path):
    fig = Figure(figsize=(5, 4))
    ax = fig.add_subplot(1, 1, 1)
    for tag in ("start", "end"):
        b = res[f"shear_band_{tag}"]
        ax.plot(b["vx_over_v_box"], np.array(b["z_m"]) * 1e3, "o-", label=tag + (
            f" (band {b['thickness_in_mean_diameters']:.1f} d_mean)" if "thickness_in_mean_diameters" in b else ""))
    ax.set_xlabel("v_x / v_lower box")
    ax.set_ylabel("z (mm)")
    ax.legend()
    _save(fig, path)
    return path
