"""Campaigns: N simulated logs of one robot with their truth files and a manifest.

Log i of a campaign with seed K is simulated with seed ``K * 10_000 + i`` (distinct within a
campaign and, since the robot is part of every random stream's key, independent of the
other robot's campaign with the same K). Formats rotate through the ones asked for. Each log
is written under a hidden name and renamed when complete, and ``manifest.json`` comes last,
so an interrupted campaign leaves no file that looks finished.

The standard benchmark campaigns are the defaults: a source campaign of 10 × 120 s (seed 0:
about 180 events per contact class) and a target campaign of 8 × 120 s. A ``random`` campaign
gives every log its own arm and task (``randomised``), recorded in the log's manifest entry.
"""

from __future__ import annotations

import json
import shutil
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

from .errors import CampaignError
from .profiles import RANDOM, ROBOTS
from .randomised import random_task
from .scenario import plan_run
from .writers import FORMATS, write_log, write_truth

DEFAULT_RUNS = {"source": 10, "target": 8, RANDOM: 10}
DEFAULT_DURATION_S = 120.0
SEED_STRIDE = 10_000
SUFFIX = {"rosbag1": ".bag", "rosbag2": "", "mcap": ".mcap"}
MANIFEST = "manifest.json"


@dataclass(frozen=True)
class CampaignSpec:
    robot: str
    runs: int
    duration_s: float = DEFAULT_DURATION_S
    seed: int = 0
    formats: tuple[str, ...] = ("rosbag1",)
    held: bool = True
    rate_hz: float = 1000.0

    def validate(self) -> None:
        if self.robot not in ROBOTS:
            raise CampaignError(f"unknown robot {self.robot!r}; choose from {', '.join(ROBOTS)}")
        if not 1 <= self.runs < SEED_STRIDE:
            raise CampaignError(f"--runs must be between 1 and {SEED_STRIDE - 1}, not {self.runs}")
        if not self.duration_s >= 5:  # NaN too
            raise CampaignError(f"--duration must be at least 5 s, not {self.duration_s:g}")
        if self.seed < 0:
            raise CampaignError(f"--seed must not be negative, not {self.seed}")
        unknown = ",".join(f for f in self.formats if f not in FORMATS)
        if unknown or not self.formats:
            choices = ", ".join(FORMATS)
            raise CampaignError(f"unknown format {unknown or '(none)'!r}; choose from {choices}")


def write_campaign(
    out: Path, spec: CampaignSpec, progress: Callable[[int], None] | None = None
) -> Iterator[dict[str, object]]:
    """Write the campaign's logs into ``out`` (new or empty), yielding each log's entry;
    ``progress`` hears the messages written, as ``write_log``'s does."""
    spec.validate()
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise CampaignError(f"{out} exists and is not an empty folder; not overwriting")
    out.mkdir(parents=True, exist_ok=True)
    logs, per_log = [], []
    for i in range(spec.runs):
        seed, fmt = spec.seed * SEED_STRIDE + i, spec.formats[i % len(spec.formats)]
        name = f"{spec.robot}-{i:03d}{SUFFIX[fmt]}"
        task = random_task(seed) if spec.robot == RANDOM else "pick_place"
        sim = plan_run(
            spec.duration_s,
            seed=seed,
            robot=spec.robot,
            rate_hz=spec.rate_hz,
            held=spec.held,
            task=task,
        )
        partial = out / f".{name}.partial"
        shutil.rmtree(partial, ignore_errors=True)
        partial.unlink(missing_ok=True)
        messages = write_log(sim, partial, fmt, progress=progress)
        write_truth(sim, out / f"{name}.truth.json")
        partial.rename(out / name)
        counts = Counter(ev.kind for ev in sim.events)
        per_log.append(counts)
        entry: dict[str, object] = {
            "path": name,
            "truth": f"{name}.truth.json",
            "format": fmt,
            "seed": seed,
            "robot": spec.robot,
            "duration_s": spec.duration_s,
            "messages": messages,
            "events": {"intentional": counts["intentional"], "incidental": counts["incidental"]},
        }
        if spec.robot == RANDOM:  # the arm it was drawn: enough to simulate it again
            entry |= {"task": task, "profile": asdict(sim.profile)}
        logs.append(entry)
        yield entry
    totals = Counter[str]()
    for counted in per_log:
        totals.update(counted)
    manifest = {"campaign": asdict(spec), "logs": logs, "events": dict(totals)}
    tmp = out / f".{MANIFEST}.partial"
    tmp.write_text(json.dumps(manifest, indent=1) + "\n")
    tmp.replace(out / MANIFEST)


def read_manifest(out: Path) -> dict[str, object]:
    """The manifest of a finished campaign."""
    manifest: dict[str, object] = json.loads((out / MANIFEST).read_text())
    return manifest
