"""Class predictions at stride 1 over a stream, as the event scores need them.

A stream's stride-1 windows overlap in all but one sample. ``stream_classes`` gives the classes
``evaluate.classify`` gives over the same windows (a test compares them on a whole run), with
less work:

* everything runs under ``torch.inference_mode``, in batches copied out of the strided view;
* for one of the paper's three networks behind the plain per-channel normalisation, the layers
  that look along time run once over the stream's samples instead of once per window (28
  times per sample), and only what follows runs per window. Normalisation, convolution and
  ReLU commute with a shift in time, and each pooling is a maximum over a fixed offset, so a
  window's features are a strided slice of the stream's:
  * Conv1DNet: both convolutions and poolings; the dense head runs per window;
  * Conv2DNet: the same along time (the window's rows); along the channels (its columns)
    nothing shifts, so there the layers run as they are;
  * FaceNet: its first dense layer, which over a window's 28 × 28 values is a convolution of
    kernel 28 along time. That saves no arithmetic, only copying each window out.

That shortcut holds only for inputs transformed sample by sample. A model with anything more
in front of its network (an input transform that looks at the whole window, as a window-start
offset does, or any other module or buffer) takes the general path; so does a network built
with other layers than the paper's, and a TorchScript module.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple, TypeGuard, cast

import numpy as np
import torch
from torch import nn

from .inputs import InputTransform
from .networks import Conv1DNet, Conv2DNet, FaceNet
from .networks.base import WINDOW_SAMPLES

if TYPE_CHECKING:
    from .export import Deployable

BATCH = 8192  # windows per forward pass (general path)
# Windows per pass over the stream's samples (shared path): bounds memory. A Conv2DNet's largest
# intermediates are then about 130 MB (its gathered features, and their flattened copy); its
# per-window path holds 1.3 GB at BATCH.
CHUNK = 16384


class _StreamPath(NamedTuple):
    """How one network is run over a stream."""

    fits: Callable[[nn.Module], bool]  # built of the layers the front assumes
    # The shared layers: from the stream's standardised samples (n + 27, channels), the
    # features of its n windows as the network's Flatten orders them (n, features).
    front: Callable[[nn.Module, torch.Tensor, int], torch.Tensor]
    rest: Callable[[nn.Module], nn.Module]  # what then runs per window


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
    calibrated or not), per-channel normalisation, one of the paper's networks built with the
    paper's layers, and a classifier (see the module's docstring)."""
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
    if model.mean.dim() != 1 or model.std.dim() != 1:
        return False
    path = _PATHS.get(type(model.embedder))
    return path is not None and path.fits(model.embedder)


def _is(layer: nn.Module, kind: type[nn.Module]) -> bool:
    """``layer`` is a ``kind`` as torch defines it: not a subclass, and no hooks. The fronts
    call the functions (``relu``, ``conv1d``, ...) with the layer's weights, so anything that
    changes a layer's forward would be skipped there."""
    hooks = (layer._forward_hooks, layer._forward_pre_hooks)
    return type(layer) is kind and not any(hooks)


def _plain(layer: nn.Module, kind: type[nn.Module], dims: int) -> bool:
    """A ``kind`` layer, and if a convolution, of stride 1, no padding, no dilation, one
    group; if a pooling, one that halves (kernel 2, stride 2, no padding, rounding down)."""

    def each(value: object) -> tuple[object, ...]:
        return value if isinstance(value, tuple) else (value,) * dims

    if not _is(layer, kind):
        return False
    if isinstance(layer, nn.ReLU):
        return True
    if isinstance(layer, nn.Conv1d | nn.Conv2d):
        return (
            each(layer.stride) == (1,) * dims and each(layer.padding) == (0,) * dims
            and each(layer.dilation) == (1,) * dims and layer.groups == 1
        )  # fmt: skip
    pool = cast(nn.MaxPool1d | nn.MaxPool2d, layer)
    return (
        each(pool.kernel_size) == (2,) * dims and each(pool.stride) == (2,) * dims
        and each(pool.padding) == (0,) * dims and each(pool.dilation) == (1,) * dims
        and not pool.ceil_mode
    )  # fmt: skip


def _convolutional(net: nn.Module, conv: type[nn.Module], pool: type[nn.Module]) -> bool:
    """Convolution, ReLU, halving pooling, twice, then a head that starts by flattening."""
    layers = list(cast(nn.Sequential, net.features))
    kinds: tuple[type[nn.Module], ...] = (conv, nn.ReLU, pool) * 2
    dims = 1 if conv is nn.Conv1d else 2
    return (
        len(layers) == len(kinds)
        and all(_plain(layer, kind, dims) for layer, kind in zip(layers, kinds, strict=True))
        and _is(cast(nn.Sequential, net.head)[0], nn.Flatten)
    )


def _dense(net: nn.Module) -> bool:
    layers = cast(nn.Sequential, net.layers)
    return _is(layers[0], nn.Flatten) and _is(layers[1], nn.Linear)


def _pooled_length(k1: int, k2: int) -> int:
    """Positions along time after convolution (k1), halving, convolution (k2), halving."""
    return ((WINDOW_SAMPLES - k1 + 1) // 2 - k2 + 1) // 2


def _conv1d_front(net: nn.Module, z: torch.Tensor, n: int) -> torch.Tensor:
    conv1, _, _, conv2, _, _ = cast(nn.Sequential, net.features)
    w2, b2 = cast(nn.Conv1d, conv2).weight, cast(nn.Conv1d, conv2).bias
    relu = nn.functional.relu
    r1 = relu(conv1(z.T.unsqueeze(0)))  # (1, filters, time)
    m1 = torch.maximum(r1[..., :-1], r1[..., 1:])  # the first pooling, at every offset
    # The second convolution sees every other pooled value: dilation 2 over m1.
    r2 = relu(nn.functional.conv1d(m1, w2, b2, dilation=2))
    m2 = torch.maximum(r2[..., :-2], r2[..., 2:])[0]  # (filters, time)
    # Window s's features after the second pooling sit at s, s + 4, s + 8, ... of the stream's.
    k1, k2 = cast(nn.Conv1d, conv1).kernel_size[0], cast(nn.Conv1d, conv2).kernel_size[0]
    at = torch.arange(n)[:, None] + 4 * torch.arange(_pooled_length(k1, k2))[None, :]
    return m2[:, at].permute(1, 0, 2).reshape(n, -1)  # as Flatten orders (filter, time)


def _conv2d_front(net: nn.Module, z: torch.Tensor, n: int) -> torch.Tensor:
    """As Conv1DNet's along time (rows); along the channels (columns) as in the window."""
    conv1, _, _, conv2, _, _ = cast(nn.Sequential, net.features)
    w2, b2 = cast(nn.Conv2d, conv2).weight, cast(nn.Conv2d, conv2).bias
    relu, columns = nn.functional.relu, nn.functional.max_pool2d
    r1 = relu(conv1(z[None, None]))  # (1, filters, time, columns)
    m1 = columns(torch.maximum(r1[:, :, :-1], r1[:, :, 1:]), (1, 2))
    r2 = relu(nn.functional.conv2d(m1, w2, b2, dilation=(2, 1)))
    m2 = columns(torch.maximum(r2[:, :, :-2], r2[:, :, 2:]), (1, 2))[0]
    k1, k2 = cast(nn.Conv2d, conv1).kernel_size[0], cast(nn.Conv2d, conv2).kernel_size[0]
    at = torch.arange(n)[:, None] + 4 * torch.arange(_pooled_length(k1, k2))[None, :]
    # (filters, n, rows, columns) → (n, ...), as Flatten orders (filter, row, column)
    return m2[:, at].permute(1, 0, 2, 3).reshape(n, -1)


def _facenet_front(net: nn.Module, z: torch.Tensor, n: int) -> torch.Tensor:
    """The first dense layer as a convolution along time: Flatten orders a window (time,
    channel), so its weight row is a (time, channel) kernel."""
    first = cast(nn.Linear, cast(nn.Sequential, net.layers)[1])
    kernel = first.weight.view(first.out_features, WINDOW_SAMPLES, -1).transpose(1, 2)
    out = nn.functional.conv1d(z.T.unsqueeze(0), kernel, first.bias)  # (1, units, n)
    return out[0].T  # n + 27 samples, kernel 28: one column per window


def _head_past_flatten(net: nn.Module) -> nn.Module:
    return cast(nn.Sequential, net.head)[1:]


def _layers_past_first(net: nn.Module) -> nn.Module:
    return cast(nn.Sequential, net.layers)[2:]


_PATHS: dict[type[nn.Module], _StreamPath] = {
    Conv1DNet: _StreamPath(
        lambda net: _convolutional(net, nn.Conv1d, nn.MaxPool1d), _conv1d_front, _head_past_flatten
    ),
    Conv2DNet: _StreamPath(
        lambda net: _convolutional(net, nn.Conv2d, nn.MaxPool2d), _conv2d_front, _head_past_flatten
    ),
    FaceNet: _StreamPath(_dense, _facenet_front, _layers_past_first),
}


def _general(model: Deployable | torch.jit.ScriptModule, x: np.ndarray) -> np.ndarray:
    parts = [
        model(torch.from_numpy(np.array(x[i : i + BATCH], dtype=np.float32))).numpy()
        for i in range(0, len(x), BATCH)
    ]
    return np.concatenate(parts) if parts else np.empty((0, 0), dtype=np.float32)


def _shared(model: Deployable, x: np.ndarray) -> np.ndarray:
    net = model.embedder
    path = _PATHS[type(net)]
    rest = path.rest(net)
    span = WINDOW_SAMPLES - 1
    # The stream's samples: the first window, then the newest sample of each next one.
    samples = np.concatenate([x[0], x[1:, -1]])
    offset = cast(InputTransform, model.inputs).offset  # raw inputs: 0, or a calibration
    parts = []
    for lo in range(0, len(x), CHUNK):
        n = min(len(x), lo + CHUNK) - lo
        part = torch.from_numpy(np.array(samples[lo : lo + n + span], dtype=np.float32))
        z = (part - offset - model.mean) / model.std  # (time, channels)
        logits = model.classifier(rest(path.front(net, z, n)))
        parts.append(torch.softmax(logits, dim=1).numpy())
    return np.concatenate(parts) if parts else np.empty((0, 0), dtype=np.float32)
