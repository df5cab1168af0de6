#!/usr/bin/python3
"""Raw gap and gap beyond noise of parameter sets against a diagnosis case's data (docs/diagnosis.md).

    scripts/diagnosis_gaps.py CASE --store DIR --point NAME:key=value,key=value:seed,seed [--point ...]

The first point is the ruler (its seed-to-seed noise sets every threshold). Example, the rolling proof's
floor: the friction-only calibrated card, then the hidden card itself:

    scripts/diagnosis_gaps.py case.yaml --store points --point before:friction=1:1,2,3 \\
        --point truth:friction=1,rolling_resistance=0.3:1,2,3
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from yade_lab.diagnosis.workflow import gaps_at_points  # noqa: E402
from yade_lab.errors import LabInputError  # noqa: E402


def _point(text):
    try:
        name, kv, seeds = text.split(":")
        params = {k: float(v) for k, v in (item.split("=") for item in kv.split(",") if item)}
        return {"name": name, "params": params, "seeds": [int(s) for s in seeds.split(",")]}
    except ValueError:
        raise argparse.ArgumentTypeError(f"--point {text!r}: expected NAME:key=value,...:seed,seed")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case")
    ap.add_argument("--store", required=True)
    ap.add_argument("--point", type=_point, action="append", required=True)
    ap.add_argument("--jobs", type=int, default=None)
    a = ap.parse_args(argv)
    try:
        rows = gaps_at_points(a.case, a.point, store=a.store, jobs=a.jobs, log=lambda *x: None)
    except LabInputError as exc:
        print(exc, file=sys.stderr)
        return 2
    for r in rows:
        print(f"{r['name']:>12}: raw gap {r['raw_gap']:.4f}, gap beyond noise {r['gap_beyond_noise']:.4f}  "
              + json.dumps({k: round(v, 3) for k, v in r["gap_beyond_noise_regions"].items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
