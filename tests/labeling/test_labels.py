"""The label store's own rules, on SQLite and PostgreSQL: intervals on a run never overlap,
malformed ones are refused with the reason, and every change is a revision of its own."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from sqlalchemy.orm import Session

from labeling import (
    Interval,
    InvalidLabelError,
    LabelConflictError,
    Run,
    UnknownLabelError,
    UnknownRunError,
    add_label,
    add_run,
    current_labels,
    delete_label,
    import_labels,
    label_history,
    latest_revision,
    make_engine,
    migrate,
    session_factory,
    update_label,
)

T0 = 1_700_000_000_000_000_000  # the run's first sample
S = 10**9  # a second, in ns
SPAN = 20 * S  # the run's length
SLACK = 140_000_000  # a window (28 samples at 200 Hz): how far a label may reach past the run


class Store:
    """One migrated database with one 20 s run, ``r1``; each ``session()`` is a transaction."""

    def __init__(self, url: str) -> None:
        self.engine = make_engine(url)
        migrate(self.engine)
        self.sessions = session_factory(self.engine)
        with self.session() as session:
            add_run(session, run("r1"))

    @contextmanager
    def session(self) -> Iterator[Session]:
        with self.sessions() as session, session.begin():
            yield session

    def add(self, start_s: float, end_s: float, label: str = "non_contact", run_id: str = "r1"):
        with self.session() as session:
            interval, created = add_label(
                session, run_id, T0 + int(start_s * S), T0 + int(end_s * S), label, "ann"
            )
        return interval, created

    def current(self, **kwargs) -> list[tuple[float, float, str]]:
        with self.session() as session:
            rows = current_labels(session, "r1", **kwargs)
        return [((i.start_ns - T0) / S, (i.end_ns - T0) / S, i.label) for i in rows]

    def revision(self) -> int:
        with self.session() as session:
            return latest_revision(session)


def what(interval: Interval) -> tuple:
    """An interval less its creation time (SQLite reads it back without a timezone)."""
    return (interval.label_id, interval.run_id, interval.start_ns, interval.end_ns,
            interval.label, interval.annotator, interval.revision)  # fmt: skip


def run(run_id: str) -> Run:
    return Run(
        run_id=run_id,
        source=f"logs/{run_id}.bag",
        format="rosbag1",
        topic="/franka_state_controller/franka_states",
        msgtype="franka_msgs/msg/FrankaState",
        digest="0" * 64,
        robot="panda",
        samples=4000,
        windows=100,
        t_start_ns=T0,
        t_end_ns=T0 + SPAN,
        rate_hz=200,
        source_rate_hz=1000.0,
        quality={},
        table_version=0,
    )


@pytest.fixture
def store(database_url, tmp_path) -> Iterator[Store]:
    store = Store(database_url or f"sqlite:///{tmp_path / 'labels.sqlite'}")
    yield store
    store.engine.dispose()


def test_an_overlapping_interval_is_refused_naming_the_one_in_its_way(store: Store):
    first, created = store.add(2, 4, "intentional_link5")
    assert created
    before = store.revision()
    with pytest.raises(LabelConflictError) as refused:
        store.add(3, 5, "incidental_link6")
    assert str(refused.value) == (
        f"[{T0 + 3 * S}, {T0 + 5 * S}) overlaps label {first.label_id} intentional_link5 "
        f"[{T0 + 2 * S}, {T0 + 4 * S})"
    )
    assert refused.value.conflict == {
        "label_id": first.label_id,
        "start_ns": T0 + 2 * S,
        "end_ns": T0 + 4 * S,
        "label": "intentional_link5",
    }
    with pytest.raises(LabelConflictError, match=r"\(same label: edit that interval instead\)$"):
        store.add(1, 2.5, "intentional_link5")
    with pytest.raises(LabelConflictError):  # inside it, and around it
        store.add(2.5, 3)
    with pytest.raises(LabelConflictError):
        store.add(1, 5)
    assert store.revision() == before  # a refusal writes nothing
    store.add(4, 6)  # half-open: touching at 4 s is no overlap
    store.add(0, 2)
    assert store.current() == [
        (0, 2, "non_contact"),
        (2, 4, "intentional_link5"),
        (4, 6, "non_contact"),
    ]


def test_posting_an_interval_that_stands_exactly_so_returns_it_and_writes_nothing(store: Store):
    first, _ = store.add(2, 4, "incidental_link5")
    revision = store.revision()
    again, created = store.add(2, 4, "incidental_link5")
    assert not created and what(again) == what(first)
    assert store.revision() == revision


@pytest.mark.parametrize(
    ("start_s", "end_s", "label", "reason"),
    [
        (
            1,
            2,
            "collision",
            "unknown label 'collision'; labels are non_contact, intentional_link5, "
            "intentional_link6, incidental_link5, incidental_link6",
        ),
        (3, 3, "non_contact", f"empty interval: start_ns {T0 + 3 * S} >= end_ns {T0 + 3 * S}"),
        (4, 3, "non_contact", f"empty interval: start_ns {T0 + 4 * S} >= end_ns {T0 + 3 * S}"),
        (-1, 2, "non_contact", f"interval [{T0 - S}, {T0 + 2 * S}) lies outside run r1"),
        (19, 21, "non_contact", f"interval [{T0 + 19 * S}, {T0 + 21 * S}) lies outside run r1"),
    ],
)
def test_a_malformed_interval_is_refused_with_the_reason(store, start_s, end_s, label, reason):
    with pytest.raises(InvalidLabelError) as refused:
        store.add(start_s, end_s, label)
    assert str(refused.value).startswith(reason)
    assert store.revision() == 0 and store.current() == []


def test_an_interval_may_reach_a_window_past_the_run_and_no_further(store: Store):
    with store.session() as session:
        add_label(session, "r1", T0 - SLACK, T0 + S, "non_contact", "ann")
        add_label(session, "r1", T0 + SPAN - S, T0 + SPAN + SLACK, "non_contact", "ann")
        with pytest.raises(InvalidLabelError, match="lies outside run r1"):
            add_label(session, "r1", T0 + 5 * S, T0 + SPAN + SLACK + 1, "non_contact", "ann")


def test_a_label_on_an_unknown_run_is_refused_with_the_closest_run_id(store: Store):
    with pytest.raises(UnknownRunError, match=r"^no run r11; did you mean 'r1'\?$"):
        store.add(1, 2, run_id="r11")
    with pytest.raises(UnknownRunError, match=r"^no run something-else$"):
        store.add(1, 2, run_id="something-else")


def test_every_change_is_a_revision_and_each_revision_is_a_snapshot(store: Store):
    interval, _ = store.add(2, 4, "intentional_link5")
    created = store.revision()
    with store.session() as session:
        moved = update_label(session, "r1", interval.label_id, "bob", end_ns=T0 + 5 * S)
        renamed = update_label(session, "r1", interval.label_id, "bob", label="intentional_link6")
        unchanged = update_label(session, "r1", interval.label_id, "bob", label="intentional_link6")
        delete_label(session, "r1", interval.label_id, "carol")
        history = label_history(session, interval.label_id)
    assert created < moved.revision < renamed.revision and what(unchanged) == what(renamed)
    assert [(h.action, h.annotator) for h in history] == [
        ("create", "ann"),
        ("update", "bob"),
        ("update", "bob"),
        ("delete", "carol"),
    ]
    assert [h.revision for h in history] == sorted({h.revision for h in history})
    assert store.current() == []  # deleted now, and every earlier state still readable
    assert store.current(at_revision=created) == [(2, 4, "intentional_link5")]
    assert store.current(at_revision=moved.revision) == [(2, 5, "intentional_link5")]
    assert store.current(at_revision=renamed.revision) == [(2, 5, "intentional_link6")]
    assert store.current(at_revision=created - 1) == []


def test_an_edit_may_not_overlap_another_interval_but_may_overlap_its_own_old_span(store):
    left, _ = store.add(2, 4)
    store.add(6, 8, "intentional_link6")
    with store.session() as session:
        update_label(session, "r1", left.label_id, "ann", start_ns=T0 + 3 * S, end_ns=T0 + 5 * S)
        with pytest.raises(LabelConflictError, match="intentional_link6"):
            update_label(session, "r1", left.label_id, "ann", end_ns=T0 + 7 * S)
    assert store.current() == [(3, 5, "non_contact"), (6, 8, "intentional_link6")]
    store.add(2, 3)  # the span it moved away from is free again


def test_a_deleted_interval_frees_its_span_and_cannot_be_edited(store: Store):
    gone, _ = store.add(2, 4)
    with store.session() as session:
        delete_label(session, "r1", gone.label_id, "ann")
    replacement, created = store.add(2, 4, "incidental_link5")
    assert created and replacement.label_id != gone.label_id
    expected = rf"^no label {gone.label_id} on run r1$"
    with store.session() as session, pytest.raises(UnknownLabelError, match=expected):
        update_label(session, "r1", gone.label_id, "ann", label="incidental_link6")
    with store.session() as session, pytest.raises(UnknownLabelError, match=expected):
        delete_label(session, "r1", gone.label_id, "ann")


def test_a_label_is_found_only_on_its_own_run(store: Store):
    with store.session() as session:
        add_run(session, run("r2"))
    other, _ = store.add(2, 4, run_id="r2")
    with store.session() as session, pytest.raises(UnknownLabelError, match=r"on run r1$"):
        delete_label(session, "r1", other.label_id, "ann")
    store.add(2, 4)  # runs do not share a timeline: the same span on r1 is free


def test_an_import_adds_all_its_intervals_or_none(store: Store):
    store.add(10, 12)

    def items(*spans: tuple[float, float]) -> list[dict[str, object]]:
        return [{"start_ns": T0 + int(a * S), "end_ns": T0 + int(b * S), "label": "non_contact"}
                for a, b in spans]  # fmt: skip

    revision = store.revision()
    with pytest.raises(LabelConflictError, match=r"^interval 1: \["), store.session() as session:
        import_labels(session, "r1", items((1, 2), (11, 13), (14, 15)), "import")
    malformed = [{"start_ns": "soon", "end_ns": 1}]
    needs = r"^interval 0: needs integer start_ns, end_ns and a label$"
    with pytest.raises(InvalidLabelError, match=needs), store.session() as session:
        import_labels(session, "r1", malformed, "import")
    with pytest.raises(InvalidLabelError, match=r"^interval 1: empty"), store.session() as session:
        import_labels(session, "r1", items((1, 2), (3, 3)), "import")
    assert store.revision() == revision and store.current() == [(10, 12, "non_contact")]
    with store.session() as session:  # what stands already is not added twice
        added = import_labels(session, "r1", items((1, 2), (10, 12), (14, 15)), "import")
    assert [((i.start_ns - T0) / S, (i.end_ns - T0) / S) for i in added] == [(1, 2), (14, 15)]
    assert len(store.current()) == 3


def test_writers_on_one_run_take_turns_so_overlaps_cannot_race_in(store: Store):
    """A second writer waits for the first one's transaction, then sees its interval and is
    refused: two overlapping intervals never both land, however their writes interleave."""
    import threading
    import time

    outcome: list[object] = []

    def second_writer() -> None:
        try:
            outcome.append(store.add(3, 5, "incidental_link6"))
        except LabelConflictError as err:
            outcome.append(err)

    with store.session() as first:
        add_label(first, "r1", T0 + 2 * S, T0 + 4 * S, "intentional_link5", "ann")
        writer = threading.Thread(target=second_writer)
        writer.start()
        time.sleep(0.5)  # the second writer reaches the run's lock and waits there
        assert outcome == []  # still waiting: the first has not committed
    writer.join(timeout=60)
    (refused,) = outcome
    assert isinstance(refused, LabelConflictError), refused
    assert store.current() == [(2, 4, "intentional_link5")]
