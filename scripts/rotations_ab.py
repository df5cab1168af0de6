"""ScGeom6D's precomputed total rotations on and off on one saved scene: per-step cost and bitwise equality
(docs/material-cards.md, "Contact geometry without total rotations").

    OMP_NUM_THREADS=1 PYTHONPATH=. cpuslot /usr/bin/python3 scripts/rotations_ab.py SCENE [STEPS] [ORDER]

SCENE: a saved scene of the lab, e.g. a rockfill compressed stage from its cache
(``<cache>/rockfill-compressed-*.yade``). ORDER: the modes in turn, ``u`` rotations on, ``x`` off (default uxxu).
"""
import sys
import time

import numpy as np

from yade_lab.engine import load_yade


def main(path, n=300, order="uxxu"):
    Y = load_yade()
    O = Y.O
    res = {}
    for mode in order:
        O.reset()
        O.load(path)
        il = [e for e in O.engines if isinstance(e, Y.InteractionLoop)][0]
        for f in il.geomDispatcher.functors:
            if isinstance(f, Y.Ig2_Sphere_Sphere_ScGeom6D):
                f.updateRotations = mode == "u"
        O.timingEnabled = True
        for e in O.engines:
            e.execTime = 0
        t0 = time.perf_counter()
        for _ in range(n):
            O.step()
        wall = time.perf_counter() - t0
        state = np.array([list(b.state.pos) + list(b.state.angVel) for b in O.bodies])
        res.setdefault(mode, state)
        print(f"{mode}: {wall:.2f} s, {len(O.bodies) * n / wall:.0f} particle-steps/s, InteractionLoop "
              f"{il.execTime / 1e9:.2f} s, {O.interactions.countReal()} contacts")
    if len(res) == 2:
        a, b = res.values()
        print("max |difference| of positions and angular velocities:", np.abs(a - b).max(),
              "bitwise equal:", np.array_equal(a, b))


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) if i == 0 else a for i, a in enumerate(sys.argv[2:4])))
