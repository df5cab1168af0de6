"""yade-batch parameter tables, read without ``eval``.

Format (YADE's ``readParamsFromTable``): ``#`` starts a comment; the first non-blank line holds the
column names; each further line is one job. A value ``=`` repeats the value above. Columns:

- ``experiment`` (required unless every row runs the same script, see ``scripts/``), ``material``
  (card path, relative to the table), ``seed``, ``description``;
- any test parameter of the experiment (``confining_kpa``, ``n_particles``, ...);
- any material-card key (``friction``, ``stiffness``, ``rolling_resistance``, ...) overriding the card;
- yade-batch's own ``!`` columns (``!OMP_NUM_THREADS``, ``!THREADS``, ``!EXEC``, ``!SCRIPT``,
  ``!AFFINITY``, ``!COUNT``) are accepted and ignored by the lab's runner (each job gets one thread).

Values are numbers or plain words; nothing is evaluated. Every row is validated before any job runs.
"""
from __future__ import annotations

import os

from .cards import SCHEMA as CARD_SCHEMA, load_card, parse_value
from .errors import LabInputError
from .experiments import get_experiment
from .runner import REPO_ROOT
from .spec import RunSpec, validate_params

BATCH_COLUMNS = ("!OMP_NUM_THREADS", "!THREADS", "!EXEC", "!SCRIPT", "!AFFINITY", "!COUNT")
LAB_COLUMNS = ("experiment", "material", "seed", "description")


def read_table(path) -> list[dict]:
    """Rows of a table as {column: value} with 1-based line numbers under '__line__'."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except FileNotFoundError:
        raise LabInputError(path, "<file>", "parameter table does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise LabInputError(path, "<file>", f"cannot be read as text ({exc})") from None
    header, rows, prev = None, [], {}
    for no, raw in enumerate(lines, 1):
        text = raw.split("#", 1)[0].strip()
        if not text:
            continue
        cells = text.split()
        if header is None:
            header = cells
            if len(set(header)) != len(header):
                raise LabInputError(path, "<header>", "column names must be unique")
            for col in header:
                if col.startswith("!") and col not in BATCH_COLUMNS:
                    raise LabInputError(path, col, f"unknown yade-batch column (allowed: {', '.join(BATCH_COLUMNS)})")
            continue
        if len(cells) != len(header):
            raise LabInputError(path, f"line {no}", f"has {len(cells)} values for {len(header)} columns")
        row = {"__line__": no}
        for col, val in zip(header, cells):
            if val == "=":
                if col not in prev:
                    raise LabInputError(path, f"line {no}, column {col}", "'=' needs a value on the line above")
                row[col] = prev[col]
            else:
                row[col] = parse_value(val)
        prev = row
        rows.append(row)
    if header is None or not rows:
        raise LabInputError(path, "<table>", "needs a header line and at least one row")
    return rows


def specs_from_table(path, quick=False, experiment=None) -> list[RunSpec]:
    rows = read_table(path)
    base_dir = os.path.dirname(os.path.abspath(path))
    specs = []
    for row in rows:
        where = f"line {row['__line__']}"
        name = row.get("experiment", experiment)
        if not name:
            raise LabInputError(path, f"{where}, column experiment", "give the experiment of each row")
        try:
            exp = get_experiment(str(name))
        except LabInputError:
            raise LabInputError(path, f"{where}, column experiment", f"unknown experiment {name!r}") from None
        card_path = row.get("material")
        if card_path:
            card_path = str(card_path)
            if not os.path.isabs(card_path):
                cand = os.path.join(base_dir, card_path)
                card_path = cand if os.path.exists(cand) else os.path.join(REPO_ROOT, card_path)
        card = load_card(card_path or os.path.join(REPO_ROOT, exp.DEFAULT_CARD))
        card_changes, params = {}, dict(exp.QUICK) if quick else {}
        for col, val in row.items():
            if col == "__line__" or col in LAB_COLUMNS or col in BATCH_COLUMNS:
                continue
            if col in exp.PARAMS:
                params[col] = val
            elif col in CARD_SCHEMA:
                card_changes[col] = val
            else:
                raise LabInputError(path, f"{where}, column {col}",
                                    f"is neither a test parameter of {name} nor a material-card key")
        try:
            if card_changes:
                card = card.with_values(**card_changes)
            params = validate_params(exp.PARAMS, params, source=f"{path} {where}")
        except LabInputError as exc:
            raise LabInputError(path, f"{where}, column {exc.key}", exc.rule) from None
        seed = row.get("seed", 1)
        if isinstance(seed, str) or seed != int(seed):
            raise LabInputError(path, f"{where}, column seed", "must be an integer")
        specs.append(RunSpec(experiment=str(name), material=card.to_dict(), params=params, seed=int(seed)))
    return specs


def run_table(path, out, jobs=None, quick=False, resume="auto") -> int:
    from .lab import print_summary, run_series
    specs = specs_from_table(path, quick=quick)
    by_exp = {}
    for s in specs:
        by_exp.setdefault(s.experiment, []).append(s)
    bad = 0
    for name, group in by_exp.items():
        target = out if len(by_exp) == 1 else os.path.join(out, name)
        summary = run_series(group, target, jobs=jobs, resume=resume)
        print_summary(summary, target)
        bad += len(summary["failed"])
    return 0 if bad == 0 else 1


def spec_for_batch_job(default_experiment: str, quick: bool = False) -> RunSpec:
    """Inside a yade-batch job: the spec of this job's row (from $YADE_BATCH = 'table:line')."""
    job = os.environ.get("YADE_BATCH", "")
    if ":" not in job:
        raise LabInputError("$YADE_BATCH", "YADE_BATCH", "not set: run this script through yade-batch or "
                                                         "'yade-lab batch TABLE'")
    table, line = job.rsplit(":", 1)
    specs = specs_from_table(table, quick=quick, experiment=default_experiment)
    rows = read_table(table)
    for spec, row in zip(specs, rows):
        if row["__line__"] == int(line):
            return spec
    raise LabInputError(table, f"line {line}", "no such row")
