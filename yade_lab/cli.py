"""The lab's command line: ``yade-lab <command> ...`` (``bin/yade-lab``)."""
from __future__ import annotations

import argparse
import os
import sys

from . import executors
from .errors import LabError, LabInputError


def _cmd_run(a):
    from .lab import build_specs, parse_sets, print_summary, run_series
    specs = build_specs(a.experiment, a.material, parse_sets(a.set), quick=a.quick, seed=a.seed)
    summary = run_series(specs, a.out, jobs=a.jobs, resume=a.resume)
    print_summary(summary, a.out)
    return 0 if not summary["failed"] else 1


def _cmd_post(a):
    from .post import cli as post_cli
    res = post_cli.main(a.files, a.out)
    print(f"post-processed {len(a.files)} file(s): {os.path.join(os.path.abspath(a.out), 'post.json')}")
    return 0 if res is not None else 1


def _cmd_batch(a):
    from .batch_table import run_table
    return run_table(a.table, a.out, jobs=a.jobs, quick=a.quick, resume=a.resume)


def _cmd_bench(a):
    from .bench import main as bench_main
    return bench_main(a.out, quick=a.quick, which=a.which)


def _cmd_calibrate(a):
    from .calibration.calibrate import calibrate
    from .calibration.case import load_case
    case = load_case(a.case)
    calibrate(case, a.out, store=a.store, jobs=a.jobs, budget=a.budget)
    return 0


def _cmd_sensitivity(a):
    from .calibration.case import load_case
    from .calibration.sensitivity import sensitivity
    case = load_case(a.case, require_parameters=False)
    sensitivity(case, a.out, method=a.method, store=a.store, jobs=a.jobs)
    return 0


def _cmd_diagnose(a):
    from .diagnosis.workflow import diagnose
    res = diagnose(a.case, a.out, jobs=a.jobs, store=a.store)
    print(f"diagnosis: missing effect {res['missing_effect'] or 'null'}; gap {res['json']['gap_before']:.4g} -> "
          f"{res['json']['gap_after']:.4g}; {res['counts']['runs_simulated']} simulations, {res['wall_time_s']:.0f} s")
    print(f"report: {res['report']}")
    print(f"diagnosis.json: {os.path.join(os.path.abspath(a.out), 'diagnosis.json')}")
    return 0


RESUME_HELP = ("without a flag, a run or batch into an OUT that already holds some of its runs keeps the "
               "completed ones and continues killed ones from their last checkpoint")


def _resume_flags(parser):
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--resume", dest="resume", action="store_const", const="resume", default="auto",
                   help="continue the interrupted runs in OUT from their checkpoints; refuses an OUT that holds "
                        "none of these runs (" + RESUME_HELP + ")")
    g.add_argument("--no-resume", dest="resume", action="store_const", const="fresh",
                   help="discard the checkpoints in OUT: unfinished runs start again (completed runs are kept)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="yade-lab", description="virtual geotechnical laboratory on YADE")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="one run or the series of one experiment")
    r.add_argument("experiment")
    r.add_argument("--out", required=True)
    r.add_argument("--material", default=None, help="material card (default: the experiment's shipped card)")
    r.add_argument("--set", action="append", default=[], help="test parameters as 'name=value ...'")
    r.add_argument("--quick", action="store_true", help="small specimen (about a minute)")
    r.add_argument("--seed", type=int, default=1)
    r.add_argument("--jobs", type=int, default=None, help="parallel jobs (default: cores)")
    _resume_flags(r)
    executors.add_arguments(r)
    r.set_defaults(func=_cmd_run)
    p = sub.add_parser("post", help="post-process contract CSV files or run files")
    p.add_argument("files", nargs="+")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_post)
    b = sub.add_parser("batch", help="run a yade-batch parameter table with the lab's own parallel runner")
    b.add_argument("table")
    b.add_argument("--out", required=True)
    b.add_argument("--jobs", type=int, default=None)
    b.add_argument("--quick", action="store_true")
    _resume_flags(b)
    executors.add_arguments(b)
    b.set_defaults(func=_cmd_batch)
    be = sub.add_parser("bench", help="benchmarks: lab against a bare YADE loop")
    be.add_argument("--out", default="results/bench")
    be.add_argument("--quick", action="store_true")
    be.add_argument("--which", "--only", dest="which", default="all",
                    help="comma-separated benchmarks (clay, rockfill-shear, true-triaxial, true-triaxial-options, true-triaxial-parallel, dask) or all")
    be.set_defaults(func=_cmd_bench)
    ca = sub.add_parser("calibrate", help="calibrate a material card against measured data (docs/calibration.md)")
    ca.add_argument("case", help="case file (YAML)")
    ca.add_argument("--out", required=True)
    ca.add_argument("--store", default=None, help="directory of evaluated points (default: case 'store' or OUT/points)")
    ca.add_argument("--jobs", type=int, default=None, help="parallel jobs (default: YADE_LAB_JOBS or 1)")
    ca.add_argument("--budget", type=int, default=None, help="parameter points to evaluate (default: case 'budget')")
    executors.add_arguments(ca)
    ca.set_defaults(func=_cmd_calibrate)
    se = sub.add_parser("sensitivity", help="one-at-a-time or Morris sensitivity of features to card parameters")
    se.add_argument("case", help="case file (YAML)")
    se.add_argument("--out", required=True)
    se.add_argument("--method", choices=("oat", "morris"), default=None, help="default: case sensitivity.method or oat")
    se.add_argument("--store", default=None)
    se.add_argument("--jobs", type=int, default=None)
    executors.add_arguments(se)
    se.set_defaults(func=_cmd_sensitivity)
    dg = sub.add_parser("diagnose", help="the discrepancy workflow: name the missing effect (docs/diagnosis.md)")
    dg.add_argument("case", help="case file (YAML)")
    dg.add_argument("--out", required=True)
    dg.add_argument("--store", default=None, help="directory of simulated points (default: case 'store' or OUT/points)")
    dg.add_argument("--jobs", type=int, default=None, help="parallel jobs (default: YADE_LAB_JOBS or 1)")
    executors.add_arguments(dg)
    dg.set_defaults(func=_cmd_diagnose)
    a = ap.parse_args(argv)
    try:
        executor = executors.from_arguments(a) if hasattr(a, "executor") else None
        with executors.use(executor):
            try:
                return a.func(a)
            finally:
                if executor is not None:
                    executor.close()
    except LabInputError as exc:
        print(f"yade-lab: input error: {exc}", file=sys.stderr)
        return 2
    except LabError as exc:
        print(f"yade-lab: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
