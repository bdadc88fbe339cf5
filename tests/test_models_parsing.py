"""Tolerant reading of model answers, strict about what cannot be read."""

from __future__ import annotations

import pytest

from stagecraft_cli.models.parsing import (
    ReplyParseError,
    clean_name,
    loads_tolerant,
    split_actions,
    split_categories,
    split_rates,
)
from stagecraft_cli.reason.answer import AnswerError, parse_analysis


@pytest.mark.parametrize("text", [
    '{"a": 1}',
    'Sure! ```json\n{"a": 1}\n``` hope that helps',
    '<think>maybe {"a": 2}</think>The answer: {"a": 1}. Done.',
    'prefix {"a": 1,} suffix',  # trailing comma
    '```\n{"a": 1}\n```',
])
def test_loads_tolerant_finds_the_object(text):
    assert loads_tolerant(text) == {"a": 1}


@pytest.mark.parametrize("text", ["", "no json here", '{"a": [1, 2}', "<think>{}</think>"])
def test_loads_tolerant_refuses_garbage(text):
    with pytest.raises(ReplyParseError):
        loads_tolerant(text)


def test_names_rates_categories_actions():
    assert clean_name(" [Red Block] ") == "red_block"
    assert clean_name("<blue-water bottle>") == "blue_water_bottle"
    assert split_categories("< a, b >, < c >") == [["a", "b"], ["c"]]
    assert split_categories(["< a >", "<b, [c]>"]) == [["a"], ["b", "c"]]
    assert split_categories("< >") == [[]]
    assert split_rates("80%, 50 %, 0.25, 3/4") == [0.8, 0.5, 0.25, 0.75]
    assert split_rates(["100%", 40]) == [1.0, 0.4]
    assert split_actions("@remove(red_block), @remove([blue cup]) @Remove( plush )") == [
        "red_block", "blue_cup", "plush"]
    assert split_actions("none") == []


def test_reference_answer_with_spaced_key_and_brackets():
    a = parse_analysis('Here is my analysis:\n{"policy execution analysis": {'
                       '"object_list": "[red_cup], [mug]", '
                       '"unique_environment_categories": "< red_cup >, < red_cup, mug >", '
                       '"success_rates": "80%, 20%", '
                       '"new_initial_state_image_environment_category": "< red_cup, mug >", '
                       '"deduced_actions": "@remove([mug])", "rationale": "r"}}')
    assert a.form == "reference"
    assert [(sorted(c.objects), c.rate) for c in a.categories] == [
        (["red_cup"], 0.8), (["mug", "red_cup"], 0.2)]
    assert a.scene == {"red_cup", "mug"} and a.actions == ["mug"]


def test_not_an_analysis_is_an_error():
    with pytest.raises(AnswerError):
        parse_analysis({"answer": "remove the mug"})
    with pytest.raises(AnswerError):
        parse_analysis("I cannot see the images.")
