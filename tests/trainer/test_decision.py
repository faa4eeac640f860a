"""Decision policies: debouncing by hand-made sequences, and the choice on event figures."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.decision import Policy, choose, decide, from_tags
from trainer.errors import TrainerError
from trainer.events import Stream

P = 5_000_000


def test_argmax_reports_every_window_as_predicted():
    predicted = np.array([0, 2, 0, 1, 1, 2, 0])
    np.testing.assert_array_equal(decide(Policy(), predicted), predicted)


def test_debounce_reports_a_contact_after_k_agreeing_windows_and_its_end_at_once():
    predicted = np.array([0, 2, 2, 0, 2, 2, 2, 2, 1, 1, 2, 0, 2, 1, 1, 1])
    #   a 2-window blip is ignored; 3 twos report; two 1s do not switch; a 0 ends it; 3 ones do
    expected = [0, 0, 0, 0, 0, 0, 2, 2, 2, 2, 2, 0, 0, 0, 0, 1]
    np.testing.assert_array_equal(decide(Policy("debounce", 3), predicted), expected)


def test_a_third_class_restarts_the_count():
    predicted = np.array([1, 1, 2, 1, 1, 1])
    np.testing.assert_array_equal(decide(Policy("debounce", 3), predicted), [0, 0, 0, 0, 0, 1])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("median", "bad decision policy 'median'; use argmax or debounce:K"),
        ("debounce:x", "bad decision policy 'debounce:x'"),
        ("debounce:0", "bad debounce length 0"),
    ],
)
def test_bad_policies_are_refused_with_the_reason(text, message):
    with pytest.raises(TrainerError, match=message):
        Policy.parse(text)


def stream_of(n: int) -> Stream:
    t = np.arange(n, dtype=np.int64) * P + 27 * P
    return Stream("r", t, t - 27 * P, np.empty((0, 28, 28), np.float32))


def test_choose_takes_the_shortest_debounce_that_meets_the_false_alarm_goal():
    """A minute of quiet time with a two-window false alarm in each of 59 seconds, then a
    collision (class 2): argmax and k=2 alarm 59 times a minute, k=3 never."""
    n = 12_000 * 2  # two minutes of windows at 5 ms
    stream = stream_of(n)
    predicted = np.zeros(n, np.int64)
    for second in range(59):
        predicted[second * 200 + 50 : second * 200 + 52] = 1
    onset = int(stream.t_ns[12_000])
    predicted[12_000 + 5 :] = 2  # 25 ms after the onset, and from then on
    intervals = [(0, onset, 0), (onset, int(stream.t_ns[-1]) + P, 2)]
    policy, figures = choose([(stream, predicted, intervals)], P, ("non_contact", "a", "b"))
    assert policy == Policy("debounce", 3)
    assert figures["argmax"]["alarm_episodes"] == figures["debounce:2"]["alarm_episodes"] == 59
    assert figures["debounce:3"]["alarm_episodes"] == 0
    assert figures["debounce:3"]["classes"]["b"]["delay_ms"]["p50"] == pytest.approx(25 + 10)


def test_a_version_without_a_recorded_policy_uses_the_papers_argmax():
    assert from_tags({}) == Policy()
    assert from_tags({"decision_policy": '{"kind": "debounce", "k": 4}'}) == Policy("debounce", 4)
