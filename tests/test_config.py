"""Bad subject, protocol and strategy input gets an error naming the file and the field."""

import pytest
import yaml

from controller.subject import load_subjects
from data.config import ConfigError, strategy_config
from phri.commands.common import SUBJECTS_FILE
from protocols.loader import load_protocol, shipped_protocols


def _subjects(tmp_path, **change):
    data = yaml.safe_load(SUBJECTS_FILE.read_text())
    data["subjects"][0].update(change)
    path = tmp_path / "subjects.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_shipped_files_load():
    assert len(load_subjects(SUBJECTS_FILE).subjects) >= 5
    for name in shipped_protocols():
        assert load_protocol(name).cycles


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        ({"hand_stiffness": "stiff"}, "subjects[0].hand_stiffness", "number"),
        ({"hand_stiffness": float("nan")}, "subjects[0].hand_stiffness", "finite"),
        ({"assist_lead": -1.0}, "subjects[0].assist_lead", "greater than or equal"),
        ({"force_limit": 1e6}, "subjects[0].force_limit", "less than or equal"),
        ({"colour": "red"}, "subjects[0].colour", "Extra inputs"),
    ],
)
def test_bad_subject_fields_are_named(tmp_path, change, field, words):
    path = _subjects(tmp_path, **change)
    with pytest.raises(ConfigError) as err:
        load_subjects(path)
    assert str(path) in str(err.value)
    assert field in str(err.value)
    assert words in str(err.value)


def test_missing_subject_field_is_named(tmp_path):
    data = yaml.safe_load(SUBJECTS_FILE.read_text())
    del data["subjects"][1]["seed"]
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=r"subjects\[1\]\.seed': Field required"):
        load_subjects(path)


def _protocol(tmp_path, text):
    path = tmp_path / "p.yaml"
    path.write_text(text)
    return path


GOOD = """
name: t
path: {kind: line, start: [0.45, -0.2, 0.25], end: [0.45, 0.2, 0.25]}
period: 10
cycles: [assist, resist]
"""


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        ("period: 10", "period: .nan", "period"),
        ("period: 10", "period: 0.5", "period"),
        ("cycles: [assist, resist]", "cycles: [assist, sideways]", "cycles[1]"),
        ("cycles: [assist, resist]", "cycles: []", "cycles"),
        ("end: [0.45, 0.2, 0.25]", "end: [2.0, 0.2, 0.25]", "path point 1"),
        ("kind: line", "kind: circle", "path"),
    ],
)
def test_bad_protocol_fields_are_named(tmp_path, old, new, field):
    path = _protocol(tmp_path, GOOD.replace(old, new))
    with pytest.raises(ConfigError) as err:
        load_protocol(path)
    assert str(path) in str(err.value) and field in str(err.value)


def test_malformed_and_missing_protocol_files(tmp_path):
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_protocol(_protocol(tmp_path, "name: [unclosed"))
    with pytest.raises(ConfigError, match="shipped protocol"):
        load_protocol(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="field 'name': Field required"):
        load_protocol(_protocol(tmp_path, GOOD.replace("name: t", "")))


def test_unknown_strategy_lists_the_valid_ones():
    with pytest.raises(ConfigError, match="valid strategies: fla, fha, fva, mpva"):
        strategy_config("pid")
    assert strategy_config(" MPVA ").name == "mpva"


def test_virtual_subjects_answer_to_their_former_names(shipped_subjects):
    from phri.commands.study import parse_subjects

    assert shipped_subjects.get("S01").name == "V01"  # the name before V01
    assert parse_subjects("S01..S03", shipped_subjects) == ["V01", "V02", "V03"]
    assert parse_subjects("V02,S02,V04", shipped_subjects) == ["V02", "V04"]
    with pytest.raises(ConfigError, match="unknown subject 'sub-01'; known: V01, V02"):
        parse_subjects("sub-01", shipped_subjects)
