"""The deployable artifact: one TorchScript file holding the input representation
(``trainer.inputs``, with any calibration), normalisation, network and classifier.

``torch.jit.load(path)(x)`` with x a (batch, 28, 28) float tensor of raw windows gives class
probabilities,
without contactlab installed; ``.embed(x)`` gives the 64-d embeddings. The file's extra entry
``contactlab.json`` names the classes, the recipe and the window layout.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from .inputs import InputTransform
from .records import ModelMetadata

META = "contactlab.json"


class Deployable(nn.Module):
    # The buffers, declared for mypy (a Module's attributes are untyped to it). Only for mypy:
    # TorchScript cannot resolve string annotations on a class; it infers buffers' types.
    if TYPE_CHECKING:
        mean: torch.Tensor
        std: torch.Tensor

    def __init__(
        self,
        embedder: nn.Module,
        classifier: nn.Module,
        mean: np.ndarray,
        std: np.ndarray,
        inputs: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.inputs = inputs if inputs is not None else InputTransform("raw")
        self.embedder = embedder
        self.classifier = classifier
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))

    @torch.jit.export
    def embed(self, x: torch.Tensor) -> torch.Tensor:
        embedding: torch.Tensor = self.embedder((self.inputs(x) - self.mean) / self.std)
        return embedding

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.classifier(self.embed(x)), dim=1)


def export(model: Deployable, path: Path, metadata: Mapping[str, object]) -> Path:
    scripted = torch.jit.script(model.cpu().eval())
    torch.jit.save(scripted, str(path), _extra_files={META: json.dumps(metadata, sort_keys=True)})
    return path


def load(path: Path) -> tuple[torch.jit.ScriptModule, ModelMetadata]:
    """The scripted model and what its file says about itself (a file from before a field
    existed lacks it)."""
    extra = {META: ""}
    module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    metadata: ModelMetadata = json.loads(extra[META] or "{}")
    return module.eval(), metadata


# ONNX beside TorchScript, for robot-side runtimes (ONNX Runtime from C++). The ONNX file is
# made from the TorchScript file itself, so both are one program: representation,
# normalisation, network and classifier. Its input is ``windows`` (n, 784) float32 raw windows,
# each row-major (time, channel) as over HTTP; its outputs are ``probabilities`` (n, classes)
# and ``embeddings`` (n, 64). The metadata_props hold the classes, window spec, channels and
# layout, and ``contactlab.json``.
ONNX_OPSET = 17


class _FlatWindows(nn.Module):
    """(n, samples × channels) rows → (probabilities, embeddings) of a scripted Deployable."""

    def __init__(self, deployable: torch.jit.ScriptModule, samples: int, channels: int) -> None:
        super().__init__()
        self.deployable = deployable
        self.samples = samples
        self.channels = channels

    def forward(self, windows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = windows.reshape(windows.shape[0], self.samples, self.channels)
        embeddings = self.deployable.embed(x)
        return torch.softmax(self.deployable.classifier(embeddings), dim=1), embeddings


def export_onnx(torchscript: Path, path: Path) -> Path:
    """Write the ONNX twin of a TorchScript deployable (see above); dynamic batch axis."""
    import warnings

    import onnx

    from dataset.schema import CHANNELS

    module, meta = load(torchscript)
    channels = int(module.mean.numel())
    samples = int(meta["window"]["samples"])
    flat = torch.jit.script(_FlatWindows(module, samples, channels))
    with warnings.catch_warnings():
        # torch.export (the new exporter) cannot take a ScriptModule; the TorchScript-based
        # exporter can, and is deprecated but kept in torch 2.x (pinned below 2.15).
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            flat,
            (torch.zeros(2, samples * channels),),
            str(path),
            dynamo=False,
            input_names=["windows"],
            output_names=["probabilities", "embeddings"],
            dynamic_axes={name: {0: "n"} for name in ("windows", "probabilities", "embeddings")},
            opset_version=ONNX_OPSET,
        )
    model = onnx.load(str(path))
    props = {
        META: json.dumps(meta, sort_keys=True),
        "contactlab.classes": json.dumps(meta["classes"]),
        "contactlab.window": json.dumps(meta["window"], sort_keys=True),
        "contactlab.channels": json.dumps(list(CHANNELS)),
        "contactlab.layout": f"row-major (time {samples}, channel {channels})",
    }
    onnx.helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def save_scripted(
    module: torch.jit.ScriptModule, path: Path, metadata: Mapping[str, object]
) -> Path:
    """Save an already scripted deployable (e.g. a loaded one, recalibrated) with ``metadata``."""
    torch.jit.save(module, str(path), _extra_files={META: json.dumps(metadata, sort_keys=True)})
    return path
