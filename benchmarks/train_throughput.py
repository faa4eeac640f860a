"""``python benchmarks/train.py --throughput``: an epoch of ``contactlab train`` beside a bare
loop of the same network, at the same batch size and threads, in the same run.

The command runs as a new user runs it (a child process, ``--loss ce``); its JSON says how long
each epoch of the network took (selection scoring included), and what is left of its wall time
is its fixed cost: start-up, data loading, test scoring, plots, export, registration. It is
measured twice: as this environment runs Python, and with Python's bytecode cache on, as on a
user's machine (a sandbox or CI image often sets PYTHONDONTWRITEBYTECODE=1, so every start
compiles contactlab's own modules again; a one-epoch run between the two writes the cache).
The bare
loop is forward, loss, backward and step over the same fit windows in the same class-balanced
batches, nothing else. Variants of the bare loop show what the hardware gives for other choices:
larger batches, no deterministic kernels, bf16 autocast (only where the CPU has bf16 units).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from api.services.settings import Settings
from api.services.workspace import Workspace
from dataset.versions import get_manifest
from trainer.batches import balanced_batches
from trainer.data import Normalizer, carve_validation, classes_for, load_windows
from trainer.networks import NETWORKS, Classifier
from trainer.train import deterministic

BF16_FLAGS = ("avx512_bf16", "amx_bf16")


def cpu_bf16() -> bool:
    """Whether this CPU computes bf16 natively (else autocast emulates it, slowly)."""
    try:
        flags = Path("/proc/cpuinfo").read_text().split()
    except OSError:
        return False
    return any(f in flags for f in BF16_FLAGS)


def load_average() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def fit_windows(data_dir: Path, dataset: str) -> tuple[torch.Tensor, np.ndarray]:
    """The windows ``contactlab train`` fits on (its training split less validation runs),
    standardised as it standardises them."""
    ws = Workspace(Settings(data_dir=data_dir))
    try:
        version = get_manifest(ws.tables, dataset)["version"]
        data = load_windows(ws.tables, dataset, version, "train", "3class")
    finally:
        ws.close()
    fit, _ = carve_validation(data)
    x = Normalizer.fit(fit.x).apply(fit.x)
    return torch.from_numpy(x), fit.y


def run_command(
    data_dir: Path, dataset: str, epochs: int, arch: str, *, bytecode_cache: bool = False
) -> dict[str, Any]:
    """``contactlab train --loss ce`` in a child process: its wall time and epoch times; with
    ``bytecode_cache``, Python may write and read ``__pycache__`` whatever this environment
    says."""
    env = dict(os.environ)
    if bytecode_cache:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    contactlab = str(Path(sys.executable).with_name("contactlab"))
    command = [
        contactlab, "train", "--data-dir", str(data_dir), "--dataset", dataset,
        "--arch", arch, "--loss", "ce", "--epochs", str(epochs), "--json",
    ]  # fmt: skip
    started = time.perf_counter()
    out = subprocess.run(command, capture_output=True, text=True, check=True, env=env).stdout
    wall = time.perf_counter() - started
    result = json.loads(out.strip().splitlines()[-1])
    return {"wall": wall, "epochs": result["epoch_seconds"], "train": result["train_seconds"]}


def bare_loop(
    arch: str,
    x: torch.Tensor,
    y: np.ndarray,
    batch_size: int,
    epochs: int,
    *,
    strict: bool = True,
    bf16: bool = False,
) -> list[float]:
    """Seconds per epoch of forward, loss, backward, step over ``x`` in balanced batches."""
    torch.manual_seed(0)
    net = nn.Sequential(NETWORKS[arch](), Classifier(len(classes_for("3class"))))
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    targets = torch.from_numpy(y)
    rng = np.random.default_rng(0)
    threads = torch.get_num_threads()
    guard = deterministic(threads, torch.device("cpu")) if strict else nullcontext()
    autocast = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext()
    seconds = []
    net.train()
    with guard:
        for _ in range(epochs):
            started = time.perf_counter()
            for batch in balanced_batches(y, batch_size, rng):
                with autocast:
                    loss = nn.functional.cross_entropy(net(x[batch]), targets[batch])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
            seconds.append(time.perf_counter() - started)
    return seconds


def epoch_windows(y: np.ndarray, batch_size: int) -> int:
    """Windows one epoch of balanced batches trains on (about one pass over ``y``)."""
    return sum(len(b) for b in balanced_batches(y, batch_size, np.random.default_rng(0)))


def report(data_dir: Path, dataset: str, epochs: int, arch: str = "conv1d") -> None:
    threads = torch.get_num_threads()
    print(f"load average before: {load_average()}; torch threads {threads}", flush=True)
    x, y = fit_windows(data_dir, dataset)
    n64 = epoch_windows(y, 64)
    print(f"{len(y)} fit windows ({n64} per epoch at batch 64), {arch}", flush=True)

    command = run_command(data_dir, dataset, epochs, arch)
    run_command(data_dir, dataset, 1, arch, bytecode_cache=True)  # writes the cache
    cached = run_command(data_dir, dataset, epochs, arch, bytecode_cache=True)
    cmd_epoch = statistics.median(command["epochs"] + cached["epochs"])
    fixed = command["wall"] - sum(command["epochs"])
    fixed_cached = cached["wall"] - sum(cached["epochs"])
    bare = bare_loop(arch, x, y, 64, epochs)
    bare_epoch = statistics.median(bare)
    print(f"\ncontactlab train --loss ce --epochs {epochs} (batch 64, {threads} threads):")
    runs = (("as run here", command, fixed), ("bytecode cache", cached, fixed_cached))
    for name, run, cost in runs:
        print(f"  {name}: epochs (s) {', '.join(f'{s:.2f}' for s in run['epochs'])}")
        print(f"    windows/s per epoch: {', '.join(f'{n64 / s:,.0f}' for s in run['epochs'])}")
        print(f"    wall {run['wall']:.1f} s; fixed cost beyond its epochs {cost:.1f} s")
    print(f"bare loop, same network, batch 64, {threads} threads, deterministic:")
    print(f"  windows/s per epoch: {', '.join(f'{n64 / s:,.0f}' for s in bare)}")
    print(
        f"command epoch / bare epoch (medians, both command runs): {cmd_epoch / bare_epoch:.2f}",
        flush=True,
    )

    print("\nbare loop variants (median windows/s over the epochs):")
    variants: list[tuple[str, int, dict[str, bool]]] = [
        ("batch 64, deterministic", 64, {}),
        ("batch 64, not deterministic", 64, {"strict": False}),
        ("batch 128, deterministic", 128, {}),
        ("batch 256, deterministic", 256, {}),
    ]
    if cpu_bf16():
        variants += [("batch 64, bf16 autocast", 64, {"bf16": True})]
        variants += [("batch 256, bf16 autocast", 256, {"bf16": True})]
    else:
        print(f"  (no bf16 run: this CPU's flags have none of {', '.join(BF16_FLAGS)})")
    for i, (name, batch, options) in enumerate(variants):
        seconds = bare if i == 0 else bare_loop(arch, x, y, batch, epochs, **options)
        rate = epoch_windows(y, batch) / statistics.median(seconds)
        print(f"  {name:30s} {rate:9,.0f}", flush=True)
    print(f"load average after: {load_average()}")
