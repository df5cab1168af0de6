"""Sensitivity report of the sand direct shear (seed 001 Fig. 6) from the batch output directories.

    /usr/bin/python3 scripts/sand_sensitivity_report.py results/sand-sensitivity

For each of ``friction``, ``rolling``, ``damping`` under the directory (one ``yade-lab batch`` output per table):
shear stress and vertical displacement against horizontal displacement (``<param>.png``) and a table of peak and
residual (last quarter of the travel) shear stress and the final vertical displacement (``sensitivity.json``).
"""
import glob
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from yade_lab.measured import read_curve  # noqa: E402
from yade_lab.post.plots import Figure, _save  # noqa: E402


def analyse(csv):
    c = read_curve(csv)
    x, tau = c.columns["shear_displacement_mm"], c.columns["shear_stress_kpa"]
    dz = c.columns.get("normal_displacement_mm")
    tail = x >= 0.75 * x[-1]
    return {"file": os.path.basename(csv), "peak_kpa": float(tau.max()), "residual_kpa": float(tau[tail].mean()),
            "vertical_displacement_end_mm": float(dz[-1]) if dz is not None else None}, (x, tau, dz)


def main(root):
    out = {}
    for param in ("friction", "rolling", "damping"):
        csvs = sorted(glob.glob(os.path.join(root, param, "shear-*.csv")))
        if not csvs:
            continue
        rows, curves = [], []
        for f in csvs:
            r, c = analyse(f)
            rows.append(r)
            curves.append((os.path.basename(f)[:-4], c))
        fig = Figure(figsize=(10, 4))
        a1, a2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
        for lab, (x, tau, dz) in curves:
            a1.plot(x, tau, label=lab)
            if dz is not None:
                a2.plot(x, dz, label=lab)
        a1.set_xlabel("horizontal displacement (mm)"), a1.set_ylabel("shear stress T/A (kPa)")
        a2.set_xlabel("horizontal displacement (mm)"), a2.set_ylabel("vertical displacement (mm, dilation > 0)")
        a1.legend(fontsize=7)
        _save(fig, os.path.join(root, f"{param}.png"))
        out[param] = rows
        for r in rows:
            print(param, r)
    with open(os.path.join(root, "sensitivity.json"), "w") as fh:
        json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "results/sand-sensitivity")
