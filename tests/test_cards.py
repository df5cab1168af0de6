import math
import os

import pytest

from yade_lab.cards import SCHEMA, load_card, validate_card
from yade_lab.errors import LabInputError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GOOD = {"stiffness": 3.5e4, "friction": 0.15, "diameter": 0.005, "bulk_density": 1900}


def write(tmp_path, text, name="card.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_shipped_clay_card_is_table1():
    card = load_card(os.path.join(ROOT, "materials", "clay-seed000-table1.yaml"))
    assert card["stiffness"] == 3.5e4 and card["friction"] == 0.15
    assert card["bond_stiffness"] == 1e9 and card["bond_strength"] == 1.1e5
    assert card.has_bonds and not card.has_rolling_resistance


def test_every_shipped_card_validates():
    for name in os.listdir(os.path.join(ROOT, "materials")):
        if name.endswith(".yaml"):
            load_card(os.path.join(ROOT, "materials", name))


def test_defaults_filled():
    card = validate_card(dict(GOOD))
    assert card["stiffness_ratio"] == 1.0 and card["bond_strength"] == 0.0 and card["wall_friction"] == 0.0


@pytest.mark.parametrize("text,key,rule", [
    ("stiffness: 3.5e4\nfriction: 0.1\ndiameter: 0.005\nbulk_density: 1900\nstifness: 1\n", "stifness", "unknown key"),
    ("friction: 0.1\ndiameter: 0.005\nbulk_density: 1900\n", "stiffness", "required"),
    ("stiffness: abc\nfriction: 0.1\ndiameter: 0.005\nbulk_density: 1900\n", "stiffness", "must be a number"),
    ("stiffness: -3.5e4\nfriction: 0.1\ndiameter: 0.005\nbulk_density: 1900\n", "stiffness", "must be > 0"),
    ("stiffness: 3.5e4\nfriction: -0.1\ndiameter: 0.005\nbulk_density: 1900\n", "friction", "no negative"),
    ("stiffness: .nan\nfriction: 0.1\ndiameter: 0.005\nbulk_density: 1900\n", "stiffness", "finite"),
    ("stiffness: [1, 2]\nfriction: 0.1\ndiameter: 0.005\nbulk_density: 1900\n", "stiffness", "must be a number"),
    ("stiffness: 3.5e4\nfriction: 0.1\ndiameter: 0.005\n", "density", "exactly one"),
    ("stiffness: 3.5e4\nfriction: 0.1\ndiameter: 0.005\nbulk_density: 1900\ncontact_model: hertz\n",
     "contact_model", "must be one of"),
    ("- a\n- b\n", "<top level>", "mapping"),
    ("stiffness: [\n", "<yaml>", "not valid YAML"),
])
def test_bad_cards_name_file_key_rule(tmp_path, text, key, rule):
    path = write(tmp_path, text)
    with pytest.raises(LabInputError) as err:
        load_card(path)
    assert err.value.file == path
    assert err.value.key == key
    assert rule in err.value.rule
    assert path in str(err.value) and key in str(err.value)


def test_missing_card_file(tmp_path):
    with pytest.raises(LabInputError, match="does not exist"):
        load_card(str(tmp_path / "nope.yaml"))


def test_with_values_revalidates():
    card = validate_card(dict(GOOD))
    assert card.with_values(friction=0.3)["friction"] == 0.3
    with pytest.raises(LabInputError):
        card.with_values(friction=-1)


def test_schema_units_documented():
    for key, rule in SCHEMA.items():
        assert rule.unit and rule.doc, key
