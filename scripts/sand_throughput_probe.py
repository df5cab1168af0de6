"""What a sand shear costs at a size too large to run here (docs/sand.md, "Session 13"): measured steps, not a test.

    OMP_NUM_THREADS=2 /usr/bin/python3 scripts/sand_throughput_probe.py [--source-upscale 2] [--tiles 2]
        [--seed 2] [--confine-steps 7000] [--warmup 200] [--shear-steps 500] [--set key=value ...] [--out FILE]

The specimen at upscale = source-upscale / tiles (default 1: the unscaled one, 66,520 spheres) is the cached
(or generated) specimen at source-upscale, every position and radius divided by ``tiles`` and copied tiles^3
times (``gradation.tile_packing``): the target size's grain size distribution in the paper's box without its
hours of generation, with a repeated fabric, so it is good for the cost per step and not for a result. On it,
``engine.sandshear.throughput_probe`` runs the lab's confinement (the plate's free travel to the surface, then
the PID servo towards the test's normal stress for ``--confine-steps`` steps), then the lab's shear scene for
``--warmup`` + ``--shear-steps`` steps, and reports the wall time per step, particle-steps/s, contacts and the
time step. Printed beside it, labelled as an EXTRAPOLATION: the shear stage's steps over the test's travel
(8 mm) at the probe's last time step, and their wall time at the probe's measured cost per step.
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--source-upscale", type=float, default=2.0)
    ap.add_argument("--tiles", type=int, default=2)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--confine-steps", type=int, default=7000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--shear-steps", type=int, default=500)
    ap.add_argument("--material", default=None, help="material card (default: the experiment's, specimen C)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="test parameter")
    ap.add_argument("--out", default=None, help="JSON file for the result")
    a = ap.parse_args(argv)
    if a.tiles < 1:
        ap.error(f"--tiles must be >= 1, got {a.tiles}")
    from yade_lab.cards import load_card
    from yade_lab.experiments import sand_shear as exp
    from yade_lab.gradation import tile_packing
    from yade_lab.lab import REPO_ROOT, parse_sets
    from yade_lab.spec import validate_params
    given = parse_sets(a.set, source="--set")
    card_path = a.material or os.path.join(REPO_ROOT, exp.DEFAULT_CARD)
    card = load_card(card_path)
    source = validate_params(exp.PARAMS, dict(given, upscale=a.source_upscale), source="--set")
    target = validate_params(exp.PARAMS, dict(given, upscale=a.source_upscale / a.tiles), source="--set")
    exp.validate(card, target)
    from yade_lab.engine.sandshear import box_geometry, prepare, throughput_probe
    cache = os.environ.get("YADE_LAB_CACHE")
    centres, radii, prep = prepare(card, source, a.seed, cache, log=print)
    geo = box_geometry(source)
    c, r = tile_packing(centres, radii, geo["length"], geo["width"], a.tiles)
    print(f"source: x{a.source_upscale:g}, seed {a.seed}, {len(radii)} spheres (cached: {prep.get('cached')}); "
          f"probe: x{target['upscale']:g}, {len(r)} spheres, {os.environ.get('OMP_NUM_THREADS')} threads", flush=True)
    out = throughput_probe(card, target, c, r, a.confine_steps, a.shear_steps, a.warmup)
    u = target["shear_displacement_mm"] * 1e-3
    steps = u / (out["shear_velocity_m_per_s"] * out["shear"]["dt_s"])
    out["extrapolation"] = {"label": "EXTRAPOLATION from the probe's last time step and cost per step",
                            "shear_displacement_mm": target["shear_displacement_mm"], "shear_steps": steps,
                            "shear_wall_time_s": steps * out["shear"]["wall_per_step_s"]}
    out.update(source_upscale=a.source_upscale, tiles=a.tiles, seed=a.seed, material=card_path, set=given)
    for k in ("confine", "shear"):
        s = out[k]
        extra = f" after {s['approach_steps']} steps of free travel" if k == "confine" else ""
        print(f"{k}: {s['steps']} steps{extra}, {s['wall_per_step_s'] * 1e3:.1f} ms/step, "
              f"{s['particle_steps_per_s'] / 1e6:.3f} M particle-steps/s, {s['contacts']} contacts, "
              f"dt {s['dt_s']:.3g} s, sigma_n {s['normal_stress_kpa']:.1f} kPa")
    e = out["extrapolation"]
    print(f"EXTRAPOLATION: the {e['shear_displacement_mm']:g} mm shear needs {e['shear_steps']:.0f} steps at dt "
          f"{out['shear']['dt_s']:.3g} s, {e['shear_wall_time_s'] / 3600:.2f} h at the probe's cost per step")
    if a.out:
        from yade_lab.fileio import atomic_write_json
        atomic_write_json(a.out, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
