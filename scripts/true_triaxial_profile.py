"""Lab shear loop against the bare YADE loop on the same cached full-size specimen, interleaved in one process
(docs/true-triaxial.md, "Current code"): the first N shear steps of the lab's servo loop, then the bare loop
replaying that deformation (mean rates per 25-step chunk, no PyRunner), REPEATS times; per-engine times from
O.timingEnabled. Interleaving keeps both loops under the same load of the shared machine.

    OMP_NUM_THREADS=1 PYTHONPATH=. cpuslot /usr/bin/python3 scripts/true_triaxial_profile.py CACHE [N] [REPEATS]

CACHE: the bench's specimen cache (results/bench/.cache-true-triaxial after `bin/yade-lab bench --only
true-triaxial`, or the --out of that command + /.cache-true-triaxial).
"""
import sys
import time

import numpy as np

from yade_lab.bench import _tt_spec
from yade_lab.cards import validate_card
from yade_lab.engine import load_yade
from yade_lab.engine import truetriax as tt
from yade_lab.engine.common import shear_rate_for_inertial_number

CHUNK = 25


def main(cache, n_steps=1000, repeats=2):
    spec = _tt_spec(False)
    card, params, seed = validate_card(spec.material), spec.params, spec.seed
    Y = load_yade()
    O = Y.O
    p0 = params["mean_stress_kpa"] * 1e3

    def setup():
        _, prep = tt._prepared(card, params, seed, cache)
        [e for e in O.engines if isinstance(e, Y.NewtonIntegrator)][0].damping = card["damping"]
        return prep, shear_rate_for_inertial_number(params["inertial_number"], prep["d_mean_m"], prep["density"], p0)

    def timed(label, loop):
        O.timingEnabled = True
        for e in O.engines:
            e.execTime = 0
        n = len(tt._particles(O))
        t0 = time.perf_counter()
        loop()
        wall = time.perf_counter() - t0
        O.timingEnabled = False
        rate = n * n_steps / wall
        print(f"{label}: {wall:.2f} s, {rate:.0f} particle-steps/s, contacts {O.interactions.countReal()}")
        for e in O.engines:
            print(f"    {e.__class__.__name__ + ':' + (e.label or ''):34s} {e.execTime / 1e9:8.3f} s")
        return rate

    for _ in range(repeats):
        prep, rate = setup()
        tt.start_shear(params, rate, p0, params["b"], card["stiffness"], 0.5 * prep["d_mean_m"], prep["density"])
        dims = []

        def lab():
            for _ in range(n_steps // CHUNK):
                dims.append(tt._dims(O))
                O.run(CHUNK, True)
            dims.append(tt._dims(O))
        lab_rate = timed("lab", lab)
        sched = [list(np.log(dims[k] / dims[k + 1]) / (CHUNK * O.dt)) for k in range(len(dims) - 1)]
        setup()
        O.engines = [e for e in O.engines if e.label != "cellservo"]

        def bare():
            for r1, r2, r3 in sched:
                O.cell.velGrad = Y.Matrix3(-r1, 0, 0, 0, -r2, 0, 0, 0, -r3)
                O.run(CHUNK, True)
        bare_rate = timed("bare (replay)", bare)
        print(f"lab / bare = {lab_rate / bare_rate:.3f}")


if __name__ == "__main__":
    main(sys.argv[1], *(int(a) for a in sys.argv[2:4]))
