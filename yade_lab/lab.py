"""Experiment series: card + overrides -> specs -> parallel runs -> CSV, post-processing, summary.json."""
from __future__ import annotations

import inspect
import os
import time

from .cards import load_card, parse_value
from .errors import LabInputError
from .experiments import get_experiment
from .fileio import atomic_write_json
from .results import read_run
from .runner import REPO_ROOT, run_batch
from .spec import RunSpec, validate_params


def parse_sets(items, source="SET") -> dict:
    """['name=value', ...] -> {name: value} (numbers parsed)."""
    out = {}
    for item in items or []:
        for tok in str(item).split():
            if "=" not in tok:
                raise LabInputError(source, tok, "must be name=value")
            k, v = tok.split("=", 1)
            out[k.strip()] = parse_value(v.strip())
    return out


def build_specs(experiment: str, card_path: str | None = None, sets: dict | None = None, quick: bool = False,
                seed: int = 1, series: list | None = None) -> list[RunSpec]:
    """Validated specs of one run or one series; bad input fails here, before any simulation."""
    exp = get_experiment(experiment)
    card = load_card(card_path or os.path.join(REPO_ROOT, exp.DEFAULT_CARD))
    sets = dict(sets or {})
    base = dict(exp.QUICK) if quick else {}
    base.update(sets)
    series_keys = {k for item in exp.SERIES for k in item}
    default_series = getattr(exp, "QUICK_SERIES", exp.SERIES) if quick else exp.SERIES
    runs = series if series is not None else ([{}] if series_keys & set(sets) else default_series)
    specs = []
    for item in runs:
        given = dict(base)
        given.update({k: v for k, v in item.items() if k not in sets})
        params = validate_params(exp.PARAMS, given, source="SET" if sets else "<series>")
        specs.append(RunSpec(experiment=experiment, material=card.to_dict(), params=params, seed=int(seed)))
    return specs


def run_series(specs: list[RunSpec], out: str, jobs: int | None = None, log=print, resume: str = "auto",
               executor=None) -> dict:
    """Run specs in parallel, post-process their CSVs, write <out>/summary.json; returns the summary.
    ``resume``: 'auto' | 'resume' | 'fresh' (``runner.apply_resume_mode``)."""
    from .post import cli as post_cli
    t0 = time.perf_counter()
    exp = get_experiment(specs[0].experiment)
    records = run_batch(specs, out, jobs=jobs, log=log, resume=resume, executor=executor)
    runs, csvs = [], []
    for rec in records:
        if rec["status"] != "completed":
            continue
        res = read_run(rec["path"])
        csv = os.path.join(out, f"{exp.label(res.spec.params)}.csv")
        csvs.append(csv)
        runs.append({"label": exp.label(res.spec.params), "run_id": res.run_id, "file": os.path.basename(rec["path"]),
                     "csv": os.path.basename(csv), "summary": res.summary, "checks": res.checks,
                     "wall_time_s": res.provenance.get("wall_time_s"),
                     "particles": res.provenance.get("particles")})
    post = post_cli.main(csvs, os.path.join(out, "post")) if csvs else {}
    series = {}
    if post:  # an experiment's series_summary may also draw its own plots into post/
        wants_out = "out" in inspect.signature(exp.series_summary).parameters
        series = exp.series_summary(post, out=os.path.join(out, "post")) if wants_out else exp.series_summary(post)
    summary = {"experiment": exp.NAME, "runs": runs, "series": series,
               "failed": [r for r in records if r["status"] != "completed"],
               "all_checks_ok": all(r["summary"].get("checks_ok") for r in runs) and bool(runs),
               "wall_time_s": time.perf_counter() - t0, "post": "post/post.json" if post else None}
    atomic_write_json(os.path.join(out, "summary.json"), summary)
    return summary


def print_summary(summary: dict, out: str, log=print):
    log(f"\n{summary['experiment']}: {len(summary['runs'])} run(s) completed, {len(summary['failed'])} failed, "
        f"{summary['wall_time_s']:.1f} s")
    for r in summary["runs"]:
        bad = [k for k, c in r["checks"].items() if c.get("ok", True) is False]
        log(f"  {r['label']}: " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                            for k, v in r["summary"].items() if k != "label")
            + (f"  CHECKS FAILED: {', '.join(bad)}" if bad else "  checks ok"))
    for row in summary.get("series", {}).get("table", []):
        log("  " + ", ".join(f"{k}={v}" for k, v in row.items()))
    for f in summary["failed"]:
        log(f"  FAILED {f['label']}: {f.get('cause')}")
    log(f"results: {os.path.abspath(out)} (summary.json, *.h5, *.csv, post/*.png)")
