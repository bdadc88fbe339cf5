"""Parsing of label imports and outcomes (the file formats `label --import` accepts)."""

import pytest

from stagecraft_cli.episodes.model import Outcome
from stagecraft_cli.errors import BadInput
from stagecraft_cli.labeling import parse_outcome, read_import


@pytest.mark.parametrize("raw,expected", [
    ("success", Outcome.success), ("SUCCESS", Outcome.success), ("1", Outcome.success),
    (True, Outcome.success), ("yes", Outcome.success), ("failure", Outcome.failure),
    ("0", Outcome.failure), (False, Outcome.failure), ("no", Outcome.failure),
    ("", None), ("unknown", None), (None, None),
])
def test_parse_outcome(raw, expected):
    assert parse_outcome(raw, where="x") == expected


def test_parse_outcome_rejects_garbage():
    with pytest.raises(BadInput, match="'maybe' is not success/failure"):
        parse_outcome("maybe", where="labels.csv:3")


def test_csv_import(tmp_path):
    f = tmp_path / "labels.csv"
    f.write_text('episode,outcome,objects\n0,success,"red_cup, bowl"\n1,failure,\n2,,"a;b"\n')
    ups = read_import(f)
    assert [(u.episode, u.outcome, u.objects) for u in ups] == [
        ("0", Outcome.success, ["red_cup", "bowl"]),
        ("1", Outcome.failure, None),
        ("2", None, ["a", "b"]),
    ]


def test_jsonl_import(tmp_path):
    f = tmp_path / "labels.jsonl"
    f.write_text('{"episode": 3, "success": true, "objects": ["red_cup"]}\n\n'
                 '{"episode_id": "4", "outcome": "failure"}\n')
    ups = read_import(f)
    assert [(u.episode, u.outcome, u.objects) for u in ups] == [
        ("3", Outcome.success, ["red_cup"]), ("4", Outcome.failure, None)]


@pytest.mark.parametrize("name,text,msg", [
    ("a.jsonl", '{"episode": 1, "success": true}\nnot json\n',
     r"a.jsonl: line 2 is not valid JSON"),
    ("b.jsonl", '[1, 2]\n', r"line 1 is not a JSON object"),
    ("c.csv", "outcome\nsuccess\n", r"c.csv:2: no episode column"),
    ("d.csv", "", r"empty CSV"),
    ("e.csv", "episode,outcome\n1,perhaps\n", r"e.csv:2: outcome 'perhaps'"),
    ("f.jsonl", '{"episode": 1, "objects": 5}\n', r"objects must be a list"),
    ("g.csv", "episode,outcome\n1,\n", r"no labels in the file"),
])
def test_import_errors_name_file_and_problem(tmp_path, name, text, msg):
    f = tmp_path / name
    f.write_text(text)
    with pytest.raises(BadInput, match=msg):
        read_import(f)
