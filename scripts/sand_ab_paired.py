"""Paired A/B of sand runs on the same packings (docs/sand.md, "Session 10"): mean +- standard error of the relative
differences of peak and residual shear stress and of the final vertical displacement.

    /usr/bin/python3 scripts/sand_ab_paired.py ROOT A B [--seeds 1 2 3 4 5] [--pressures 160 40]

ROOT/<variant>-s<seed>-p<kPa>/ holds one run's output (``bin/yade-lab run sand-shear --quick --seed <seed> --set
"normal_stress_kpa=<kPa> ..." --out ROOT/<variant>-s<seed>-p<kPa>``); A and B are two variant names. Pairs with
either run missing are skipped. No YADE.
"""
import argparse
import glob
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from yade_lab.results import read_run  # noqa: E402


def _run(root, variant, seed, p):
    files = glob.glob(os.path.join(root, f"{variant}-s{seed}-p{p:g}", "*.h5"))
    return read_run(files[0]) if files else None


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("root")
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--pressures", type=float, nargs="+", default=[160.0, 40.0])
    a = ap.parse_args(argv)
    for p in a.pressures:
        pairs = [(_run(a.root, a.a, s, p), _run(a.root, a.b, s, p)) for s in a.seeds]
        pairs = [(x, y) for x, y in pairs if x and y]
        if not pairs:
            print(f"{p:g} kPa: no pairs")
            continue
        rel = {k: np.array([x.summary[k] / y.summary[k] - 1.0 for x, y in pairs])
               for k in ("peak_shear_stress_kpa", "residual_shear_stress_kpa")}
        dz = np.array([x.summary["normal_displacement_end_mm"] - y.summary["normal_displacement_end_mm"]
                       for x, y in pairs])

        def se(v):
            return v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else float("nan")
        print(f"{p:g} kPa, {a.a} - {a.b}, {len(pairs)} pairs: "
              f"peak {rel['peak_shear_stress_kpa'].mean() * 100:+.1f} +- {se(rel['peak_shear_stress_kpa']) * 100:.1f} %, "
              f"residual {rel['residual_shear_stress_kpa'].mean() * 100:+.1f} +- "
              f"{se(rel['residual_shear_stress_kpa']) * 100:.1f} %, dz at the end {dz.mean():+.2f} +- {se(dz):.2f} mm; "
              f"all checks ok {all(x.summary['checks_ok'] and y.summary['checks_ok'] for x, y in pairs)}")


if __name__ == "__main__":
    main()
