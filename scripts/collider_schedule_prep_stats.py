"""The true-triaxial preparation with YADE's own collider trigger against the lab's ColliderSchedule, seed by seed
on the quick cell (600 spheres): frictionless void ratio and coordination, and both at p after the hydrostatic
loading, with Welch's test on each (docs/true-triaxial.md, "The collider in the deforming cell").

    OMP_NUM_THREADS=1 PYTHONPATH=. cpuslot /usr/bin/python3 scripts/collider_schedule_prep_stats.py FIRST_SEED LAST_SEED
"""
import sys
import tempfile

import numpy as np
from scipy import stats

from yade_lab.bench import _tt_spec
from yade_lab.cards import validate_card
from yade_lab.engine import truetriax as tt

KEYS = ("e_frictionless", "Z_frictionless", "e_at_p", "Z_at_p")


def main(first, last):
    spec = _tt_spec(True)
    card, params = validate_card(spec.material), spec.params
    schedule = tt.schedule_collider
    rows = {"yade": [], "lab": []}
    for seed in range(first, last + 1):
        for mode in rows:
            tt.schedule_collider = schedule if mode == "lab" else (lambda O: False)
            try:
                _, info = tt._prepared(card, params, seed, tempfile.mkdtemp())
            finally:
                tt.schedule_collider = schedule
            h = info["hydrostatic"]
            rows[mode].append([info["void_ratio_frictionless"], info["coordination_frictionless"], h["void_ratio"],
                               h["coordination"]])
            print(mode, seed, " ".join(f"{k} {v:.4f}" for k, v in zip(KEYS, rows[mode][-1])), flush=True)
    a, b = np.array(rows["yade"]), np.array(rows["lab"])
    for i, k in enumerate(KEYS):
        print(f"{k}: YADE's trigger {a[:, i].mean():.4f} +- {a[:, i].std(ddof=1):.4f}, schedule {b[:, i].mean():.4f} +- "
              f"{b[:, i].std(ddof=1):.4f}, Welch p {stats.ttest_ind(a[:, i], b[:, i], equal_var=False).pvalue:.2f}")


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]))
