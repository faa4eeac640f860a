"""The deployable artifact: one TorchScript file holding normalisation, network, classifier.

``torch.jit.load(path)(x)`` with x a (batch, 28, 28) float tensor gives class probabilities,
without contactlab installed; ``.embed(x)`` gives the 64-d embeddings. The file's extra entry
``contactlab.json`` names the classes, the recipe and the window layout.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn

META = "contactlab.json"


class Deployable(nn.Module):
    def __init__(self, embedder: nn.Module, classifier: nn.Module, mean, std) -> None:
        super().__init__()
        self.embedder = embedder
        self.classifier = classifier
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))

    @torch.jit.export
    def embed(self, x: torch.Tensor) -> torch.Tensor:
        return self.embedder((x - self.mean) / self.std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.classifier(self.embed(x)), dim=1)


def export(model: Deployable, path: Path, metadata: dict) -> Path:
    scripted = torch.jit.script(model.cpu().eval())
    torch.jit.save(scripted, str(path), _extra_files={META: json.dumps(metadata, sort_keys=True)})
    return path


def load(path: Path) -> tuple[torch.jit.ScriptModule, dict]:
    extra = {META: ""}
    module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    return module.eval(), json.loads(extra[META] or "{}")
