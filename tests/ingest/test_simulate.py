"""The simulator: calibrated to real Panda recordings, honest truth, streaming, reproducible bytes.

The calibration tests measure the simulated signals the way one would measure a recording:
resample τ_ext onto a 200 Hz grid by linear interpolation on the header stamps (as ingest
does), find quiet stretches and contacts from the truth file (the recordings were labelled
too), and compare with the figures measured on the authors' public labelled Panda recordings
(issue 11), within a factor of 1.5. Nothing here reads the simulator's own constants.
"""

from __future__ import annotations

import json
import tracemalloc
from collections import Counter
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer

from dataset.schema import LABELS
from ingest.shapes import bundled_typestore
from ingest.simulate import panda, plan_run, simulate_run, write_log
from ingest.simulate.messages import FRANKA_STATE, serialized_messages
from ingest.simulate.motion import trajectory

# Real Panda statistics (200 Hz, tau_ext_hat_filtered, holding pose, hand contacts).
REAL_QUIET_STD = {"joints 1-3": (0.18, 0.45), "joints 5-7": (0.002, 0.06)}  # Nm
REAL_DIFF_RATIO = 0.4  # std of the sample-to-sample difference / std
REAL_HELD = 0.55  # consecutive 200 Hz rows repeating exactly
REAL_BELL_S = (0.33, 0.52)
REAL_BELL_PEAK = (4.5, 7.5)  # Nm, on the joints that respond
REAL_CONTACT_E = 0.002  # rad, |e| bound during contact
FACTOR = 1.5
GROUPS = {"joints 1-3": [0, 1, 2], "joints 5-7": [4, 5, 6]}


def within(value: float, low: float, high: float | None = None) -> bool:
    high = low if high is None else high
    return low / FACTOR <= value <= high * FACTOR


def on_200hz_grid(run) -> tuple[np.ndarray, np.ndarray]:
    """(seconds from the first stamp, τ_ext) linearly interpolated on a 5 ms grid."""
    order = np.argsort(run.stamp_ns, kind="stable")
    stamps, tau = run.stamp_ns[order], run.tau_ext[order]
    grid = np.arange(stamps[0] + 5_000_000, stamps[-1], 5_000_000)
    x = np.stack([np.interp(grid, stamps, tau[:, j]) for j in range(7)], axis=1)
    return (grid - run.truth[0]["start_ns"]) / 1e9, x


def contacts(run) -> list[tuple[str, float, float]]:
    """(label, start s, end s) of the labelled contacts, from the truth file's intervals."""
    t0 = run.truth[0]["start_ns"]
    return [
        (iv["label"], (iv["start_ns"] - t0) / 1e9, (iv["end_ns"] - t0) / 1e9)
        for iv in run.truth
        if iv["label"] != "non_contact"
    ]


def quiet_mask(t: np.ndarray, run, margin: float = 0.5) -> np.ndarray:
    busy = np.zeros(len(t), bool)
    for _, a, b in contacts(run):
        busy |= (t > a - margin) & (t < b + margin)
    return ~busy


@pytest.fixture(scope="module")
def run():
    return simulate_run(40.0, seed=4)


@pytest.fixture(scope="module", params=["source", "target"])
def recording(request):
    """The real recordings' protocol: holding pose, hand touches, held samples."""
    return simulate_run(120.0, seed=6, robot=request.param, task="hold", held=True)


def test_forward_kinematics_of_the_ready_pose():
    # At q = 0 the flange sits 0.088 m forward and 0.333+0.316+0.384-0.107 m up (DH chain).
    flange = panda.forward_kinematics(np.zeros(7))[0, 7, :3, 3]
    np.testing.assert_allclose(flange, [0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107], atol=1e-9)


def test_jacobian_matches_finite_differences():
    q = panda.Q_READY + 0.1
    point = np.array([0.02, 0.05, -0.1])
    J = panda.point_jacobian(panda.forward_kinematics(q), 5, point)[0]

    def position(q):
        frame = panda.forward_kinematics(q)[0, 4]
        return frame[:3, 3] + frame[:3, :3] @ point

    numeric = np.stack(
        [(position(q + h) - position(q - h)) / 2e-6 for h in np.eye(7) * 1e-6], axis=1
    )
    np.testing.assert_allclose(J, numeric, atol=1e-6)
    assert np.all(J[:, 5:] == 0)  # joints past link 5 do not move a point on it


def test_gravity_torque_is_the_jacobian_transpose_of_every_weight():
    q = np.random.default_rng(0).uniform(-1, 1, (20, 7)) + panda.Q_READY
    frames, cols = panda.forward_kinematics(q), panda.frame_columns(q)
    load = np.array([0.0, 0.0, 0.15])
    slow = np.zeros((20, 7))
    for k in range(1, 8):  # one Jacobian per link, then the payload on link 7
        J = panda.point_jacobian(frames, k, panda.LINK_COM[k - 1])
        slow -= np.einsum("nij,i->nj", J, panda.LINK_MASS[k - 1] * panda.GRAVITY)
    slow -= np.einsum("nij,i->nj", panda.point_jacobian(frames, 7, load), 0.7 * panda.GRAVITY)
    np.testing.assert_allclose(panda.gravity_torque(cols, 1.0, 0.7, load), slow, atol=1e-9)


def test_joint_speeds_stay_under_the_papers_limit(run):
    assert np.abs(run.dq_d).max() < 0.7
    assert np.abs(run.dq_d).max() > 0.4  # and the arm does move


def test_contact_kinds_follow_the_issue_and_truth_covers_the_run(run):
    kinds = {e.kind for e in run.events}
    assert kinds == {"intentional", "incidental"}
    for e in run.events:
        if e.kind == "intentional":  # a hand: 0.3-3 s, rising over 50-300 ms, 3-30 N
            assert 0.3 <= e.duration_s <= 3.0 and 0.05 <= e.rise_s <= 0.3 and 3 <= e.peak_n <= 30
        else:  # a bump: 20-250 ms, rising in under 30 ms, 5-90 N
            assert 0.02 <= e.duration_s <= 0.25 and e.rise_s <= 0.03 and 5 <= e.peak_n <= 90
    truth = run.truth
    assert all(t["label"] in LABELS for t in truth)
    assert all(a["end_ns"] == b["start_ns"] for a, b in pairwise(truth))  # no gaps, no overlaps
    assert all(t["start_ns"] < t["end_ns"] for t in truth)


def test_contact_amplitudes_overlap_between_the_kinds():
    """Amplitude alone must not separate the classes: the measured peaks' ranges overlap."""
    sim = simulate_run(240.0, seed=8)
    t, x = on_200hz_grid(sim)
    peaks: dict[str, list[float]] = {"intentional": [], "incidental": []}
    for label, a, b in contacts(sim):
        base = np.median(x[(t > a - 0.4) & (t < a - 0.05)], axis=0)
        peaks[label.split("_")[0]].append(float(np.abs(x[(t >= a) & (t < b)] - base).max()))
    inten, incid = np.array(peaks["intentional"]), np.array(peaks["incidental"])
    both = (max(inten.min(), incid.min()), min(inten.max(), incid.max()))
    assert both[1] - both[0] > 2.0  # Nm of common range
    shared = (
        ((inten > both[0]) & (inten < both[1])).mean(),
        ((incid > both[0]) & (incid < both[1])).mean(),
    )
    assert min(shared) > 0.3  # and many events of each kind sit in it


def test_contact_on_link_5_moves_only_joints_1_to_5():
    still = simulate_run(30.0, seed=4, task="hold")  # no motion: e is the contact's alone
    event = next(e for e in still.events if e.label.endswith("link5"))
    t = still.time_s
    inside = (t > event.start_s) & (t < event.start_s + event.duration_s)
    before = (t > event.start_s - 0.4) & (t < event.start_s - 0.1)
    base = np.median(still.tau_ext[before], axis=0)
    response = np.abs(still.tau_ext[inside] - base).max(axis=0)
    assert response[:5].max() > 1.0  # Nm: the push shows on the joints below the contact
    assert np.all(response[5:] < 0.4)  # and not beyond (noise only)
    e = still.q_d - still.q
    assert np.abs(e[inside, :5]).max() > 5 * np.abs(e[before, :5]).max()  # the controller yields


def test_measured_torque_is_quantised_to_13_bits(run):
    steps = run.tau_J / panda.TORQUE_STEP
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)


def test_non_contact_noise_matches_the_real_levels_and_spectrum(recording):
    t, x = on_200hz_grid(recording)
    quiet = quiet_mask(t, recording)
    std = x[quiet].std(axis=0)
    for group, joints in GROUPS.items():
        for j in joints:
            assert within(std[j], *REAL_QUIET_STD[group]), (group, j, std[j])
    both_quiet = quiet[1:] & quiet[:-1]
    ratio = np.diff(x, axis=0)[both_quiet].std(axis=0) / std
    assert all(within(r, REAL_DIFF_RATIO) for r in ratio), ratio  # low-frequency, not white
    white = np.random.default_rng(0).normal(size=10_000)
    assert np.diff(white).std() / white.std() > 1.3  # what white noise would give


def test_held_samples_repeat_like_the_recordings(recording):
    _, x = on_200hz_grid(recording)
    repeats = np.all(np.diff(x, axis=0) == 0, axis=1).mean()
    assert within(repeats, REAL_HELD), repeats
    fresh = simulate_run(20.0, seed=6, task="hold")
    _, y = on_200hz_grid(fresh)
    assert np.all(np.diff(y, axis=0) == 0, axis=1).mean() < 0.01  # the option is an option


def test_hand_touches_are_bells_like_the_recordings(recording):
    t, x = on_200hz_grid(recording)
    durations, peaks, errors = [], [], []
    for _, a, b in contacts(recording):
        base = np.median(x[(t > a - 0.6) & (t < a - 0.1)], axis=0)
        near = (t > a - 0.2) & (t < b + 0.3)
        dev = np.abs(x[near] - base)
        dev = np.stack([np.convolve(c, np.ones(5) / 5, "same") for c in dev.T], axis=1)
        joint = dev.max(axis=0).argmax()
        above = np.flatnonzero(dev[:, joint] > 0.2 * dev[:, joint].max())
        durations.append((above[-1] - above[0]) * 0.005)
        peaks.append(dev[:, joint].max())
        raw = (recording.time_s > a) & (recording.time_s < b)
        errors.append(np.abs(recording.q_d[raw] - recording.q[raw]).max())
    assert len(durations) > 20
    assert within(float(np.median(durations)), *REAL_BELL_S), np.median(durations)
    assert within(float(np.median(peaks)), *REAL_BELL_PEAK), np.median(peaks)
    assert np.median(errors) <= REAL_CONTACT_E * FACTOR  # a stiff arm: |e| stays small


def test_model_error_grows_to_a_few_nm_in_fast_motion():
    """The documented estimate error: configuration- and velocity-dependent, a few Nm."""
    sim = simulate_run(120.0, seed=5)
    t, x = on_200hz_grid(sim)
    quiet = quiet_mask(t, sim, margin=0.3)
    speed = np.interp(t, sim.time_s, np.abs(sim.dq_d).max(axis=1))
    dev = np.abs(x - np.median(x[quiet & (speed < 0.01)], axis=0))[:, :4].max(axis=1)
    fast, still = quiet & (speed > 0.3), quiet & (speed < 0.01)
    assert within(float(np.percentile(dev[fast], 99)), 2.0, 5.0)  # "a few Nm"
    assert dev[fast].mean() > 3 * dev[still].mean()


def test_a_mis_set_payload_shows_as_configuration_dependent_torque():
    right = simulate_run(20.0, seed=3)
    wrong = simulate_run(20.0, seed=3, payload_error_kg=1.0)
    shift = wrong.tau_ext - right.tau_ext
    assert np.abs(shift[:, 1]).max() > 2.0  # Nm: 1 kg at ~0.5 m on the shoulder
    assert shift[:, 1].std() > 0.2  # and it changes as the arm moves
    np.testing.assert_array_equal(wrong.q, right.q)  # nothing else changed


def test_an_impact_is_followed_by_the_labelled_reflex(run):
    event = next(e for e in run.events if e.kind == "incidental")
    planned, _, _ = trajectory(plan_run(40.0, seed=4).segments, run.time_s)
    off = np.abs(run.q_d - planned).max(axis=1)
    end = event.start_s + event.duration_s
    after = (run.time_s > end) & (run.time_s < end + 0.12)
    assert off[after].max() > 1e-3  # rad: the arm backs off after the bump
    assert off[(run.time_s > event.start_s - 1) & (run.time_s < end)].max() == 0
    label = next(iv for iv in run.truth if iv["label"] == event.label)
    label_end = (label["end_ns"] - run.truth[0]["start_ns"]) / 1e9
    assert label_end == pytest.approx(run.time_s[after].max(), abs=2e-3)  # it covers the reflex


def test_source_and_target_robots_differ_beyond_offsets():
    a = simulate_run(60.0, seed=1, robot="source", task="hold")
    b = simulate_run(60.0, seed=1, robot="target", task="hold")
    (ta, xa), (tb, xb) = on_200hz_grid(a), on_200hz_grid(b)
    qa, qb = quiet_mask(ta, a), quiet_mask(tb, b)
    assert np.abs(np.median(xa[qa], 0) - np.median(xb[qb], 0)).max() > 0.1  # calibration
    assert xb[qb, :3].std(0).mean() > 1.15 * xa[qa, :3].std(0).mean()  # noise level
    ra = (np.diff(xa, axis=0)[qa[1:] & qa[:-1]].std(0) / xa[qa].std(0)).mean()
    rb = (np.diff(xb, axis=0)[qb[1:] & qb[:-1]].std(0) / xb[qb].std(0)).mean()
    assert abs(ra - rb) > 0.03  # and spectrum

    def compliance(sim):  # rad of |e| per Nm of τ_ext at a touch, on the joint it moves most
        ratios = []
        for _, s, e in contacts(sim):
            raw = (sim.time_s > s) & (sim.time_s < e)
            before = (sim.time_s > s - 0.5) & (sim.time_s < s - 0.1)
            push = np.abs(sim.tau_ext[raw] - np.median(sim.tau_ext[before], axis=0)).max(axis=0)
            j = push.argmax()
            ratios.append(np.abs(sim.q_d[raw, j] - sim.q[raw, j]).max() / push[j])
        return np.median(ratios)

    assert compliance(b) > 1.2 * compliance(a)  # a softer controller
    t = np.arange(0, 30, 0.01)
    tasks = [
        trajectory(plan_run(30.0, seed=1, robot=r).segments, t)[0] for r in ("source", "target")
    ]
    assert np.abs(tasks[0] - tasks[1]).max() > 0.1  # another task


def test_same_seed_on_two_robots_gives_independent_contacts():
    a, b = plan_run(60.0, seed=2, robot="source"), plan_run(60.0, seed=2, robot="target")
    assert [e.start_s for e in a.events] != [e.start_s for e in b.events]


def test_chunks_arrive_in_log_order_and_keep_every_message():
    sim = plan_run(20.0, seed=2)
    parts = list(sim.chunks(size=3000))  # many boundaries, with delayed messages across them
    log = np.concatenate([p.log_ns for p in parts])
    assert np.all(np.diff(log) >= 0)
    index = np.sort(np.concatenate([p.index for p in parts]))
    assert len(np.unique(index)) == len(index) > 0.99 * sim.samples  # drops only, no repeats


def test_bulk_rosbag1_records_are_exactly_rosbags_per_message_bytes(tmp_path: Path):
    sim = plan_run(25.0, seed=3)  # ~25,000 messages: more than 20 chunks of rosbags' 1 MiB
    write_log(sim, tmp_path / "bulk.bag", "rosbag1")
    with Writer(tmp_path / "each.bag") as writer:
        store = bundled_typestore(1)
        conn = writer.add_connection(FRANKA_STATE.topic, FRANKA_STATE.msgtype, typestore=store)
        for log_ns, raw in serialized_messages(FRANKA_STATE, sim, "ros1"):
            writer.write(conn, log_ns, raw)
    assert (tmp_path / "bulk.bag").read_bytes() == (tmp_path / "each.bag").read_bytes()


def test_writing_a_long_log_keeps_memory_flat(tmp_path: Path):
    """Regression: the whole run used to be generated in memory (5.1 GB for 30 minutes)."""
    tracemalloc.start()
    try:
        write_log(plan_run(150.0, seed=1), tmp_path / "long.bag", "rosbag1")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 150e6  # bytes: ~90 MB, a chunk's worth; in memory this run took 419 MB


@pytest.mark.parametrize("fmt,suffix", [("rosbag1", ".bag"), ("rosbag2", ""), ("mcap", ".mcap")])
def test_same_seed_same_bytes(fmt, suffix, tmp_path: Path, cli):
    def files(path: Path) -> dict[str, bytes]:
        if path.is_dir():
            return {p.name: p.read_bytes() for p in sorted(path.iterdir())}
        return {path.name: path.read_bytes()}

    outs = []
    for name in ("a", "b"):  # same file name in two folders: rosbag2 records its own file names
        (tmp_path / name).mkdir()
        (result,) = cli.json(
            "simulate",
            str(tmp_path / name / f"log{suffix}"),
            "--format",
            fmt,
            "--duration",
            "3",
            "--seed",
            "7",
        )
        outs.append(result)
        assert result["messages"] > 2900
    first, second = (files(Path(o["path"])) for o in outs)
    assert list(first.values()) == list(second.values())
    truth = json.loads(Path(outs[0]["truth"]).read_text())
    assert truth == json.loads(Path(outs[1]["truth"]).read_text())


def test_campaign_writes_logs_truth_and_manifest(tmp_path: Path, cli):
    out = tmp_path / "campaign"
    rows = cli.json(
        "simulate-campaign", str(out), "--robot", "target", "--runs", "3",
        "--duration", "8", "--seed", "4", "--formats", "rosbag1,mcap",
    )  # fmt: skip
    logs, summary = rows[:-1], rows[-1]
    assert [log["format"] for log in logs] == ["rosbag1", "mcap", "rosbag1"]
    assert len({log["seed"] for log in logs}) == 3
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["logs"] == logs
    totals: Counter[str] = Counter()
    for log in logs:
        assert (out / log["path"]).stat().st_size > 0 and log["robot"] == "target"
        truth = json.loads((out / log["truth"]).read_text())
        counted = Counter(iv["label"].split("_")[0] for iv in truth if iv["label"] != "non_contact")
        assert log["events"] == {k: counted[k] for k in ("intentional", "incidental")}
        totals.update(log["events"])
    assert summary["events"] == dict(totals) == manifest["events"]
    assert not list(out.glob(".*"))  # no partial files left


@pytest.mark.parametrize(
    "args,message",
    [
        (["--runs", "0"], "--runs must be between 1 and 9999, not 0"),
        (["--formats", "rosbag1,bag"], "unknown format 'bag'; choose from rosbag1, rosbag2, mcap"),
        (["--duration", "2"], "--duration must be at least 5 s, not 2"),
    ],
)
def test_campaign_rejects_bad_options(args, message, tmp_path: Path, cli):
    result = cli("simulate-campaign", str(tmp_path / "c"), "--robot", "source", *args)
    assert result.exit_code == 2
    assert result.stderr.strip() == f"contactlab: error: {message}"
    assert not (tmp_path / "c").exists()


def test_campaign_refuses_a_folder_with_files(tmp_path: Path, cli):
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "keep.txt").write_text("mine")
    result = cli("simulate-campaign", str(tmp_path / "c"), "--robot", "source", "--runs", "1")
    assert result.exit_code == 2
    assert "exists and is not an empty folder; not overwriting" in result.stderr
    assert [p.name for p in (tmp_path / "c").iterdir()] == ["keep.txt"]
