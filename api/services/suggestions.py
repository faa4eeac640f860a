"""Active learning: the unlabelled stretches the champion is least sure of, to label next.

The score is uncertainty per second labelled: one minus the champion's mean top probability
over a stretch (its segments from ``predictions``: runs of windows of one predicted class,
so a stretch is one class the labeller can accept or correct whole). Where the champion is
sure, a label teaches it little; where its top class barely wins, it is most often wrong,
and the label both corrects those seconds now and is the training data that moves its
boundary. Margin or entropy would need every class's probability, which the cached segments
do not keep; the top probability ranks the same way for three classes in practice, and
reusing the cached segments means nothing is scored twice.

The list takes the predicted classes in turn: each class's most uncertain stretch, then each
class's second, and so on, the classes ordered by how uncertain their best stretch is. So its
first few cover every class the champion predicts. By score alone the top of the list can be
all one class (often the unsure contact edges), and a labeller working down it corrects one
kind of mistake and never sees the others: a long stretch the champion wrongly calls
non_contact is seldom its least sure. In the simulated labeller (``benchmarks/active.py``,
README "Does 'label next' pay?") the classes in turn reached 0.914 at 30 % of the seconds
against 0.899 for score alone, and did better in 15 of 20 (draw, round ≥ 4) pairs; the ranking
was chosen on three of those four draws. Within a class the order is by score, so ``score``
falls within each class, not down the whole list.

Unlabelled means covered by no standing label interval: a segment that a label partly covers
leaves its uncovered pieces, each with the segment's score. Pieces shorter than one window
are a label's ragged edge, not a task, and are left out.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from itertools import zip_longest
from typing import Any

import pyarrow as pa

from dataset.schema import WindowSpec
from labeling import Interval, Run, current_labels, list_runs
from trainer.errors import UnknownModelError

from .errors import NoPredictionsError
from .predictions import cached_segments, champion_segments, champion_version
from .workspace import Workspace

MIN_STRETCH_NS = WindowSpec().duration_ns  # 140 ms at 200 Hz


@dataclass(frozen=True)
class Suggestion:
    run_id: str
    start_ns: int
    end_ns: int
    score: float  # 1 - the champion's mean top probability over the stretch
    predicted: str


def unlabelled_stretches(
    run_id: str, segments: pa.Table, labels: Iterable[Interval]
) -> list[Suggestion]:
    """Each segment (sorted, disjoint) less the label intervals that cover any of it."""
    covered = _merged((i.start_ns, i.end_ns) for i in labels if i.run_id == run_id)
    found: list[Suggestion] = []
    first = 0  # covered[:first] ends before the current segment starts
    for row in segments.select(["t_start_ns", "t_end_ns", "predicted", "confidence"]).to_pylist():
        lo, hi = row["t_start_ns"], row["t_end_ns"]
        while first < len(covered) and covered[first][1] <= lo:
            first += 1
        score = round(1.0 - row["confidence"], 6)
        for a, b in _uncovered(lo, hi, covered[first:]):
            if b - a >= MIN_STRETCH_NS:
                found.append(Suggestion(run_id, a, b, score, row["predicted"]))
    return found


def _merged(spans: Iterable[tuple[int, int]]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for a, b in sorted(spans):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _uncovered(lo: int, hi: int, covered: Sequence[tuple[int, int]]) -> Iterable[tuple[int, int]]:
    cursor = lo
    for a, b in covered:
        if a >= hi:
            break
        if a > cursor:
            yield cursor, a
        cursor = max(cursor, b)
    if cursor < hi:
        yield cursor, hi


def ranked(suggestions: Iterable[Suggestion], limit: int) -> list[dict[str, Any]]:
    """The predicted classes in turn, each class most uncertain first (between equals, the
    longer stretch: more to learn from); each turn leads with the class whose best stretch
    is the most uncertain of all."""
    by_class: dict[str, list[Suggestion]] = {}  # in order of each class's best stretch
    for s in sorted(suggestions, key=_most_uncertain_first):
        by_class.setdefault(s.predicted, []).append(s)
    turns = zip_longest(*by_class.values())
    order = [s for turn in turns for s in turn if s is not None]
    return [asdict(s) for s in order[:limit]]


def _most_uncertain_first(s: Suggestion) -> tuple[float, int, str, int]:
    return (-s.score, s.start_ns - s.end_ns, s.run_id, s.start_ns)


def run_suggestions(ws: Workspace, run: Run, model: str, limit: int) -> list[dict[str, Any]]:
    """A run's suggestions; its predictions are scored first if no one has asked yet."""
    try:
        version, segments = champion_segments(ws, run, model)
    except UnknownModelError as err:
        raise _no_champion(model, err) from err
    if not segments.num_rows:
        raise NoPredictionsError(
            f"run {run.run_id} has no windows for {model} v{version} to predict"
        )
    with ws.reader() as session:
        labels = current_labels(session, run.run_id)
    return ranked(unlabelled_stretches(run.run_id, segments, labels), limit)


def all_suggestions(ws: Workspace, model: str, limit: int) -> tuple[list[dict[str, Any]], int]:
    """Suggestions across every run whose predictions by the champion are already computed,
    and how many runs were left out for want of them (a GET never scores every run: opening
    a run's view, or its /predictions, computes them)."""
    try:
        version = champion_version(ws, model)
    except UnknownModelError as err:
        raise _no_champion(model, err) from err
    with ws.reader() as session:
        runs = [r.run_id for r in list_runs(session)]
        by_run: dict[str, list[Interval]] = defaultdict(list)
        for interval in current_labels(session):
            by_run[interval.run_id].append(interval)
    found: list[Suggestion] = []
    unscored = 0
    for run_id in runs:
        segments = cached_segments(ws.tables, model, version, run_id)
        if segments is None:
            unscored += 1
        else:
            found += unlabelled_stretches(run_id, segments, by_run[run_id])
    return ranked(found, limit), unscored


def _no_champion(model: str, err: UnknownModelError) -> NoPredictionsError:
    return NoPredictionsError(
        f"no champion of {model} to rank suggestions by ({err}): train a model and promote it"
    )
