"""Input representations: what the network sees of a raw window, applied inside the model.

A deployed model takes raw windows (time, channel) and applies its representation itself, as
the first module of the TorchScript (hence the ONNX and pyfunc) artifact: nobody downstream
has to know it. Each representation is two per-channel vectors:

- ``offset``, subtracted from every sample: a calibration (``contactlab calibrate``) fits it
  from a stretch of the new robot's contact-free data; zero until then;
- ``relative``, 1 where a channel loses its value at the window's start (what a pose, a
  payload or a sensor offset adds to it), 0 where it keeps its level.

``raw`` is every channel as recorded. ``delta`` takes every channel less its window-start
value. ``delta_ext`` does so for τ_J, e and ė, while τ_ext — already the controller's estimate
of the external torque, near zero without contact — keeps its level less the calibration
offset, so a contact held through a whole window still shows (README, "Inputs that travel").
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from dataset.schema import CHANNEL_GROUPS, N_CHANNELS, N_JOINTS

from .errors import TrainerError
from .vocabulary import INPUTS

# Per representation, the channel groups that lose their window-start value.
RELATIVE_GROUPS: dict[str, tuple[str, ...]] = {
    "raw": (),
    "delta": CHANNEL_GROUPS,
    "delta_ext": tuple(g for g in CHANNEL_GROUPS if g != "tau_ext"),
}
assert tuple(RELATIVE_GROUPS) == INPUTS  # one entry per name of the vocabulary


def relative_mask(inputs: str) -> np.ndarray:
    """(28,) float32: 1 for the channels that ``inputs`` takes less their window-start value."""
    if inputs not in RELATIVE_GROUPS:
        raise TrainerError(f"unknown inputs {inputs!r}; choose {', '.join(INPUTS)}")
    groups = RELATIVE_GROUPS[inputs]
    return np.repeat([g in groups for g in CHANNEL_GROUPS], N_JOINTS).astype(np.float32)


def level_channels(inputs: str) -> np.ndarray:
    """The channel indices whose level the network sees (the ones a calibration offsets)."""
    return np.flatnonzero(relative_mask(inputs) == 0)


def represent(
    inputs: str, x: np.ndarray, offset: np.ndarray | None = None, out: np.ndarray | None = None
) -> np.ndarray:
    """The representation of windows ``x`` (n, time, channel), into ``out`` (which may be
    ``x`` itself) or a new float32 array: the numpy twin of ``InputTransform``, with which the
    trainer scores (a test holds the two equal)."""
    mask = relative_mask(inputs)
    if out is None:
        out = np.array(x, dtype=np.float32)
    elif out is not x:
        out[...] = x
    if offset is not None:
        out -= offset.astype(np.float32)
    if mask.any():
        out -= mask * out[:, :1, :]
    return out


class InputTransform(nn.Module):
    """Raw windows (n, time, channel) → the representation, as a module of the artifact."""

    if TYPE_CHECKING:  # buffers, for mypy only (TorchScript infers them; see export.Deployable)
        offset: torch.Tensor
        relative: torch.Tensor

    def __init__(self, inputs: str, offset: np.ndarray | None = None) -> None:
        super().__init__()
        offset = np.zeros(N_CHANNELS, np.float32) if offset is None else offset
        self.register_buffer("relative", torch.from_numpy(relative_mask(inputs)))
        self.register_buffer("offset", torch.as_tensor(offset, dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x - self.offset
        return x - self.relative * x[:, :1, :]
