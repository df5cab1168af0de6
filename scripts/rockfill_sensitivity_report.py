"""Sensitivity report of the rockfill direct shear (seed 000 Figs. 9-11) from the batch output directories.

    /usr/bin/python3 scripts/rockfill_sensitivity_report.py results/rockfill-sensitivity

For each of ``friction``, ``stiffness``, ``rolling`` under the given directory (one ``yade-lab batch``
output per table): a plot of the shear stress curves (``<param>.png``) and a table of the end shear
strength (at 5 % shear strain) and the initial shear stiffness (secant of tau against shear strain at
``INITIAL_STRAIN``), written to ``sensitivity.json``, ``sensitivity.csv`` and ``sensitivity.md`` and printed.
Works on a partial set: a row is read from its contract CSV or, if the batch was stopped before writing
the CSVs, from its completed HDF5 run; rows of the table with neither are listed as not run.
"""
import csv as csvmod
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
TABLES = {"friction": ("rockfill_sensitivity_friction.table", "friction"),
          "stiffness": ("rockfill_sensitivity_stiffness.table", "stiffness"),
          "rolling": ("rockfill_sensitivity_rolling.table", "rolling_resistance")}


def _metrics(g, tau):
    g, tau = np.asarray(g, float), np.asarray(tau, float)
    t5 = float(np.interp(0.05, g, tau)) if g[-1] >= 0.05 - 1e-9 else float(tau[-1])
    t0 = float(np.interp(INITIAL_STRAIN, g, tau))
    return {"end_shear_strength_kpa": t5, "initial_shear_stiffness_kpa": (t0 - float(tau[0])) / INITIAL_STRAIN,
            "end_shear_strain": float(g[-1])}


def analyse(csv):
    c = read_curve(csv)
    g, tau = c.columns["shear_strain"], c.columns["shear_stress_kpa"]
    return dict(_metrics(g, tau), file=os.path.basename(csv)), (g, tau)


def _table_rows(param):
    """(tag, value) of each row of the shipped table, in order."""
    name, column = TABLES[param]
    rows, header = [], None
    with open(os.path.join(HERE, name)) as fh:
        for line in fh:
            line = line.split("#", 1)[0].strip()
            if not line:
                continue
            cells = line.split()
            if header is None:
                header = cells
                continue
            rows.append((cells[header.index("tag")], cells[header.index(column)]))
    return rows


def _runs(d):
    """tag -> (metrics, curve, source) from the CSVs of a batch directory, else its completed HDF5 runs."""
    found = {}
    for csv in sorted(glob.glob(os.path.join(d, "shear-*.csv"))):
        row, curve = analyse(csv)
        found[row["file"].split("kpa-", 1)[-1][:-4]] = (row, curve, os.path.basename(csv))
    from yade_lab.results import read_run
    from yade_lab.errors import LabInputError
    for h5 in sorted(glob.glob(os.path.join(d, "shear-*.h5"))):
        try:
            res = read_run(h5)
        except LabInputError:
            continue  # unfinished or failed
        tag = res.spec.params.get("tag") or ""
        if tag in found:
            continue
        g, tau = res.series["shear_strain"], res.series["shear_stress"] / 1e3
        row = dict(_metrics(g, tau), file=os.path.basename(h5))
        found[tag] = (row, (g, tau), os.path.basename(h5))
    return found


def main(root):
    out, flat = {}, []
    for param in TABLES:
        d = os.path.join(root, param)
        found = _runs(d) if os.path.isdir(d) else {}
        rows, curves = [], []
        for tag, value in _table_rows(param):
            if tag in found:
                row, (g, tau), src = found[tag]
                row = dict(row, tag=tag, value=value, status="run", source=src)
                curves.append((tag, g, tau))
            else:
                row = {"tag": tag, "value": value, "status": "not run"}
            rows.append(row)
            flat.append(dict(row, parameter=param))
        if curves:
            plots.plot_curves(curves, "shear strain (%)", "shear stress (kPa)", os.path.join(root, f"{param}.png"),
                              title=f"rockfill 75 kPa: influence of {param}", x_scale=100)
        out[param] = rows
        print(f"{param}:")
        for r in rows:
            if r["status"] == "run":
                print(f"  {r['tag']:>8}  end strength {r['end_shear_strength_kpa']:7.2f} kPa   initial stiffness "
                      f"{r['initial_shear_stiffness_kpa']:9.0f} kPa")
            else:
                print(f"  {r['tag']:>8}  not run")
    os.makedirs(root, exist_ok=True)
    with open(os.path.join(root, "sensitivity.json"), "w") as fh:
        json.dump({"initial_strain": INITIAL_STRAIN, "tables": out}, fh, indent=1)
    cols = ["parameter", "tag", "value", "status", "end_shear_strength_kpa", "initial_shear_stiffness_kpa",
            "end_shear_strain"]
    with open(os.path.join(root, "sensitivity.csv"), "w", newline="") as fh:
        w = csvmod.writer(fh)
        w.writerow(cols)
        for r in flat:
            w.writerow([_fmt(r.get(c)) for c in cols])
    with open(os.path.join(root, "sensitivity.md"), "w") as fh:
        fh.write("| parameter | row | value | end shear strength at 5 % (kPa) | initial shear stiffness (kPa) |\n")
        fh.write("| --- | --- | --- | --- | --- |\n")
        for r in flat:
            if r["status"] == "run":
                fh.write(f"| {r['parameter']} | {r['tag']} | {r['value']} | {r['end_shear_strength_kpa']:.1f} | "
                         f"{r['initial_shear_stiffness_kpa']:,.0f} |\n")
            else:
                fh.write(f"| {r['parameter']} | {r['tag']} | {r['value']} | not run | not run |\n")
    return out


def _fmt(v):
    return f"{v:.6g}" if isinstance(v, float) else ("" if v is None else v)


if __name__ == "__main__":
    root = sys.argv[1] if len(sys.argv) > 1 else "results/rockfill-sensitivity"
    if root in ("-h", "--help") or not os.path.isdir(root):
        print(__doc__ if root in ("-h", "--help") else
              f"rockfill_sensitivity_report.py: {root}: not a directory (give the OUT of make rockfill-sensitivity)",
              file=sys.stderr)
        sys.exit(0 if root in ("-h", "--help") else 2)
    main(root)
