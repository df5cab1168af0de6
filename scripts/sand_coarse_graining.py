"""Coarse-graining study of the sand direct shear (seed 001, section 5, Table 4, Figs. 13-14).

    PYTHONPATH=. /usr/bin/python3 scripts/sand_coarse_graining.py --out results/sand-coarse-graining \
        [--scales 4 2] [--seeds 1 2 3 4 5] [--pressures 40 80 160] [--inertial-number 2.5e-3] [--jobs N]

Parallel-gradation upscaling of the same card by each factor in ``--scales`` (every diameter x s, same box),
``--seeds`` repeats per scale and pressure (a new specimen per seed; the series of the scales and seeds run side by
side, one job each, ``--jobs`` at a time). Writes ``coarse_graining.json``:

- per scale: D_specimen / D_max (specimen height 24 mm and box length 60 mm over the largest diameter), the
  mean and spread (standard deviation over the seeds) of peak and residual shear stress and of the final
  vertical displacement, and the mean +- spread curves (``curves_<p>kpa.png``);
- the cost table (Table 4): particles, contacts at the end of shear, wall time of the runs (one thread),
  relative to the unscaled test. Scales that were run are measured; the unscaled test (never run here) is
  EXTRAPOLATED from the finest scale run: particles from the sieve table (exact), steps x s (the time step
  follows the smallest radius; box, gravity and shear velocity do not change with s), the same particle-steps
  per second as the shear stage of the finest scale run and the same contacts per particle.
"""
import argparse
import glob
import json
import math
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from yade_lab.cards import load_card  # noqa: E402
from yade_lab.experiments import sand_shear as exp  # noqa: E402
from yade_lab.gradation import diameters_for_volume, size_classes  # noqa: E402
from yade_lab.lab import build_specs, run_series  # noqa: E402
from yade_lab.measured import read_curve  # noqa: E402
from yade_lab.post.plots import Figure, _save  # noqa: E402
from yade_lab.results import read_run  # noqa: E402
from yade_lab.spec import validate_params  # noqa: E402


def particles_at(card, params, scale):
    p = dict(params, upscale=scale)
    from yade_lab.engine.sandshear import box_geometry
    g = box_geometry(p)
    vs = g["area"] * g["height"] / (1 + p["fill_void_ratio"])
    cls = size_classes(card["sieve_table"], card["max_diameter"], card["fines_diameter"], scale=scale)
    d = diameters_for_volume(cls, vs)
    return len(d), float(d.max()), float(d.min())


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="results/sand-coarse-graining")
    ap.add_argument("--material", default=os.path.join(os.path.dirname(HERE), exp.DEFAULT_CARD))
    ap.add_argument("--scales", type=float, nargs="+", default=[4.0, 2.0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--pressures", type=float, nargs="+", default=[40.0, 80.0, 160.0])
    ap.add_argument("--inertial-number", type=float, default=None)
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--threads-per-job", type=int, default=1,
                    help="OpenMP threads of each test (default 1; the series then run --jobs / threads at a time)")
    ap.add_argument("--report-only", action="store_true", help="only collect the runs already in --out")
    a = ap.parse_args(argv)
    card = load_card(a.material)
    runs = {}
    series = []  # (scale, seed, directory, specs): one series per scale and seed (one specimen, its pressures)
    for s in a.scales:
        for seed in a.seeds:
            d = os.path.join(a.out, f"x{s:g}", f"seed{seed}")
            sets = {"upscale": s}
            if a.inertial_number:
                sets["inertial_number"] = a.inertial_number
            base = build_specs("sand-shear", a.material, sets, seed=seed)
            specs = [sp for sp in base if sp.params["normal_stress_kpa"] in a.pressures]
            specs = [type(sp)(experiment=sp.experiment, material=sp.material, params=sp.params, seed=seed)
                     for sp in specs]
            series.append((s, seed, d, specs))
    if not a.report_only:
        # the series run side by side, one job each (a series' tests share its specimen, prepared once), at
        # most --jobs at a time (default: the cores)
        from concurrent.futures import ThreadPoolExecutor
        from yade_lab.executors import LocalExecutor
        if a.threads_per_job < 1:
            ap.error("--threads-per-job must be >= 1")
        jobs = max(1, a.jobs or (os.cpu_count() or 1) // a.threads_per_job)
        per_series = max(1, jobs // len(series))  # fewer series than jobs: their pressures in parallel
        with ThreadPoolExecutor(max_workers=max(1, jobs // per_series)) as pool:
            futures = [pool.submit(run_series, specs, d, log=print,
                                   executor=LocalExecutor(jobs=per_series, threads_per_job=a.threads_per_job))
                       for _, _, d, specs in series]
            for f in futures:
                f.result()
    for s, seed, d, _ in series:
        for h5 in glob.glob(os.path.join(d, "*.h5")):
            try:
                r = read_run(h5)
            except Exception:
                continue
            runs.setdefault(s, []).append(r)
    params = validate_params(exp.PARAMS, {})
    out = {"material": a.material, "scales": {}, "cost_table": {}, "paper_table4": exp.PAPER["table4"]}
    grid = np.linspace(0.0, params["shear_displacement_mm"], 81)
    for s, rs in sorted(runs.items()):
        n, dmax, dmin = particles_at(card, params, s)
        entry = {"particles": n, "d_max_mm": dmax * 1e3, "specimen_height_over_d_max": 24e-3 / dmax,
                 "box_length_over_d_max": 60e-3 / dmax, "pressures": {}}
        for p in sorted({r.spec.params["normal_stress_kpa"] for r in rs}):
            sel = [r for r in rs if r.spec.params["normal_stress_kpa"] == p]
            tau = np.array([np.interp(grid, r.series["shear_displacement"] * 1e3, r.series["shear_stress"] / 1e3)
                            for r in sel])
            dz = np.array([np.interp(grid, r.series["shear_displacement"] * 1e3, r.series["normal_displacement"] * 1e3)
                           for r in sel])
            peak = np.array([r.summary["peak_shear_stress_kpa"] for r in sel])
            res = np.array([r.summary["residual_shear_stress_kpa"] for r in sel])
            e0 = np.array([r.summary["void_ratio_at_shear_start"] for r in sel])
            entry["pressures"][f"{p:g}"] = {
                "seeds": [r.spec.seed for r in sel], "peak_mean_kpa": float(peak.mean()),
                "peak_std_kpa": float(peak.std(ddof=1)) if len(sel) > 1 else None,
                "residual_mean_kpa": float(res.mean()),
                "residual_std_kpa": float(res.std(ddof=1)) if len(sel) > 1 else None,
                "vertical_displacement_end_mean_mm": float(dz[:, -1].mean()),
                "vertical_displacement_end_std_mm": float(dz[:, -1].std(ddof=1)) if len(sel) > 1 else None,
                "curve_spread_kpa": float(tau.std(axis=0, ddof=1).mean()) if len(sel) > 1 else None,
                "void_ratio_at_shear_start_mean": float(e0.mean()),
                "checks_ok": [bool(r.summary.get("checks_ok")) for r in sel]}
            entry.setdefault("_curves", {})[p] = (tau, dz)
        # per test including its specimen's generation (paid once per specimen, reused from the cache by the
        # other pressures of a series: its recorded wall time is added back)
        walls = [r.provenance.get("wall_time_s") + (r.provenance["preparation"].get("wall_time_s", 0.0)
                                                      if r.provenance["preparation"].get("cached") else 0.0)
                 for r in rs]
        steps = [sum(r.provenance["stage_steps"].values()) for r in rs]
        entry["cost"] = {"runs": len(rs), "particles": int(np.mean([r.provenance["particles"] for r in rs])),
                         "contacts_end": float(np.mean([r.provenance["contacts_end"] for r in rs])),
                         "wall_time_per_test_s": float(np.mean(walls)), "steps_per_test": float(np.mean(steps)),
                         "particle_steps_per_s": float(np.mean([r.provenance["shear_particle_steps_per_s"]
                                                                for r in rs])),
                         "dt_s": float(np.mean([r.provenance["dt_s"] for r in rs])), "measured": True}
        out["scales"][f"{s:g}"] = entry
    if out["scales"]:
        finest = min(float(k) for k in out["scales"])
        c = out["scales"][f"{finest:g}"]["cost"]
        n1, _, _ = particles_at(card, params, 1.0)
        steps1 = c["steps_per_test"] * finest
        t1 = n1 * steps1 / c["particle_steps_per_s"]
        table = {"unscaled (EXTRAPOLATED)": {"particles": n1, "contacts_end": c["contacts_end"] * n1 / c["particles"],
                                             "wall_time_per_test_s": t1, "steps_per_test": steps1,
                                             "measured": False,
                                             "extrapolated_from": f"x{finest:g}: particles from the sieve table, "
                                                                  f"steps x {finest:g}, same particle-steps/s "
                                                                  f"({c['particle_steps_per_s']:.3g}) and contacts "
                                                                  "per particle"}}
        for k, e in out["scales"].items():
            table[f"x{k} (measured)"] = dict(e["cost"])
        ref = table["unscaled (EXTRAPOLATED)"]
        for row in table.values():
            for q in ("particles", "contacts_end", "wall_time_per_test_s"):
                row[f"{q}_pct_of_unscaled"] = 100.0 * row[q] / ref[q]
        out["cost_table"] = table
    # curves: mean +- spread per scale
    for p in a.pressures:
        fig = Figure(figsize=(10, 4))
        a1, a2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
        any_curve = False
        for k, e in out["scales"].items():
            cur = e.get("_curves", {}).get(p)
            if cur is None:
                continue
            any_curve = True
            for ax, arr in ((a1, cur[0]), (a2, cur[1])):
                m = arr.mean(axis=0)
                ax.plot(grid, m, label=f"x{k} mean of {len(arr)}")
                if len(arr) > 1:
                    sd = arr.std(axis=0, ddof=1)
                    ax.fill_between(grid, m - sd, m + sd, alpha=0.25)
        if any_curve:
            a1.axhline(8 + p * math.tan(math.radians(35)), ls="--", c="k", lw=0.8, label="lab c'=8 kPa, phi'=35 deg")
            a1.set_xlabel("horizontal displacement (mm)"), a1.set_ylabel("shear stress T/A (kPa)")
            a2.set_xlabel("horizontal displacement (mm)"), a2.set_ylabel("vertical displacement (mm)")
            a1.legend(fontsize=7)
            a1.set_title(f"{p:g} kPa")
            _save(fig, os.path.join(a.out, f"curves_{p:g}kpa.png"))
    for e in out["scales"].values():
        e.pop("_curves", None)
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "coarse_graining.json"), "w") as fh:
        json.dump(out, fh, indent=1)
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
