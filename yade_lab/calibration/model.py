"""The lab as a model for calibration: ``simulate(params) -> one simulated Curve per measured condition``.

``LabModel(case)`` turns a parameter point (card key -> value) into run specs, one per measured
condition of every experiment of the case: the case's card with the point's values
(``MaterialCard.with_values``) and the condition's test parameters (the experiment module's
``params_for_condition`` of the measured CSV's metadata, over the case's ``quick`` and ``sets``).
Specs run through ``yade_lab.runner.run_batch`` into one *store* directory, so every evaluated
point is kept as spec + HDF5 result: a repeated or resumed calibration finds it there and does
not simulate it again (``runs_reused``). A run that failed is stored too (status ``failed``) and is
not retried: it stays a failed evaluation. Simulated curves come back through the experiment
module's ``to_curve`` in the contract CSV format; a failed run gives ``None``.

Anything with the same ``simulate`` / ``simulate_many`` methods can stand in for ``LabModel``
(the optimiser and the sensitivity analysis see only those), e.g. the discrepancy workflow's
model with an added effect, or a cheap analytic model in tests.
"""
from __future__ import annotations

import os
import time

from ..errors import LabInputError
from ..experiments import get_experiment
from ..results import read_run
from ..runner import label_of, run_batch
from ..spec import RunSpec


class LabModel:
    def __init__(self, case, store: str, jobs: int | None = None, log=print, cache_dir: str | None = None,
                 executor=None):
        self.case = case
        self.store = os.path.abspath(store)
        self.cache_dir = cache_dir or os.path.join(self.store, ".specimens")
        self.jobs = jobs or int(os.environ.get("YADE_LAB_JOBS", "1") or 1)
        self.executor = executor  # None: executors.use's, else local processes (yade_lab/executors.py)
        self.log = log or (lambda *_: None)
        self.base_card = case.start_card
        self.runs_simulated = 0
        self.runs_reused = 0
        self.runs_failed = 0
        self.points_simulated = 0
        self.points_reused = 0
        self.sim_wall_time_s = 0.0
        self.blocks = []
        i = 0
        for b in case.blocks:
            self.blocks.append((i, i + len(b.measured), b.weight))
            i += len(b.measured)

    # --- specs ---
    def specs(self, params: dict, seed: int | None = None) -> list:
        seed = self.case.seed if seed is None else int(seed)
        try:
            card = self.base_card.with_values(**params)
        except LabInputError as exc:
            raise LabInputError(self.case.path, f"parameters.{exc.key}", exc.rule) from None
        out = []
        for b in self.case.blocks:
            for cond in b.conditions:
                out.append(RunSpec(experiment=b.experiment, material=card.to_dict(), params=dict(cond), seed=seed))
        return out

    def _path(self, spec):
        return os.path.join(self.store, f"{label_of(spec)}-{spec.run_id}.h5")

    def stored(self, spec):
        """The stored result of ``spec`` (completed or failed), or None if it must be simulated."""
        path = self._path(spec)
        if not os.path.exists(path):
            return None
        try:
            res = read_run(path, require_completed=False)
        except LabInputError:
            return None
        if res.spec.run_id != spec.run_id or res.status not in ("completed", "failed"):
            return None
        return res

    # --- simulation ---
    def simulate(self, params: dict, seed: int | None = None) -> list:
        """One simulated Curve (or None for a failed run) per measured condition, in case order."""
        return self.simulate_many([params], [seed])[0]

    def simulate_many(self, points: list, seeds: list | None = None) -> list:
        """Simulate several points together (in parallel through run_batch); one curve list per point."""
        seeds = seeds or [None] * len(points)
        all_specs = [self.specs(p, s) for p, s in zip(points, seeds)]
        todo, seen = [], set()
        new_point = []
        for specs in all_specs:
            missing = [s for s in specs if self.stored(s) is None]
            new_point.append(bool(missing))
            for s in missing:
                if s.run_id not in seen:
                    seen.add(s.run_id)
                    todo.append(s)
        n_runs = sum(len(s) for s in all_specs)
        if todo:
            t0 = time.perf_counter()
            recs = run_batch(todo, self.store, jobs=self.jobs, cache_dir=self.cache_dir, log=self._batch_log,
                             executor=self.executor)
            self.sim_wall_time_s += time.perf_counter() - t0
            bad = [r for r in recs if r.get("status") != "completed"]
            self.runs_failed += len(bad)
            if bad:
                self.log(f"  [model] {len(bad)} of {len(recs)} run(s) failed (first: {bad[0].get('label')}: "
                         f"{bad[0].get('cause')}); their features count as residual 1")
        self.runs_simulated += len(todo)
        self.runs_reused += n_runs - len(todo)
        self.points_simulated += sum(new_point)
        self.points_reused += len(points) - sum(new_point)
        out = []
        for specs in all_specs:
            curves = []
            for s in specs:
                res = self.stored(s)
                if res is None or res.status != "completed":
                    curves.append(None)
                    continue
                curves.append(get_experiment(s.experiment).to_curve(res))
            out.append(curves)
        return out

    def _batch_log(self, line):
        if "completed" in line or "failed" in line:
            self.log("  " + line)

    def counts(self) -> dict:
        return {"points_simulated": self.points_simulated, "points_reused": self.points_reused,
                "runs_simulated": self.runs_simulated, "runs_reused": self.runs_reused,
                "runs_failed": self.runs_failed, "simulation_wall_time_s": round(self.sim_wall_time_s, 2)}
