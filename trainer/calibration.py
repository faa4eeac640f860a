"""Calibration for a new robot: the offsets a model's inputs need, fitted from a stretch of that
robot's own unlabelled data that the user declares free of contact.

What is fitted is what the representation (``trainer.inputs``) leaves to the robot: the level
of τ_ext, the controller's external-torque estimate, on the channels that keep their level.
Its quiet level should be the same on every arm, yet each arm adds its own sensor and model
offsets; the offset makes the new arm's quiet level the training data's (``quiet_level``,
recorded with the model). τ_J, e and ė levels belong to the pose and the payload, which a held
stretch cannot tell from an offset: no representation here keeps those levels *and* lets a
stretch correct them, so they are never fitted.

A stretch is refused with the reason when it is too short, lies outside the run, or plainly
holds contact or motion (thresholds measured on simulated runs: quiet 3 s stretches stay
within 1.4 Nm of their τ_ext median and 0.8 Nm of τ_J peak-to-peak; contacts and pick-and-place
motion exceed 4 Nm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dataset.schema import CHANNEL_GROUPS, CHANNELS, N_CHANNELS, N_JOINTS

from .errors import CalibrationError
from .inputs import level_channels

CALIBRATED_GROUP = "tau_ext"
MIN_SECONDS = 2.0  # a median over less is too noisy against the estimate's 2-4 Hz noise
CONTACT_NM = 4.0  # τ_ext departing this far from its median: someone touches the arm
MOTION_NM = 4.0  # τ_J spanning this much (τ_ext quiet): the arm moves through poses
QUIET_SAMPLE = 4096  # training windows the quiet level is the median of

_GROUP = {name: CHANNEL_GROUPS[i // N_JOINTS] for i, name in enumerate(CHANNELS)}


@dataclass(frozen=True)
class Stretch:
    """Samples of one run on its grid: ``x`` (n, channels) between ``start_s`` and ``end_s``
    (seconds from the run's first sample)."""

    run_id: str
    start_s: float
    end_s: float
    x: np.ndarray


def calibrated_channels(inputs: str) -> np.ndarray:
    """The channel indices a calibration fits for a model with these ``inputs``."""
    levels = level_channels(inputs)
    return np.array([c for c in levels if _GROUP[CHANNELS[c]] == CALIBRATED_GROUP], dtype=int)


def check_span(start_s: float, end_s: float) -> None:
    """Refuse a stretch too short to calibrate from, before any data is read."""
    if end_s - start_s < MIN_SECONDS:
        raise CalibrationError(
            f"the stretch {start_s:g}-{end_s:g} s is too short: calibration needs at least "
            f"{MIN_SECONDS:g} s of contact-free data"
        )


def choose_stretch(
    run_id: str,
    t_s: np.ndarray,
    x: np.ndarray,
    start_s: float,
    end_s: float,
    rate_hz: float,
) -> Stretch:
    """The samples of ``[start_s, end_s)`` of a run whose samples lie at ``t_s`` (seconds from
    its first sample), refused if too short or outside the run."""
    check_span(start_s, end_s)
    duration = float(t_s[-1]) + 1.0 / rate_hz if len(t_s) else 0.0
    if start_s < 0 or end_s > duration + 1e-9:
        raise CalibrationError(
            f"the stretch {start_s:g}-{end_s:g} s lies outside run {run_id}, "
            f"which holds 0-{duration:.2f} s"
        )
    sel = (t_s >= start_s) & (t_s < end_s)
    if sel.sum() < MIN_SECONDS * rate_hz * 0.9:  # the run has a hole there
        raise CalibrationError(
            f"run {run_id} holds only {sel.sum() / rate_hz:.2f} s of samples in "
            f"{start_s:g}-{end_s:g} s; calibration needs at least {MIN_SECONDS:g} s"
        )
    return Stretch(run_id, start_s, end_s, np.asarray(x[sel], dtype=np.float64))


def check_quiet(stretch: Stretch) -> None:
    """Refuse a stretch that plainly holds contact or motion, naming the channel that shows it."""
    x = stretch.x
    where = f"{stretch.start_s:g}-{stretch.end_s:g} s of run {stretch.run_id}"
    ext = [c for c, name in enumerate(CHANNELS) if _GROUP[name] == "tau_ext"]
    departure = np.abs(x[:, ext] - np.median(x[:, ext], axis=0)).max(axis=0)
    if departure.max() > CONTACT_NM:
        c = ext[int(departure.argmax())]
        raise CalibrationError(
            f"{where} holds contact: {CHANNELS[c]} departs {departure.max():.1f} Nm from its "
            f"level (over {CONTACT_NM:g} Nm); choose a stretch where nothing touches the arm"
        )
    joints = [c for c, name in enumerate(CHANNELS) if _GROUP[name] == "tau_J"]
    span = np.ptp(x[:, joints], axis=0)
    if span.max() > MOTION_NM:
        c = joints[int(span.argmax())]
        raise CalibrationError(
            f"{where} holds motion: {CHANNELS[c]} spans {span.max():.1f} Nm (over "
            f"{MOTION_NM:g} Nm); choose a stretch where the arm holds a pose"
        )


def fit_offset(inputs: str, stretch: Stretch, quiet_level: np.ndarray) -> np.ndarray:
    """(28,) offsets that bring the stretch's median to the training data's quiet level on the
    calibrated channels; zero elsewhere. Refuses a model that has nothing to calibrate."""
    channels = calibrated_channels(inputs)
    if len(channels) == 0:
        raise CalibrationError(
            f"a model with inputs {inputs!r} keeps no τ_ext level: there is nothing to calibrate"
        )
    check_quiet(stretch)
    offset = np.zeros(N_CHANNELS, np.float32)
    offset[channels] = np.median(stretch.x[:, channels], axis=0) - quiet_level[channels]
    return offset


def quiet_level(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(28,) median of each channel over the non-contact windows (class 0) of training data:
    the level a calibration brings a new robot's quiet τ_ext to."""
    quiet = np.flatnonzero(y == 0)
    if len(quiet) == 0:
        return np.zeros(N_CHANNELS, np.float32)
    # Up to QUIET_SAMPLE windows, evenly spread: the median is as good, memory stays flat.
    picked = quiet[np.linspace(0, len(quiet) - 1, min(len(quiet), QUIET_SAMPLE)).astype(int)]
    return np.median(x[picked].reshape(-1, N_CHANNELS), axis=0).astype(np.float32)
