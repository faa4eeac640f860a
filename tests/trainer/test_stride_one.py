"""Stride-1 scoring: the shared path gives what the per-window path gives, for each of the
paper's networks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from api.services.settings import Settings
from api.services.training import labels_of_version
from api.services.workspace import Workspace
from trainer.corpus import load_corpus
from trainer.data import load_windows
from trainer.evaluate import classify
from trainer.events import EventCounts, score_stream
from trainer.export import Deployable
from trainer.stride_one import shares_convolutions, stream_classes, stream_probabilities
from trainer.train import TrainConfig, train

from .simulated import build_source_and_target

CLASSES = ("non_contact", "intentional", "collision")


@pytest.fixture(scope="module")
def source_and_target(tmp_path_factory):
    """Three source runs' training windows, and the target run's stride-1 streams with its
    labels."""
    root = tmp_path_factory.mktemp("stride-one")
    ws = Workspace(Settings(data_dir=root / "data"))
    build_source_and_target(ws, root, 12.0)
    data = load_windows(ws.tables, "source", 1, "train", "3class")
    corpus = load_corpus(ws.tables, "target", 1, "3class", labels_of_version(ws, "target", 1))
    ws.close()
    return data, corpus


@pytest.fixture(scope="module")
def trained(source_and_target):
    """A model of ``arch`` (+ CE, trained briefly on the source runs), trained once."""
    data, _ = source_and_target
    models: dict[str, Deployable] = {}

    def of(arch: str) -> Deployable:
        if arch not in models:
            config = TrainConfig(arch=arch, objective="ce", epochs=2, seed=0, min_epochs=1)
            models[arch] = train(config, data, CLASSES).model
        return models[arch]

    return of


@pytest.fixture(scope="module", params=["conv1d", "conv2d", "facenet"])
def each_network(request, source_and_target, trained):
    """A model of each network and the target run's streams."""
    return source_and_target[1], trained(request.param)


@pytest.fixture(scope="module")
def run_and_model(source_and_target, trained):
    """A Conv1DNet + CE model (each_network's) and the target run's streams."""
    return source_and_target[1], trained("conv1d")


class ClippedReLU(torch.nn.ReLU):  # a ReLU by type, another function by its forward
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x).clamp(max=0.05)


def test_a_layer_that_computes_otherwise_takes_the_per_window_path(each_network):
    """The shortcut calls relu, conv and linear with the layers' weights, so a layer subclass
    or a hook would be skipped there: such a network is scored window by window."""
    import copy

    corpus, model = each_network
    stream = max(corpus.streams[corpus.runs[0]], key=lambda s: len(s.x))
    changed = copy.deepcopy(model)
    net = changed.embedder
    if hasattr(net, "features"):  # the convolutional networks: their first ReLU
        net.features[1] = ClippedReLU()
    else:  # FaceNet: its first dense layer, scaled by a hook
        net.layers[1].register_forward_hook(lambda _module, _args, out: 3 * out)
    assert not shares_convolutions(changed)
    reference = classify(changed, stream.x)
    assert (reference != classify(model, stream.x)).any()  # the change matters
    np.testing.assert_array_equal(stream_classes(changed, stream.x), reference)


def test_shared_layers_give_the_per_window_classes_on_a_whole_run(each_network):
    corpus, model = each_network
    assert shares_convolutions(model)
    (run,) = corpus.runs
    streams = corpus.streams[run]
    assert sum(len(s.x) for s in streams) > 2000  # the whole 12 s run, at stride 1
    before, after = EventCounts(), EventCounts()
    every = []
    for stream in streams:
        old = classify(model, stream.x)
        new = stream_classes(model, stream.x)
        np.testing.assert_array_equal(new, old)
        every.append(new)
        with torch.no_grad():
            reference = model(torch.from_numpy(np.array(stream.x[:500]))).numpy()
        np.testing.assert_allclose(stream_probabilities(model, stream.x)[:500], reference,
                                   rtol=0, atol=1e-6)  # fmt: skip
        intervals = corpus.intervals[run]
        before.add(score_stream(stream, old, intervals, corpus.period_ns))
        after.add(score_stream(stream, new, intervals, corpus.period_ns))
    assert after == before
    assert len(np.unique(np.concatenate(every))) > 1  # a model that tells classes apart


def test_a_window_chunk_boundary_changes_nothing(each_network, monkeypatch):
    from trainer import stride_one

    corpus, model = each_network
    stream = max(corpus.streams[corpus.runs[0]], key=lambda s: len(s.x))
    whole = stream_probabilities(model, stream.x)
    monkeypatch.setattr(stride_one, "CHUNK", 97)  # many chunks, none aligned with the pooling
    chunked = stream_probabilities(model, stream.x)
    # Other shapes may sum in another order: the last bit may differ, never the class.
    np.testing.assert_allclose(chunked, whole, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(chunked.argmax(axis=1), classify(model, stream.x))


def test_a_model_with_more_in_front_of_its_network_takes_the_per_window_path(run_and_model):
    corpus, model = run_and_model
    stream = corpus.streams[corpus.runs[0]][0]

    class WindowStartOffset(Deployable):  # an input transform that looks at the window
        def embed(self, x: torch.Tensor) -> torch.Tensor:
            return super().embed(x - x[:, :1])

    shifted = WindowStartOffset(model.embedder, model.classifier, model.mean, model.std)
    assert not shares_convolutions(shifted)
    np.testing.assert_array_equal(stream_classes(shifted, stream.x), classify(shifted, stream.x))
    extra = Deployable(model.embedder, model.classifier, model.mean, model.std)
    extra.register_buffer("offset", torch.zeros(28))  # unknown to the shortcut: not taken
    assert not shares_convolutions(extra)
    assert stream_classes(model, stream.x[:0]).shape == (0,)  # nothing to score
    scripted = torch.jit.script(model)
    assert not shares_convolutions(scripted)
    np.testing.assert_array_equal(stream_classes(scripted, stream.x), classify(model, stream.x))


def test_a_calibration_offset_keeps_the_shortcut_and_a_relative_input_does_not(run_and_model):
    """Every trained model carries its input transform: raw inputs less a calibration offset
    are still per sample (shortcut, same classes); ``delta`` looks at the window (general)."""
    from trainer.inputs import InputTransform

    corpus, model = run_and_model
    stream = max(corpus.streams[corpus.runs[0]], key=lambda s: len(s.x))
    offset = np.linspace(-3.0, 3.0, 28, dtype=np.float32)
    calibrated = Deployable(model.embedder, model.classifier, model.mean, model.std,
                            InputTransform("raw", offset))  # fmt: skip
    assert shares_convolutions(calibrated)
    with torch.no_grad():
        reference = calibrated(torch.from_numpy(np.array(stream.x))).numpy()
    np.testing.assert_allclose(stream_probabilities(calibrated, stream.x), reference,
                               rtol=0, atol=1e-6)  # fmt: skip
    np.testing.assert_array_equal(stream_classes(calibrated, stream.x), reference.argmax(axis=1))
    assert (reference.argmax(axis=1) != classify(model, stream.x)).any()  # the offset matters
    relative = Deployable(model.embedder, model.classifier, model.mean, model.std,
                          InputTransform("delta"))  # fmt: skip
    assert not shares_convolutions(relative)
    np.testing.assert_array_equal(stream_classes(relative, stream.x), classify(relative, stream.x))
