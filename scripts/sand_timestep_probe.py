"""Per-body critical time steps of a saved sand scene (docs/sand.md, "Session 10"): what limits the stable step.

    OMP_NUM_THREADS=1 /usr/bin/python3 scripts/sand_timestep_probe.py SCENE [--mu-r 0.4] [--worst 8]

SCENE is a scene saved at the start of a sand shear (``YADE_LAB_SAND_SAVE_SHEAR_START=path bin/yade-lab run
sand-shear ...``). No step is run. For every dynamic sphere: sqrt(2 m / K_t) and sqrt(2 I / K_r), with K_t the
largest diagonal term of the translational stiffness of its loaded contacts (kn, ks) and K_r that of the rotational
one (ks R^2 plus the rolling stiffness, here Ai's type C 2.25 kn mu_r^2 R*^2 per contact), the estimate YADE's
GlobalStiffnessTimeStepper uses. Prints the smallest, quantiles, the median and the limiting bodies.
"""
import argparse
import os
import sys

sys.path.insert(0, "/usr/lib/x86_64-linux-gnu/yade-double/py")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--mu-r", type=float, default=0.4, help="rolling friction coefficient for the type-C k_r")
    ap.add_argument("--worst", type=int, default=8, help="limiting bodies listed")
    a = ap.parse_args(argv)
    if not os.path.exists(a.scene):
        ap.error(f"{a.scene}: no such scene file")
    import numpy as np
    from yade import O, Sphere
    O.load(a.scene)
    n = len(O.bodies)
    rad = np.array([b.shape.radius if isinstance(b.shape, Sphere) else 0.0 for b in O.bodies])
    kt, kr = np.zeros((n, 3)), np.zeros((n, 3))
    nc, nwall = np.zeros(n), np.zeros(n)
    for i in O.interactions:
        if not i.isReal or i.phys.normalForce.norm() == 0:
            continue
        nn = np.array(i.geom.normal) ** 2
        kn, ks = i.phys.kn, i.phys.ks
        ra, rb = rad[i.id1], rad[i.id2]
        rs = rb if ra == 0 else ra if rb == 0 else ra * rb / (ra + rb)
        k_roll = 2.25 * kn * a.mu_r ** 2 * rs ** 2
        for b, R in ((i.id1, i.geom.refR1), (i.id2, i.geom.refR2)):
            kt[b] += nn * (kn - ks) + ks
            kr[b] += np.array([nn[1] + nn[2], nn[0] + nn[2], nn[0] + nn[1]]) * ks * R * R + k_roll
            nc[b] += 1
            nwall[b] += (ra == 0 or rb == 0)
    dyn = np.array([b.id for b in O.bodies if b.dynamic and isinstance(b.shape, Sphere)])
    m = np.array([O.bodies[int(b)].state.mass for b in dyn])
    inertia = np.array([O.bodies[int(b)].state.inertia[0] for b in dyn])
    with np.errstate(divide="ignore"):
        dtt = np.sqrt(2 * m / kt[dyn].max(1))
        dtr = np.sqrt(2 * inertia / kr[dyn].max(1))
    dt = np.minimum(dtt, dtr)
    ok = np.isfinite(dt)
    print(f"{len(dyn)} spheres, r_min {rad[dyn].min():.4g} m, scene dt {O.dt:.4g} s")
    print(f"critical step: min {dt[ok].min():.4g} s, 0.1 % {np.percentile(dt[ok], 0.1):.4g}, "
          f"1 % {np.percentile(dt[ok], 1):.4g}, median {np.median(dt[ok]):.4g}")
    for j in np.argsort(np.where(ok, dt, np.inf))[:a.worst]:
        b = int(dyn[j])
        print(f"  body {b}: r {rad[b] * 1e3:.3f} mm, {nc[b]:.0f} contacts ({nwall[b]:.0f} with walls), "
              f"translation {dtt[j]:.4g} s, rotation {dtr[j]:.4g} s")


if __name__ == "__main__":
    main()
