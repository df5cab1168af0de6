"""Contract CSV reader/writer: exact round trips, kind inference, sparse data, every bad file."""
import os

import numpy as np
import pytest

from yade_lab.errors import LabInputError
from yade_lab.measured import CONTRACT, Curve, kind_for_experiment, read_curve, write_curve

TRIAXIAL = """# drainage: undrained
# confining_stress_kpa: 100
# ocr: 2
# operator: lab A
axial_strain,q_kpa,p_kpa
0.0,0.0,100.0
0.01,50.5,95.0
0.02,70.25,90.0
"""


def write(tmp_path, text, name="t.csv", mode="w"):
    path = tmp_path / name
    if mode == "wb":
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return str(path)


def random_curve(kind, rng, n=7):
    if kind == "triaxial":
        meta = {"drainage": "drained", "confining_stress_kpa": 123.456789, "ocr": 1.5, "note": "sample 3, dense"}
        cols = ["axial_strain", "q_kpa", "p_kpa", "volumetric_strain", "pore_pressure_kpa"]
    elif kind == "direct_shear":
        meta = {"normal_stress_kpa": 75.0, "box_diameter_mm": 600.0}
        cols = ["shear_displacement_mm", "shear_stress_kpa", "normal_displacement_mm"]
    else:
        meta = {"mean_stress_kpa": 2400.0, "b": 0.25}
        cols = ["major_strain", "q_kpa", "p_kpa", "volumetric_strain", "strain_2", "strain_3"]
    columns = {c: rng.standard_normal(n) * 10.0 ** rng.integers(-8, 8) for c in cols}
    return Curve(kind, meta, columns)


@pytest.mark.parametrize("kind", ["triaxial", "direct_shear", "true_triaxial"])
def test_round_trip_is_exact(tmp_path, kind):
    rng = np.random.default_rng(0)
    curve = random_curve(kind, rng)
    path = write_curve(tmp_path / f"{kind}.csv", curve)
    back = read_curve(path)
    assert back.kind == kind
    assert back.metadata == curve.metadata
    assert list(back.columns) == list(curve.columns)
    for name in curve.columns:
        assert np.array_equal(back.columns[name], curve.columns[name])  # bit-exact
    assert back.source == path
    # and again: the file is stable
    write_curve(tmp_path / "again.csv", back)
    assert (tmp_path / "again.csv").read_text() == (tmp_path / f"{kind}.csv").read_text()


def test_write_is_atomic_and_leaves_no_temporary_file(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "sub" / "c.csv"
    write_curve(path, random_curve("triaxial", rng))
    write_curve(path, random_curve("triaxial", rng))  # overwrite
    assert sorted(os.listdir(tmp_path / "sub")) == ["c.csv"]
    bad = Curve("triaxial", {"drainage": "partly", "confining_stress_kpa": 1.0},
                {"axial_strain": np.zeros(2), "q_kpa": np.zeros(2)})
    with pytest.raises(LabInputError):
        write_curve(tmp_path / "sub" / "bad.csv", bad)
    assert sorted(os.listdir(tmp_path / "sub")) == ["c.csv"]


def test_read_with_metadata_extras_and_helpers(tmp_path):
    c = read_curve(write(tmp_path, TRIAXIAL))
    assert c.kind == "triaxial"
    assert c.metadata == {"drainage": "undrained", "confining_stress_kpa": 100.0, "ocr": 2.0, "operator": "lab A"}
    assert len(c) == 3
    assert c.get("q_kpa") == pytest.approx([0.0, 50.5, 70.25])
    assert c.get("ocr") == 2.0
    assert c.get("volumetric_strain") is None
    assert c.get("missing", 5) == 5
    assert "p_kpa" in c and c.label == "t"


def test_single_row_is_valid(tmp_path):
    text = "# normal_stress_kpa: 50\nshear_strain,shear_stress_kpa\n0.05,61\n"
    c = read_curve(write(tmp_path, text))
    assert c.kind == "direct_shear" and len(c) == 1


def test_kind_inference_and_experiment_names(tmp_path):
    assert kind_for_experiment("clay-triaxial") == "triaxial"
    assert kind_for_experiment("rockfill-shear") == "direct_shear"
    assert kind_for_experiment("sand-shear") == "direct_shear"
    assert kind_for_experiment("true-triaxial") == "true_triaxial"
    with pytest.raises(LabInputError):
        kind_for_experiment("oedometer")
    text = "# experiment: true-triaxial\n# mean_stress_kpa: 2400\n# b: 0.5\nmajor_strain,q_kpa\n0.01,1000\n"
    c = read_curve(write(tmp_path, text))
    assert c.kind == "true_triaxial" and c.metadata["experiment"] == "true-triaxial"
    c2 = read_curve(write(tmp_path, "# kind: clay-triaxial\n" + TRIAXIAL, "k.csv"))
    assert c2.kind == "triaxial" and "kind" not in c2.metadata
    c3 = read_curve(write(tmp_path, TRIAXIAL, "o.csv"), kind="clay-triaxial")
    assert c3.kind == "triaxial"


def test_free_comment_lines_and_blank_lines_are_ignored(tmp_path):
    text = "# measured at lab A\n\n" + TRIAXIAL.replace("0.01,50.5", "\n0.01,50.5") + "# end of file\n"
    assert len(read_curve(write(tmp_path, text))) == 3


BAD = {
    "empty": ("", "file"),
    "blank": ("\n\n  \n", "file"),
    "metadata only": ("# drainage: drained\n# confining_stress_kpa: 100\n", "header"),
    "header only": ("# drainage: drained\n# confining_stress_kpa: 100\naxial_strain,q_kpa\n", "rows"),
    "unknown drainage": (TRIAXIAL.replace("undrained", "partially drained"), "drainage"),
    "missing drainage": (TRIAXIAL.replace("# drainage: undrained\n", ""), "drainage"),
    "non-numeric confining": (TRIAXIAL.replace("confining_stress_kpa: 100", "confining_stress_kpa: high"),
                              "confining_stress_kpa"),
    "negative confining": (TRIAXIAL.replace("confining_stress_kpa: 100", "confining_stress_kpa: -5"),
                           "confining_stress_kpa"),
    "missing column": (TRIAXIAL.replace("axial_strain,q_kpa,p_kpa", "axial_strain,deviator,p_kpa"), "q_kpa"),
    "non-numeric cell": (TRIAXIAL.replace("50.5", "fifty"), "q_kpa"),
    "nan cell": (TRIAXIAL.replace("50.5", "nan"), "q_kpa"),
    "inf cell": (TRIAXIAL.replace("50.5", "inf"), "q_kpa"),
    "empty cell": (TRIAXIAL.replace("50.5", ""), "q_kpa"),
    "ragged row": (TRIAXIAL.replace("0.02,70.25,90.0", "0.02,70.25"), "line 8"),
    "duplicated column": (TRIAXIAL.replace("axial_strain,q_kpa,p_kpa", "axial_strain,q_kpa,q_kpa"), "q_kpa"),
    "empty column name": (TRIAXIAL.replace("axial_strain,q_kpa,p_kpa", "axial_strain,q_kpa,"), "column 3"),
    "duplicated metadata": (TRIAXIAL.replace("# ocr: 2", "# ocr: 2\n# ocr: 3"), "ocr"),
    "unknown kind": ("# kind: oedometer\n" + TRIAXIAL, "kind"),
    "no kind": ("# x: 1\nfoo,bar\n1,2\n", "kind"),
    "shear without x": ("# normal_stress_kpa: 50\nshear_stress_kpa\n61\n", "shear_displacement_mm"),
    "shear without normal": ("shear_strain,shear_stress_kpa\n0.05,61\n", "normal_stress_kpa"),
    "b out of range": ("# mean_stress_kpa: 2400\n# b: 1.5\nmajor_strain,q_kpa\n0.01,1000\n", "b"),
    "b missing": ("# mean_stress_kpa: 2400\nmajor_strain,q_kpa\n0.01,1000\n", "b"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_files_raise_lab_input_error(tmp_path, case):
    text, key = BAD[case]
    path = write(tmp_path, text)
    with pytest.raises(LabInputError) as err:
        read_curve(path)
    assert err.value.file == path
    assert err.value.key == key
    assert err.value.rule


def test_binary_and_non_utf8_files(tmp_path):
    rng = np.random.default_rng(2)
    junk = write(tmp_path, bytes(rng.integers(0, 256, 512, dtype=np.uint8)), "junk.csv", mode="wb")
    with pytest.raises(LabInputError) as err:
        read_curve(junk)
    assert err.value.key == "file"
    latin = write(tmp_path, "# drainage: drained\n# note: \xe9t\xe9\n".encode("latin-1"), "latin.csv", mode="wb")
    with pytest.raises(LabInputError):
        read_curve(latin)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(LabInputError) as err:
        read_curve(tmp_path / "nope.csv")
    assert "does not exist" in err.value.rule
    with pytest.raises(LabInputError):
        read_curve(tmp_path)


def test_writer_rejects_unwritable_content(tmp_path):
    good = {"axial_strain": np.zeros(2), "q_kpa": np.zeros(2)}
    meta = {"drainage": "drained", "confining_stress_kpa": 100.0}
    with pytest.raises(LabInputError):
        write_curve(tmp_path / "a.csv", Curve("triaxial", meta, {**good, "bad,name": np.zeros(2)}))
    with pytest.raises(LabInputError):
        write_curve(tmp_path / "b.csv", Curve("triaxial", {**meta, "two\nlines": 1.0}, good))
    with pytest.raises(LabInputError):
        write_curve(tmp_path / "c.csv", Curve("triaxial", meta, {**good, "q_kpa": np.array([0.0, np.nan])}))
    with pytest.raises(LabInputError):
        write_curve(tmp_path / "d.csv", Curve("triaxial", meta, {**good, "q_kpa": np.zeros(3)}))
    assert not list(tmp_path.iterdir())


def test_contract_table_matches_the_lab_contract():
    assert CONTRACT["triaxial"]["metadata"] == ("drainage", "confining_stress_kpa")
    assert CONTRACT["direct_shear"]["one_of"] == (("shear_displacement_mm", "shear_strain"),)
    assert CONTRACT["true_triaxial"]["columns"] == ("major_strain", "q_kpa")


def test_quoted_header_is_accepted_and_semicolons_are_explained(tmp_path):
    c = read_curve(write(tmp_path, TRIAXIAL.replace("axial_strain,q_kpa,p_kpa", '"axial_strain","q_kpa","p_kpa"')))
    assert list(c.columns) == ["axial_strain", "q_kpa", "p_kpa"]
    with pytest.raises(LabInputError) as err:
        read_curve(write(tmp_path, TRIAXIAL.replace(",", ";"), "semi.csv"))
    assert err.value.key == "header" and "commas" in err.value.rule
