"""The envelope-shape floor (docs/calibration.md, "Attainability") of a case, from any stored runs.

    /usr/bin/python3 scripts/calibration_attainability.py CASE DIR [DIR ...] [--out FILE.json]

Reads every completed run (``*.h5``, searched recursively) under the DIRs whose experiment is the case's first
block's, groups them into series (the same card, packing seed and test parameters except those that differ
between the case's measured conditions), and keeps the series that have every condition. Each specimen size
(``n_particles``, ``upscale``, ``box_scale``) is judged on its own: the features of the case's objective
(``objective.curve_features``), then ``attainability.attainability_of`` with the series' free parameters in
the unit box. Prints, per size, the number of series, the model's mean shape, the floor and its interval; per
distinct card, the mean relative error of each point over its packings. No YADE.
"""
import argparse
import collections
import glob
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from yade_lab.calibration import objective as obj  # noqa: E402
from yade_lab.calibration.attainability import attainability_of  # noqa: E402
from yade_lab.calibration.case import load_case  # noqa: E402
from yade_lab.calibration.optimize import Space  # noqa: E402
from yade_lab.experiments import get_experiment  # noqa: E402
from yade_lab.fileio import atomic_write_json  # noqa: E402
from yade_lab.results import read_run  # noqa: E402

SIZE_KEYS = ("n_particles", "upscale", "box_scale")


def _key(d):
    """Canonical text of a value; numbers as floats (50 and 50.0 are the same condition)."""
    if isinstance(d, (int, float)) and not isinstance(d, bool):
        d = float(d)
    elif isinstance(d, dict):
        d = {k: float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v for k, v in d.items()}
    return json.dumps(d, sort_keys=True, default=str)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case")
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    case = load_case(a.case)
    block = case.blocks[0]
    exp = get_experiment(block.experiment)
    varying = {k for c in block.conditions for k in c if len({_key(cc.get(k)) for cc in block.conditions}) > 1}
    labels = [obj.condition_label(m) for m in block.measured]
    space = Space(case.parameters)
    series = collections.defaultdict(dict)
    for d in a.dirs:
        for f in glob.glob(os.path.join(d, "**", "*.h5"), recursive=True):
            try:
                r = read_run(f)
            except Exception:   # an unreadable or unfinished file is not a series member
                continue
            if r.spec.experiment != block.experiment:
                continue
            cond = {k: r.spec.params.get(k) for k in varying}
            hit = [i for i, c in enumerate(block.conditions) if all(_key(c.get(k)) == _key(v) for k, v in cond.items())]
            if not hit:
                continue
            rest = {k: v for k, v in r.spec.params.items() if k not in varying}
            size = tuple((k, rest.get(k)) for k in SIZE_KEYS if k in rest)
            series[(size, _key(r.spec.material), r.spec.seed, _key(rest))][hit[0]] = exp.to_curve(r)
    by_size = collections.defaultdict(list)
    for (size, mat, seed, _), conds in series.items():
        if len(conds) == len(block.measured):
            by_size[size].append((json.loads(mat), seed, [conds[i] for i in range(len(block.measured))]))
    report = {"case": os.path.abspath(a.case), "dirs": [os.path.abspath(d) for d in a.dirs], "sizes": []}
    for size, rows in sorted(by_size.items(), key=lambda kv: str(kv[0])):
        evs, units, cards = [], [], collections.defaultdict(list)
        for mat, seed, curves in rows:
            feats = []
            for m, c, lab in zip(block.measured, curves, labels):
                feats += obj.curve_features(m, c, lab)
            ev = obj.Evaluation(feats)
            evs.append(ev)
            units.append(space.to_unit({n: mat[n] for n in space.names}))
            cards[tuple(round(float(mat[n]), 6) for n in space.names)].append(
                [f.relative_error for f in feats if f.name == "points"])
        groups = attainability_of(block.measured, evs, units=np.array(units))
        per_card = [{"parameters": dict(zip(space.names, k)), "packings": len(v),
                     "relative_error_mean": np.mean(v, axis=0).tolist(),
                     "relative_error_sem": (np.std(v, axis=0, ddof=1) / np.sqrt(len(v))).tolist() if len(v) > 1 else None}
                    for k, v in sorted(cards.items(), key=lambda kv: -len(kv[1]))]
        report["sizes"].append({"size": dict(size), "series": len(rows), "attainability": groups, "cards": per_card})
        print(f"size {dict(size)}: {len(rows)} series, {len(cards)} card(s)")
        for g in groups:
            lo, hi = g["floor_interval_95"]
            sens = g.get("shape_sensitivity", {})
            print(f"  points at {g['strain']:g}: measured shape {np.round(g['measured_shape'], 4).tolist()}, model "
                  f"{np.round(g['model_shape_mean'], 4).tolist()} +- {np.round(g['model_shape_sem'], 4).tolist()}; "
                  f"floor {g['floor']:.2%} (95 % {lo:.2%}-{hi:.2%}), straight line {g['straight_line_floor']:.2%}; "
                  f"shape depends on the parameters: {sens.get('depends_on_parameters')}")
        for c in per_card[:3]:
            if c["packings"] > 1:
                print(f"  card {c['parameters']}: {c['packings']} packings, mean relative error "
                      f"{np.round(np.array(c['relative_error_mean']) * 100, 1).tolist()} % +- "
                      f"{np.round(np.array(c['relative_error_sem']) * 100, 1).tolist()}")
    if a.out:
        atomic_write_json(a.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
