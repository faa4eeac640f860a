"""Calibrating a registered model for a new robot: a stretch of one of that robot's runs in,
a new registered version out, whose artifact applies the fitted offsets itself.

The new version carries tags ``calibrated_on`` (the run) and ``calibrated_from`` (the version)
and the same classes, recipe and window spec. It is never promoted here: the champion gate
compares versions on the source's test windows, which say nothing of the new robot, so a
calibrated version is deployed by its number (``NAME@V``), or promoted by hand.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import torch

from dataset.schema import CHANNELS, N_CHANNELS, WindowSpec
from dataset.storage import TableStore
from dataset.windows import WindowsTable

from .calibration import calibrated_channels, choose_stretch, fit_offset
from .errors import CalibrationError
from .export import load, save_scripted
from .model_ref import ModelRef
from .records import CalibratedMetadata, Calibration, CalibrationResult
from .registry import Registry
from .vocabulary import CALIBRATION_STRETCH_S


def run_samples(tables: TableStore, run_id: str, spec: WindowSpec) -> tuple[np.ndarray, np.ndarray]:
    """A run's samples on its grid, from its stored windows: (seconds from its first sample,
    (n, channels)). Overlapping windows hold each sample more than once; it is kept once."""
    data = WindowsTable(tables, spec).read_run(run_id)
    if data.num_rows == 0:
        raise CalibrationError(f"run {run_id} has no windows to calibrate from")
    starts = data.column("t_start_ns").to_numpy()
    values = data.column("features").combine_chunks().flatten().to_numpy()
    values = values.reshape(len(starts), spec.samples, N_CHANNELS)
    times = (starts[:, None] + np.arange(spec.samples) * spec.period_ns).reshape(-1)
    times, first = np.unique(times, return_index=True)
    samples = values.reshape(-1, N_CHANNELS)[first]
    return (times - times[0]) / 1e9, samples


def calibrate(
    tables: TableStore,
    registry: Registry,
    name: str,
    version: int,
    run_id: str,
    start_s: float = CALIBRATION_STRETCH_S[0],
    end_s: float = CALIBRATION_STRETCH_S[1],
) -> CalibrationResult:
    """Fit ``name`` v``version``'s input offsets on ``start_s``–``end_s`` of ``run_id`` (declared
    contact-free) and register the result: {model, version, calibrated_on, calibrated_from}."""
    number, _ = registry.version(ModelRef(name, version))
    module, meta = load(registry.artifact(name, number))
    inputs = meta.get("inputs")
    if inputs is None or not hasattr(module, "inputs"):
        raise CalibrationError(
            f"{name} v{number} predates input representations: retrain it to calibrate it"
        )
    spec = WindowSpec(**meta["window"])
    t_s, samples = run_samples(tables, run_id, spec)
    stretch = choose_stretch(run_id, t_s, samples, start_s, end_s, spec.rate_hz)
    level = np.asarray(meta.get("quiet_level", np.zeros(N_CHANNELS)), dtype=np.float32)
    offset = fit_offset(inputs, stretch, level)
    with torch.no_grad():
        module.inputs.offset.copy_(torch.from_numpy(offset))
    fitted = {CHANNELS[c]: round(float(offset[c]), 6) for c in calibrated_channels(inputs)}
    calibration: Calibration = {
        "run_id": run_id, "start_s": start_s, "end_s": end_s, "offsets": fitted,
    }  # fmt: skip
    metadata: CalibratedMetadata = {**meta, "calibration": calibration, "calibrated_from": number}
    with tempfile.TemporaryDirectory(prefix="contactlab-calibrate-") as tmp:
        artifact = save_scripted(module, Path(tmp) / "model.pt", metadata)
        new = registry.log_calibrated(name, number, artifact, calibration)
    return {"model": name, "version": new, "calibrated_on": run_id, "calibrated_from": number}
