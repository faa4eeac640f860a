"""The champion gate on constructed predictions: better, indistinguishable, worse, more alarms.

Each case is built window by window so the discordant counts are known in advance, and the
p-value is checked against the binomial sum written out by hand (not another scipy call).
"""

from __future__ import annotations

from math import comb

import numpy as np
import pytest

from trainer.gate import compare


def mcnemar_by_hand(b: int, c: int) -> float:
    """Exact two-sided McNemar: twice the smaller binomial tail of Bin(b + c, 1/2), at most 1."""
    n = b + c
    tail = sum(comb(n, k) for k in range(min(b, c) + 1)) / 2**n
    return min(1.0, 2 * tail)


def windows(
    both_right: int, new_only: int, champion_only: int, both_wrong: int, cls: int = 1
) -> tuple[list[int], list[int], list[int]]:
    """(truth, new, champion) for windows of true class ``cls``; a wrong answer is another class."""
    wrong = 2 if cls == 1 else 1
    truth, new, champion = [], [], []
    for count, n_right, c_right in (
        (both_right, True, True),
        (new_only, True, False),
        (champion_only, False, True),
        (both_wrong, False, False),
    ):
        truth += [cls] * count
        new += [cls if n_right else wrong] * count
        champion += [cls if c_right else wrong] * count
    return truth, new, champion


def build(*parts: tuple[list[int], list[int], list[int]]):
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(3))


def test_clearly_better_promotes():
    y, new, champion = build(windows(100, 20, 2, 5), windows(50, 0, 0, 0, cls=0))
    result = compare(y, new, champion, champion_version=3)
    assert (result.new_only_correct, result.champion_only_correct) == (20, 2)
    assert result.p_value == pytest.approx(mcnemar_by_hand(20, 2), rel=1e-9)
    assert result.p_value < 0.001
    assert result.promote and result.reason.startswith("better than v3")
    assert result.accuracy == pytest.approx(170 / 177)
    assert result.champion_accuracy == pytest.approx(152 / 177)
    assert (result.false_alarms, result.champion_false_alarms) == (0, 0)


def test_indistinguishable_keeps_the_champion():
    # The new model is right on 6 windows the champion misses, and wrong on 4 it gets: a
    # higher accuracy (0.922 vs 0.904) that a coin would produce as often as not.
    y, new, champion = build(windows(80, 6, 4, 5), windows(20, 0, 0, 0, cls=0))
    result = compare(y, new, champion, champion_version=1)
    assert result.accuracy > result.champion_accuracy
    assert result.p_value == pytest.approx(mcnemar_by_hand(6, 4), rel=1e-9)
    assert result.p_value == pytest.approx(0.75390625)  # 2 * (1+10+45+120+210)/1024
    assert not result.promote
    assert result.reason == "kept v1: not significantly better (McNemar b=6 c=4 p=0.7539)"


def test_worse_keeps_the_champion():
    y, new, champion = build(windows(100, 2, 20, 5), windows(50, 0, 0, 0, cls=0))
    result = compare(y, new, champion, champion_version=2)
    assert result.p_value == pytest.approx(mcnemar_by_hand(2, 20), rel=1e-9)
    assert result.p_value < 0.001
    assert not result.promote and result.reason.startswith("kept v2: not better")


def test_more_non_contact_false_alarms_veto_a_significant_gain():
    # 25 contact windows won, 3 non-contact windows lost to a contact alarm: significant
    # by McNemar (b=25, c=3), yet the robot would stop three more times for nothing.
    y, new, champion = build(windows(100, 25, 0, 0), windows(50, 0, 3, 0, cls=0))
    result = compare(y, new, champion, champion_version=4)
    assert result.p_value == pytest.approx(mcnemar_by_hand(25, 3), rel=1e-9)
    assert result.p_value < 0.05
    assert (result.false_alarms, result.champion_false_alarms) == (3, 0)
    assert not result.promote
    assert result.reason.startswith("kept v4: 3 non-contact false alarms vs the champion's 0")


def test_identical_predictions_keep_the_champion():
    y, new, champion = build(windows(30, 0, 0, 3), windows(10, 0, 0, 0, cls=0))
    result = compare(y, new, champion, champion_version=1)
    assert result.p_value == 1.0 and not result.promote


def test_mismatched_windows_are_refused():
    with pytest.raises(ValueError, match="same, non-empty windows"):
        compare(np.zeros(3), np.zeros(3), np.zeros(2), champion_version=1)


def test_the_stored_comparison_has_the_record_s_keys_and_values() -> None:
    from dataclasses import asdict, fields

    from trainer.gate import Comparison
    from trainer.records import ComparisonRecord

    assert ComparisonRecord.__required_keys__ == {f.name for f in fields(Comparison)}
    y = np.array([0, 1, 2, 1])
    verdict = compare(y, y, np.array([0, 0, 2, 1]), champion_version=3)
    assert verdict.as_dict() == asdict(verdict)
    assert verdict.as_dict()["champion_version"] == 3 and verdict.as_dict()["windows"] == 4
