"""Input hardening: fuzzed cards, measured CSVs, parameter tables and case files either work or raise
LabInputError (file, key, rule) -- never another exception from deep inside (issue 9)."""
import os
import string

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from yade_lab.batch_table import read_table, specs_from_table
from yade_lab.cards import SCHEMA, load_card, validate_card
from yade_lab.errors import LabInputError
from yade_lab.measured import read_curve

COUNTS = {}
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
                    derandomize=True)

scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                    st.text(max_size=8), st.lists(st.integers(), max_size=2))
card_keys = st.one_of(st.sampled_from(sorted(SCHEMA)), st.text(min_size=1, max_size=10))


def _outcome(name, fn):
    try:
        fn()
        COUNTS.setdefault(name, [0, 0])[0] += 1
    except LabInputError as exc:
        assert exc.file and exc.key and exc.rule
        COUNTS.setdefault(name, [0, 0])[1] += 1


@SETTINGS
@given(st.dictionaries(card_keys, scalars, max_size=12))
def test_fuzz_card_mappings(raw):
    base = {"stiffness": 3.5e4, "friction": 0.15, "diameter": 0.005, "bulk_density": 1900}
    merged = dict(base, **raw)
    _outcome("card mapping", lambda: validate_card(merged, source="fuzz.yaml"))


@SETTINGS
@given(st.text(alphabet=string.printable, max_size=300))
def test_fuzz_card_files(tmp_path, text):
    p = tmp_path / "card.yaml"
    p.write_text(text)
    _outcome("card file", lambda: load_card(str(p)))


csv_lines = st.lists(st.one_of(
    st.just("# drainage: undrained"), st.just("# confining_stress_kpa: 100"), st.just("# normal_stress_kpa: 50"),
    st.just("axial_strain,q_kpa,p_kpa"), st.just("shear_strain,shear_stress_kpa"),
    st.builds(lambda a, b, c: f"{a},{b},{c}", st.floats(allow_nan=True), st.floats(), st.floats()),
    st.text(alphabet=string.printable, max_size=30)), max_size=8)


@SETTINGS
@given(csv_lines)
def test_fuzz_measured_csv(tmp_path, lines):
    p = tmp_path / "m.csv"
    p.write_text("\n".join(lines) + "\n")
    _outcome("measured CSV", lambda: read_curve(str(p)))


@SETTINGS
@given(st.binary(max_size=200))
def test_fuzz_measured_csv_bytes(tmp_path, data):
    p = tmp_path / "b.csv"
    p.write_bytes(data)
    _outcome("measured CSV bytes", lambda: read_curve(str(p)))


table_cells = st.one_of(st.sampled_from(["clay-triaxial", "=", "100", "-3", "nan", "1e400", "undrained", "x"]),
                        st.text(alphabet=string.ascii_letters + string.digits + "._-!=", min_size=1, max_size=6))
header = st.lists(st.sampled_from(["experiment", "confining_kpa", "friction", "seed", "n_particles", "drainage",
                                   "!OMP_NUM_THREADS", "!BOGUS", "description", "zz"]), min_size=1, max_size=5)


@SETTINGS
@given(header, st.lists(st.lists(table_cells, min_size=1, max_size=5), max_size=4))
def test_fuzz_batch_tables(tmp_path, head, rows):
    p = tmp_path / "t.table"
    p.write_text(" ".join(head) + "\n" + "\n".join(" ".join(r) for r in rows) + "\n")
    _outcome("parameter table", lambda: specs_from_table(str(p)))


case_values = st.one_of(st.none(), st.integers(-3, 3), st.text(max_size=10), st.lists(st.text(max_size=6), max_size=2),
                        st.dictionaries(st.sampled_from(["friction", "stiffness", "nope"]),
                                        st.one_of(st.floats(), st.lists(st.floats(), max_size=3)), max_size=2))


@SETTINGS
@given(st.dictionaries(st.sampled_from(["experiment", "material", "measured", "quick", "seed", "parameters",
                                        "budget", "bogus"]), case_values, max_size=6))
def test_fuzz_case_files(tmp_path, raw):
    import yaml
    from yade_lab.calibration.case import load_case
    p = tmp_path / "case.yaml"
    p.write_text(yaml.safe_dump(raw))
    _outcome("case file", lambda: load_case(str(p)))


def test_zz_report_fuzz_counts():
    """Prints how many fuzzed inputs worked and how many got a clear error (run with -s to see)."""
    assert COUNTS, "the fuzz tests above must have run first"
    for name, (ok, clear) in sorted(COUNTS.items()):
        print(f"fuzz {name}: {ok + clear} inputs, {ok} accepted, {clear} clear errors, 0 other exceptions")
        assert ok + clear > 0
