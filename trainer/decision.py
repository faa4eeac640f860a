"""Decision policies: from each window's predicted class to the class a detector reports.

The paper's detector reports every window's argmax. Debouncing reports a contact class only
after ``k`` consecutive windows agree on it, which trades (k − 1) × 5 ms of delay for fewer
short false alarms; a window that predicts no contact ends the contact at once (holding a
contact k windows past its end would be a false alarm after every event). ``choose`` picks k
on a model's training runs, scored per event as the protocol scores them
(``events.score_stream``): the smallest k whose false-alarm episodes per minute meet the goal.
The choice is stored on the model version as the ``decision_policy`` tag (JSON), with the
figures of every candidate, so that every detector running that version decides alike.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import TrainerError
from .events import NON_CONTACT, EventCounts, Stream, score_stream, summary
from .records import EventSummary

POLICY_TAG = "decision_policy"  # model-version tag
KINDS = ("argmax", "debounce")
CANDIDATES = (1, 2, 3, 4, 6, 8, 12)  # debounce lengths tried, in windows
MAX_ALARMS_PER_MINUTE = 1.0  # the goal a chosen policy meets on its training runs


@dataclass(frozen=True)
class Policy:
    kind: str = "argmax"
    k: int = 1  # windows that must agree before the reported class changes

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise TrainerError(f"unknown decision policy {self.kind!r}; choose {', '.join(KINDS)}")
        if self.k < 1 or (self.kind == "argmax" and self.k != 1):
            raise TrainerError(f"bad debounce length {self.k}: argmax is k=1, debounce k≥1")

    @classmethod
    def parse(cls, text: str) -> Policy:
        """``argmax`` or ``debounce:K``."""
        kind, _, k = text.partition(":")
        if kind == "debounce" and k.isdigit():
            return debounce(int(k))
        if kind == "argmax" and not k:
            return cls()
        raise TrainerError(f"bad decision policy {text!r}; use argmax or debounce:K")

    def __str__(self) -> str:
        return "argmax" if self.kind == "argmax" else f"debounce:{self.k}"

    def as_dict(self) -> dict[str, str | int]:
        return {"kind": self.kind, "k": self.k}


def debounce(k: int) -> Policy:
    return Policy() if k == 1 else Policy("debounce", k)


class Decider:
    """One stream's policy state: a window's class in, the reported class out."""

    def __init__(self, policy: Policy) -> None:
        self.k = policy.k
        self.reported = NON_CONTACT
        self._candidate = NON_CONTACT
        self._agreeing = 0

    def step(self, predicted: int) -> int:
        if predicted == self.reported or predicted == NON_CONTACT:
            self.reported, self._agreeing = predicted, 0
            return self.reported
        if predicted == self._candidate and self._agreeing:
            self._agreeing += 1
        else:
            self._candidate, self._agreeing = predicted, 1
        if self._agreeing >= self.k:
            self.reported, self._agreeing = predicted, 0
        return self.reported


def decide(policy: Policy, predicted: np.ndarray) -> np.ndarray:
    """The reported class of each window of one stream, from the start of the stream."""
    decider = Decider(policy)
    return np.fromiter((decider.step(int(c)) for c in predicted), np.int64, len(predicted))


Scored = tuple[Stream, np.ndarray, Sequence[tuple[int, int, int]]]  # stream, argmax, intervals


def figures(
    policy: Policy, scored: Iterable[Scored], period_ns: int, classes: tuple[str, ...]
) -> EventSummary:
    """The protocol's event figures of ``policy`` over some streams."""
    counts = EventCounts()
    for stream, predicted, intervals in scored:
        counts.add(score_stream(stream, decide(policy, predicted), intervals, period_ns))
    return summary(counts, classes)


def choose(
    scored: Sequence[Scored], period_ns: int, classes: tuple[str, ...]
) -> tuple[Policy, dict[str, EventSummary]]:
    """The smallest debounce meeting the false-alarm goal on these (training) streams, else
    the one with the fewest alarms; with every candidate's figures."""
    if not scored:
        raise TrainerError("no training runs to choose a decision policy on")
    tried = {k: figures(debounce(k), scored, period_ns, classes) for k in CANDIDATES}
    meeting = [k for k in CANDIDATES if tried[k]["alarms_per_minute"] <= MAX_ALARMS_PER_MINUTE]
    k = meeting[0] if meeting else min(CANDIDATES, key=lambda k: tried[k]["alarms_per_minute"])
    return debounce(k), {str(debounce(k)): f for k, f in tried.items()}


def from_tags(tags: dict[str, str]) -> Policy:
    """The version's recorded policy; argmax (the paper's) where none was chosen."""
    if POLICY_TAG not in tags:
        return Policy()
    recorded = json.loads(tags[POLICY_TAG])
    return Policy(recorded["kind"], int(recorded["k"]))
