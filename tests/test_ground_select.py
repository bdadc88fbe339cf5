"""Choosing among candidates: threshold, duplicates, description agreement, ambiguity."""

from __future__ import annotations

import numpy as np

from stagecraft_cli.ground.detectors import Candidate, Query
from stagecraft_cli.ground.select import box_iou, choose, colour_agreement, colour_words

H, W = 100, 200


def scene() -> np.ndarray:
    img = np.full((H, W, 3), 200, np.uint8)
    img[20:60, 20:60] = (200, 20, 20)  # red
    img[20:60, 120:160] = (240, 130, 20)  # orange
    return img


def cand(score, box, name="red_cup"):
    return Candidate(name=name, score=score, box_xyxy=box)


RED, ORANGE = (20.0, 20.0, 60.0, 60.0), (120.0, 20.0, 160.0, 60.0)


def test_below_threshold_is_not_found_never_guessed():
    ch = choose(scene(), Query("red_cup"), [cand(0.3, RED), cand(0.2, ORANGE)], min_score=0.5)
    assert ch.status == "not_found" and ch.best is None and ch.below_threshold == 2
    assert "below --min-score" in ch.reason
    ch = choose(scene(), Query("red_cup"), [cand(0.9, RED, name="other")], min_score=0.5)
    assert ch.status == "not_found" and "did not find" in ch.reason


def test_overlapping_candidates_are_one_object():
    shifted = (22.0, 21.0, 61.0, 60.0)
    ch = choose(scene(), Query("red_cup"), [cand(0.8, RED), cand(0.78, shifted)], min_score=0.5)
    assert ch.status == "found" and ch.alternatives == []
    assert box_iou(RED, shifted) > 0.5


def test_description_colour_breaks_a_tie_and_distinct_lookalikes_are_ambiguous():
    q = Query("red_cup", "a red plastic cup")
    ch = choose(scene(), q, [cand(0.8, ORANGE), cand(0.8, RED)], min_score=0.5)
    assert ch.status == "found" and ch.best.candidate.box_xyxy == RED
    assert ch.best.agreement > 0.9 and ch.alternatives[0].agreement < 0.2
    # no colour in the description: equal scores on two distinct objects are ambiguous
    ch = choose(scene(), Query("red_cup", "a cup"), [cand(0.8, ORANGE), cand(0.75, RED)],
                min_score=0.5)
    assert ch.status == "ambiguous" and ch.best.candidate.box_xyxy == ORANGE
    assert len(ch.alternatives) == 1 and "distinct candidates" in ch.reason
    # a clear winner by score is found, the other kept as an alternative
    ch = choose(scene(), Query("red_cup", "a cup"), [cand(0.9, RED), cand(0.55, ORANGE)],
                min_score=0.5)
    assert ch.status == "found" and len(ch.alternatives) == 1


def test_colour_words_and_agreement():
    assert colour_words("a tall green water bottle") == ["green"]
    assert colour_words("a cup") == []
    img = scene()
    assert colour_agreement(img, cand(1, RED), "a cup") is None
    assert colour_agreement(img, cand(1, RED), "red") > 0.9
    assert colour_agreement(img, cand(1, ORANGE), "red") < 0.1
    assert colour_agreement(img, cand(1, (80.0, 70.0, 110.0, 95.0)), "gray") > 0.9
