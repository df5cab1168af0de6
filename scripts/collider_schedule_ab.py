"""The true-triaxial shear with YADE's own collider trigger against the lab's ColliderSchedule, each from the same
cached specimen (docs/true-triaxial.md, "The collider in the deforming cell"): wall time, collider runs, the stress
difference, and the overlapping pairs that are not interactions (cKDTree over the periodic cell).

    OMP_NUM_THREADS=1 PYTHONPATH=. cpuslot /usr/bin/python3 scripts/collider_schedule_ab.py CACHE [STEPS] [ORDER] [quick]

CACHE: a true-triaxial specimen cache (the bench's, ``<out>/.cache-true-triaxial``; built if empty). ORDER: ``d``
YADE's trigger, ``s`` the schedule (default ds). ``quick``: the 600-sphere cell instead of 8,927 spheres.
"""
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

from yade_lab.bench import _tt_spec
from yade_lab.cards import validate_card
from yade_lab.engine import load_yade
from yade_lab.engine import truetriax as tt
from yade_lab.engine.common import ColliderSchedule, mat3_to_np, shear_rate_for_inertial_number


def not_yet_interactions(O):
    """(overlapping pairs, of them without a real interaction, deepest of those (m), real interactions)."""
    size = np.array(O.cell.size)
    pos = np.array([b.state.pos for b in O.bodies]) % size
    r = np.array([b.shape.radius for b in O.bodies])
    real = {(min(i.id1, i.id2), max(i.id1, i.id2)) for i in O.interactions if i.isReal}
    over, missed, depth = 0, 0, 0.0
    for a, b in cKDTree(pos, boxsize=size).query_pairs(2 * r.max()):
        d = pos[a] - pos[b]
        d -= size * np.round(d / size)
        dep = r[a] + r[b] - np.linalg.norm(d)
        if dep > 0:
            over += 1
            if (min(a, b), max(a, b)) not in real:
                missed, depth = missed + 1, max(depth, dep)
    return over, missed, depth, len(real)


def main(cache, n=500, order="ds", size="full"):
    spec = _tt_spec(size == "quick")
    card, params, seed = validate_card(spec.material), spec.params, spec.seed
    Y = load_yade()
    O = Y.O
    p0 = params["mean_stress_kpa"] * 1e3
    stresses = []
    for mode in order:
        _, prep = tt._prepared(card, params, seed, cache)
        [e for e in O.engines if isinstance(e, Y.NewtonIntegrator)][0].damping = card["damping"]
        rate = shear_rate_for_inertial_number(params["inertial_number"], prep["d_mean_m"], prep["density"], p0)
        tt.start_shear(params, rate, p0, params["b"], card["stiffness"], 0.5 * prep["d_mean_m"], prep["density"],
                       collider_schedule=mode == "s")
        col = [e for e in O.engines if isinstance(e, Y.InsertionSortCollider)][0]
        runs0 = col.numAction
        t0 = time.perf_counter()
        for _ in range(n // 25):
            O.run(25, True)
        wall = time.perf_counter() - t0
        stresses.append(mat3_to_np(Y.utils.getStress()))
        over, missed, depth, real = not_yet_interactions(O)
        print(f"{mode}: {wall:.2f} s, collider runs {col.numAction - runs0} in {n} steps, sweep {col.verletDist:.2e} m;"
              f" overlapping {over}, not yet interactions {missed} (deepest {depth:.2e} m), real {real}")
        ColliderSchedule.remove()
    print("largest stress difference / largest stress:", np.abs(stresses[0] - stresses[-1]).max() / np.abs(stresses[0]).max())


if __name__ == "__main__":
    a = sys.argv[1:]
    main(a[0], int(a[1]) if len(a) > 1 else 500, a[2] if len(a) > 2 else "ds", a[3] if len(a) > 3 else "full")
