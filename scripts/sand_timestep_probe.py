"""Per-body critical time steps of a saved sand scene (docs/sand.md, "Session 10"): what limits the stable step.

    OMP_NUM_THREADS=1 /usr/bin/python3 scripts/sand_timestep_probe.py SCENE [--mu-r 0.4] [--worst 8]

SCENE is a scene saved at the start of a sand shear (``YADE_LAB_SAND_SAVE_SHEAR_START=path bin/yade-lab run
sand-shear ...``). No step is run. For every dynamic sphere: sqrt(2 m / K_t) and sqrt(2 I / K_r), with K_t the
largest diagonal term of the translational stiffness of its loaded contacts (kn, ks) and K_r that of the rotational
one (ks R^2 plus the rolling stiffness, here Ai's type C 2.25 kn mu_r^2 R*^2 per contact), the estimate YADE's
GlobalStiffnessTimeStepper uses (``engine.sandshear.per_body_critical_steps``). Prints the smallest, quantiles, the median and the limiting bodies.
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--mu-r", type=float, default=0.4, help="rolling friction coefficient for the type-C k_r")
    ap.add_argument("--worst", type=int, default=8, help="limiting bodies listed")
    a = ap.parse_args(argv)
    if not os.path.exists(a.scene):
        ap.error(f"{a.scene}: no such scene file")
    import numpy as np
    from yade_lab.engine import load_yade
    from yade_lab.engine.sandshear import per_body_critical_steps
    O = load_yade().O
    O.load(a.scene)
    c = per_body_critical_steps(mu_r=a.mu_r)
    dyn, rad, dtt, dtr = c["ids"], c["radius"], c["translation"], c["rotation"]
    dt = np.minimum(dtt, dtr)
    ok = np.isfinite(dt)
    print(f"{len(dyn)} spheres, r_min {rad.min():.4g} m, scene dt {O.dt:.4g} s")
    print(f"critical step: min {dt[ok].min():.4g} s, 0.1 % {np.percentile(dt[ok], 0.1):.4g}, "
          f"1 % {np.percentile(dt[ok], 1):.4g}, median {np.median(dt[ok]):.4g}")
    for j in np.argsort(np.where(ok, dt, np.inf))[:a.worst]:
        print(f"  body {dyn[j]}: r {rad[j] * 1e3:.3f} mm, {c['contacts'][j]:.0f} contacts "
              f"({c['wall_contacts'][j]:.0f} with walls), "
              f"translation {dtt[j]:.4g} s, rotation {dtr[j]:.4g} s")


if __name__ == "__main__":
    main()
