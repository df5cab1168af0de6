"""Worker process of a batch: ``python -m yade_lab.worker SPEC.json OUT_DIR [--cache DIR] [--prepare-only]``."""
from __future__ import annotations

import argparse
import json
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="yade_lab.worker")
    ap.add_argument("spec")
    ap.add_argument("out")
    ap.add_argument("--cache", default=None)
    ap.add_argument("--prepare-only", action="store_true")
    a = ap.parse_args(argv)
    from .executors import die_with_parent_if_asked
    die_with_parent_if_asked()  # a job started by an executor dies with it (no orphaned YADE runs)
    from .errors import LabError
    from .spec import RunSpec
    with open(a.spec) as fh:
        spec = RunSpec.from_dict(json.load(fh))
    try:
        if a.prepare_only:
            from .cards import validate_card
            from .experiments import get_experiment
            exp = get_experiment(spec.experiment)
            info = exp.prepare(validate_card(spec.material), spec.params, spec.seed, cache_dir=a.cache, log=print)
            print(json.dumps({"prepared": True, "cached": info.get("cached"), "steps": info.get("steps")}))
            return 0
        from .runner import run_spec
        res = run_spec(spec, a.out, cache_dir=a.cache, log=print)
        print(json.dumps({"completed": res.run_id, "summary": res.summary}, default=str))
        return 0
    except LabError as exc:
        print(f"FAILED: {exc}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
