"""Grain size distribution from a sieve table (seed 001, section 2.4, Fig. 4): pure numpy, no YADE.

A sieve table is a list of ``[opening_mm, retained]`` rows, coarsest sieve first: ``retained`` is the
mass (any unit: g, kg or percent) left on that sieve. The mass on a sieve is modelled by spheres whose
diameters are spread linearly (uniformly, by number) between that sieve's opening and the opening of the
sieve above it (Fig. 4a); the first row is the top sieve (everything passes it; its ``retained`` must be 0)
and bounds the coarsest class. The pan (``sieve_pan``: mass passing the last sieve) and every class finer
than ``fines_diameter`` (0.075 mm, the fines) are left out, and their mass goes to the other classes in
proportion (Fig. 4b: the modelled mass per sieve is slightly larger than the real one). The coarsest
diameter is capped at ``max_diameter`` (1.6 mm in the paper).

Parallel gradation (section 5): ``scale`` multiplies every diameter (openings, cap and fines limit), so
the curve keeps its shape and moves to the right on the log axis.

Lengths: openings in mm in the table (as a lab sheet); every function returns metres.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import LabInputError


def validate_sieve_table(source, key, value) -> list:
    """Check a sieve table; returns ``[[opening_mm, retained], ...]`` (floats), coarsest first."""
    if isinstance(value, dict):
        value = [[k, v] for k, v in value.items()]
    if not isinstance(value, (list, tuple)) or len(value) < 2:
        raise LabInputError(source, key, "must be a list of at least two [opening_mm, retained_mass] rows, "
                                         "coarsest sieve first (the first row is the top sieve, retained 0)")
    rows = []
    for i, row in enumerate(value):
        if isinstance(row, dict):
            row = [row.get("opening_mm"), row.get("retained")]
        if not isinstance(row, (list, tuple)) or len(row) != 2:
            raise LabInputError(source, f"{key}[{i}]", "must be a pair [opening_mm, retained_mass]")
        vals = []
        for what, x in zip(("opening_mm", "retained mass"), row):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
                raise LabInputError(source, f"{key}[{i}]", f"{what} must be a finite number, got {x!r}")
            vals.append(float(x))
        if vals[0] <= 0:
            raise LabInputError(source, f"{key}[{i}]", f"opening must be > 0 mm, got {vals[0]:g}")
        if vals[1] < 0:
            raise LabInputError(source, f"{key}[{i}]", f"retained mass must be >= 0, got {vals[1]:g}")
        rows.append(vals)
    for i in range(1, len(rows)):
        if rows[i][0] >= rows[i - 1][0]:
            raise LabInputError(source, f"{key}[{i}]", "sieve openings must decrease strictly down the table "
                                                       f"(coarsest first): {rows[i][0]:g} mm after {rows[i - 1][0]:g} mm")
    if rows[0][1] != 0:
        raise LabInputError(source, f"{key}[0]", "the first row is the top sieve that everything passes: its "
                                                 "retained mass must be 0 (it only bounds the coarsest class)")
    if sum(r[1] for r in rows) <= 0:
        raise LabInputError(source, key, "no mass retained on any sieve")
    return rows


def size_classes(table, max_diameter=None, fines_diameter=7.5e-5, scale=1.0, source="<card>",
                 key="sieve_table") -> list[tuple[float, float, float]]:
    """Modelled classes ``(d_lo, d_hi, mass_fraction)`` in m, finest first; fractions sum to 1.

    Class i holds the mass retained on sieve i, diameters between its opening and the one above;
    classes below ``fines_diameter`` are dropped, ``d_hi`` is capped at ``max_diameter``.
    """
    rows = validate_sieve_table(source, key, table)
    s = float(scale)
    cap = None if max_diameter is None else float(max_diameter) * s
    fines = float(fines_diameter or 0.0) * s
    out = []
    for i in range(1, len(rows)):
        lo, hi, m = rows[i][0] * 1e-3 * s, rows[i - 1][0] * 1e-3 * s, rows[i][1]
        if m <= 0 or lo < fines * (1 - 1e-9):
            continue
        if cap is not None:
            if lo >= cap:
                raise LabInputError(source, f"{key}[{i}]", f"sieve opening {rows[i][0]:g} mm is at or above "
                                                           f"max_diameter {cap / s * 1e3:g} mm with mass on it")
            hi = min(hi, cap)
        out.append((lo, hi, m))
    if not out:
        raise LabInputError(source, key, "no mass left after removing the fines: nothing to model")
    total = sum(c[2] for c in out)
    return sorted([(lo, hi, m / total) for lo, hi, m in out])


def mean_cube(lo, hi) -> float:
    """Mean of d^3 for d uniform in [lo, hi]."""
    if hi - lo <= 0:
        return lo ** 3
    return (hi ** 4 - lo ** 4) / (4.0 * (hi - lo))


def diameters_for_volume(classes, solid_volume, rng=None) -> np.ndarray:
    """Sphere diameters (m) whose solid volume per class is the class's mass fraction of ``solid_volume``.

    Per class, n = round(f V / (pi/6 <d^3>)) spheres with diameters evenly spread over [d_lo, d_hi]
    (stratified: d_k = d_lo + (k + u_k) (d_hi - d_lo) / n, u_k uniform in [0, 1) from ``rng``, or the
    midpoints without one), returned shuffled when ``rng`` is given.
    """
    out = []
    for lo, hi, f in classes:
        n = int(round(f * solid_volume / (math.pi / 6.0 * mean_cube(lo, hi))))
        if n <= 0:
            continue
        u = rng.random(n) if rng is not None else np.full(n, 0.5)
        out.append(lo + (np.arange(n) + u) * (hi - lo) / n)
    d = np.concatenate(out) if out else np.zeros(0)
    if rng is not None:
        rng.shuffle(d)
    return d


def retained_fractions(diameters, table, scale=1.0) -> np.ndarray:
    """Mass fraction of spheres retained on each sieve of ``table`` (a sphere of diameter d stays on the
    coarsest sieve with opening <= d); one value per table row, then the pan; sums to 1."""
    rows = validate_sieve_table("<array>", "sieve_table", table)
    op = np.array([r[0] for r in rows]) * 1e-3 * float(scale)
    d = np.asarray(diameters, float)
    m = d ** 3
    out = np.zeros(len(op) + 1)
    idx = np.searchsorted(-op, -d, side="left")  # first sieve (coarsest first) with opening <= d
    np.add.at(out, idx, m)
    return out / m.sum()


def table_fractions(table) -> np.ndarray:
    """Mass fractions of the table's rows as entered, normalised on the retained mass (no pan)."""
    rows = validate_sieve_table("<array>", "sieve_table", table)
    m = np.array([r[1] for r in rows] + [0.0])
    return m / m.sum()


def modelled_fractions(table, max_diameter=None, fines_diameter=7.5e-5) -> np.ndarray:
    """The fractions the model should reproduce: the table's, without the fines, renormalised (per row + pan)."""
    rows = validate_sieve_table("<array>", "sieve_table", table)
    classes = size_classes(table, max_diameter, fines_diameter)
    out = np.zeros(len(rows) + 1)
    for lo, _hi, f in classes:
        i = int(np.argmin([abs(r[0] * 1e-3 - lo) for r in rows]))
        out[i] += f
    return out


def gradation_summary(classes, diameters) -> dict:
    """Numbers of the modelled gradation (m): d_min, d_max, d50 by mass, mean diameter by number."""
    d = np.asarray(diameters, float)
    order = np.argsort(d)
    cm = np.cumsum(d[order] ** 3) / np.sum(d ** 3)
    return {"d_min_m": float(d.min()), "d_max_m": float(d.max()), "d_mean_m": float(d.mean()),
            "d50_mass_m": float(d[order][np.searchsorted(cm, 0.5)]),
            "d_equivalent_volume_m": float(np.mean(d ** 3) ** (1 / 3)), "particles": int(len(d)),
            "classes": [{"d_lo_m": lo, "d_hi_m": hi, "mass_fraction": f} for lo, hi, f in classes]}


def tile_packing(centres, radii, box_length, box_width, tiles: int):
    """A packing ``tiles`` times finer in the same box: every position and radius / tiles, copied tiles x tiles x
    tiles times side by side (x, y over the box, z over the source's height max(z + r)). Returns (centres m,
    radii m); the count is tiles^3 x the source's. Copies do not overlap when the source lies inside its box.
    For cost probes of fine specimens (scripts/sand_throughput_probe.py), not for results: the fabric repeats."""
    n = int(tiles)
    if n != tiles or n < 1:
        raise ValueError(f"tile_packing: tiles must be >= 1, got {tiles!r}")
    c = np.asarray(centres, dtype=float) / n
    r = np.asarray(radii, dtype=float) / n
    height = float(np.max(c[:, 2] + r))
    step = np.array([box_length / n, box_width / n, height])
    shifts = [np.array([i, j, k]) * step for k in range(n) for j in range(n) for i in range(n)]
    return np.concatenate([c + d for d in shifts]), np.tile(r, n ** 3)

