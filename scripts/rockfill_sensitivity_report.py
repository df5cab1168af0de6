"""Sensitivity report of the rockfill direct shear (seed 000 Figs. 9-11) from the batch output directories.

    /usr/bin/python3 scripts/rockfill_sensitivity_report.py results/rockfill-sensitivity

For each of ``friction``, ``stiffness``, ``rolling`` under the given directory (one ``yade-lab batch``
output per table): a plot of the shear stress curves (``<param>.png``) and a table of the end shear
strength (at 5 % shear strain) and the initial shear stiffness (secant of tau against shear strain at
``INITIAL_STRAIN``), written to ``sensitivity.json`` and printed.
"""
import glob
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from yade_lab.measured import read_curve  # noqa: E402
from yade_lab.post import plots  # noqa: E402

INITIAL_STRAIN = 0.005  # 0.5 % shear strain


def analyse(csv):
    c = read_curve(csv)
    g, tau = c.columns["shear_strain"], c.columns["shear_stress_kpa"]
    t5 = float(np.interp(0.05, g, tau)) if g[-1] >= 0.05 - 1e-9 else float(tau[-1])
    t0 = float(np.interp(INITIAL_STRAIN, g, tau))
    return {"file": os.path.basename(csv), "end_shear_strength_kpa": t5,
            "initial_shear_stiffness_kpa": (t0 - float(tau[0])) / INITIAL_STRAIN}, (g, tau)


def main(root):
    out = {}
    for param in ("friction", "stiffness", "rolling"):
        d = os.path.join(root, param)
        csvs = sorted(glob.glob(os.path.join(d, "shear-*.csv")))
        if not csvs:
            continue
        rows, curves = [], []
        for csv in csvs:
            row, (g, tau) = analyse(csv)
            row["tag"] = row["file"].split("kpa-", 1)[-1][:-4]
            rows.append(row)
            curves.append((row["tag"], g, tau))
        plots.plot_curves(curves, "shear strain (%)", "shear stress (kPa)", os.path.join(root, f"{param}.png"),
                          title=f"rockfill 75 kPa: influence of {param}", x_scale=100)
        out[param] = rows
        print(f"{param}:")
        for r in rows:
            print(f"  {r['tag']:>8}  end strength {r['end_shear_strength_kpa']:7.2f} kPa   initial stiffness "
                  f"{r['initial_shear_stiffness_kpa']:9.0f} kPa")
    with open(os.path.join(root, "sensitivity.json"), "w") as fh:
        json.dump({"initial_strain": INITIAL_STRAIN, "tables": out}, fh, indent=1)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "results/rockfill-sensitivity")
