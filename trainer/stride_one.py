"""Class predictions at stride 1 over a stream, as the event scores need them.

A stream's stride-1 windows overlap in all but one sample. ``stream_classes`` gives the classes
``evaluate.classify`` gives over the same windows (a test compares them on a whole run), with
less work:

* everything runs under ``torch.inference_mode``, in batches copied out of the strided view;
* for a Conv1DNet behind the plain per-channel normalisation, the convolutions, ReLUs and
  poolings run once over the stream's samples instead of once per window (28 times per
  sample): a window's convolutional features are a strided slice of the stream's, because
  normalisation, convolution and ReLU commute with a shift in time and each pooling is a
  maximum over a fixed offset. Only the dense head and the classifier run per window.

That shortcut holds only for inputs transformed sample by sample. A model with anything more
in front of its network (an input transform that looks at the whole window, as a window-start
offset does, or any other module or buffer) takes the general path; so does any network but
Conv1DNet, and a TorchScript module.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeGuard, cast

import numpy as np
import torch
from torch import nn

from .inputs import InputTransform
from .networks import Conv1DNet
from .networks.base import WINDOW_SAMPLES

if TYPE_CHECKING:
    from .export import Deployable

BATCH = 8192  # windows per forward pass (general path)
CHUNK = 16384  # windows per pass over the stream's samples (shared path): bounds memory


def stream_classes(model: Deployable | torch.jit.ScriptModule, x: np.ndarray) -> np.ndarray:
    """The class of each stride-1 window ``x[i]`` (n, samples, channels), where window i + 1
    is window i moved on by one sample (an ``events.Stream``'s ``x``)."""
    if len(x) == 0:
        return np.empty(0, dtype=np.int64)
    classes: np.ndarray = stream_probabilities(model, x).argmax(axis=1)
    return classes


def stream_probabilities(model: Deployable | torch.jit.ScriptModule, x: np.ndarray) -> np.ndarray:
    """The class probabilities (n, classes) of stride-1 windows, as ``stream_classes``."""
    with torch.inference_mode():
        if shares_convolutions(model) and len(x):
            return _shared(model, x)
        return _general(model, x)


def shares_convolutions(model: object) -> TypeGuard[Deployable]:
    """Whether ``model`` is a Deployable that is only a per-sample input offset (raw inputs,
    calibrated or not), per-channel normalisation, a Conv1DNet of the paper's layers and a
    classifier (see the module's docstring)."""
    from .export import Deployable

    if type(model) is not Deployable:  # a subclass may transform its inputs in embed()
        return False
    if {name for name, _ in model.named_children()} != {"inputs", "embedder", "classifier"}:
        return False
    # The input transform keeps the shortcut only while it is a per-sample offset: a channel
    # taken relative to its window's start differs from window to window.
    if type(model.inputs) is not InputTransform or bool(model.inputs.relative.any()):
        return False
    if {name for name, _ in model.named_buffers(recurse=False)} != {"mean", "std"}:
        return False
    net = model.embedder
    if type(net) is not Conv1DNet or len(net.features) != 6 or model.mean.dim() != 1:
        return False
    conv1, relu1, pool1, conv2, relu2, pool2 = net.features
    plain_conv = all(
        isinstance(c, nn.Conv1d)
        and c.stride == (1,) and c.padding == (0,) and c.dilation == (1,) and c.groups == 1
        for c in (conv1, conv2)
    )  # fmt: skip
    halving = all(
        isinstance(p, nn.MaxPool1d)
        and p.kernel_size in (2, (2,)) and p.stride in (2, (2,)) and p.padding in (0, (0,))
        and p.dilation in (1, (1,)) and not p.ceil_mode
        for p in (pool1, pool2)
    )  # fmt: skip
    relus = isinstance(relu1, nn.ReLU) and isinstance(relu2, nn.ReLU)
    return bool(plain_conv and halving and relus and isinstance(net.head[0], nn.Flatten))


def _head(net: nn.Module) -> nn.Sequential:
    return cast(nn.Sequential, net.head)


def _general(model: Deployable | torch.jit.ScriptModule, x: np.ndarray) -> np.ndarray:
    parts = [
        model(torch.from_numpy(np.array(x[i : i + BATCH], dtype=np.float32))).numpy()
        for i in range(0, len(x), BATCH)
    ]
    return np.concatenate(parts) if parts else np.empty((0, 0), dtype=np.float32)


def _shared(model: Deployable, x: np.ndarray) -> np.ndarray:
    net = model.embedder
    features = cast(nn.Sequential, net.features)
    conv1, conv2 = cast(nn.Conv1d, features[0]), cast(nn.Conv1d, features[3])
    k1, k2 = conv1.kernel_size[0], conv2.kernel_size[0]
    span = WINDOW_SAMPLES - 1
    # The stream's samples: the first window, then the newest sample of each next one.
    samples = np.concatenate([x[0], x[1:, -1]])
    # Window s's features after the second pooling sit at s, s + 4, s + 8, ... of the stream's.
    length = ((WINDOW_SAMPLES - k1 + 1) // 2 - k2 + 1) // 2
    offsets = 4 * torch.arange(length)
    relu = nn.functional.relu
    parts = []
    for lo in range(0, len(x), CHUNK):
        n = min(len(x), lo + CHUNK) - lo
        part = torch.from_numpy(np.array(samples[lo : lo + n + span], dtype=np.float32))
        offset = cast(InputTransform, model.inputs).offset  # raw inputs: 0, or a calibration
        z = ((part - offset - model.mean) / model.std).T.unsqueeze(0)  # (1, channels, time)
        r1 = relu(conv1(z))
        m1 = torch.maximum(r1[..., :-1], r1[..., 1:])  # the first pooling, at every offset
        # The second convolution sees every other pooled value: dilation 2 over m1.
        r2 = relu(nn.functional.conv1d(m1, conv2.weight, conv2.bias, dilation=2))
        m2 = torch.maximum(r2[..., :-2], r2[..., 2:])[0]  # (filters, time)
        at = torch.arange(n)[:, None] + offsets[None, :]  # (n, length)
        flat = m2[:, at].permute(1, 0, 2).reshape(n, -1)  # as Flatten orders (filter, time)
        logits = model.classifier(_head(net)[1:](flat))
        parts.append(torch.softmax(logits, dim=1).numpy())
    return np.concatenate(parts) if parts else np.empty((0, 0), dtype=np.float32)
