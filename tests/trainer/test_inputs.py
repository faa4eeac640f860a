"""Input representations inside the artifacts: TorchScript, ONNX and pyfunc all apply the
representation (and a calibration's offsets) themselves, as the trainer's numpy twin does."""

from __future__ import annotations

import mlflow
import numpy as np
import onnxruntime as ort
import pytest
import torch

from api.services.training import registry_for
from dataset.schema import CHANNELS, N_CHANNELS
from trainer.calibrated import calibrate
from trainer.data import load_windows
from trainer.errors import TrainerError
from trainer.export import load
from trainer.inputs import InputTransform, relative_mask, represent
from trainer.vocabulary import INPUTS


def test_each_representation_takes_the_window_start_from_the_channels_it_names():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5, 28, N_CHANNELS)).astype(np.float32)
    ext = [i for i, name in enumerate(CHANNELS) if name.startswith("tau_ext")]
    rest = [i for i in range(N_CHANNELS) if i not in ext]
    np.testing.assert_array_equal(represent("raw", x), x)
    np.testing.assert_allclose(represent("delta", x), x - x[:, :1, :])
    mixed = represent("delta_ext", x)
    np.testing.assert_allclose(mixed[..., rest], x[..., rest] - x[:, :1, rest])
    np.testing.assert_array_equal(mixed[..., ext], x[..., ext])
    offset = rng.normal(size=N_CHANNELS).astype(np.float32)
    for inputs in INPUTS:  # the module and its numpy twin agree, offsets included
        module = InputTransform(inputs, offset)
        expected = represent(inputs, x, offset)
        np.testing.assert_allclose(module(torch.from_numpy(x)).numpy(), expected, atol=1e-6)
    with pytest.raises(TrainerError, match="unknown inputs 'level'; choose raw, delta, delta_ext"):
        relative_mask("level")


def _reference(module, inputs: str, offset: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The trainer's scoring path by hand: numpy representation, standardisation, network."""
    z = (represent(inputs, x, offset) - module.mean.numpy()) / module.std.numpy()
    with torch.no_grad():
        logits = module.classifier(module.embedder(torch.from_numpy(z.astype(np.float32))))
    return torch.softmax(logits, dim=1).numpy()


@pytest.mark.parametrize("calibrated", [False, True])
def test_all_three_artifacts_apply_the_representation_to_raw_windows(calibratable, calibrated):
    ws, trained, quiet_run = calibratable
    registry = registry_for(ws.settings)
    name, version = trained["model"], trained["version"]
    if calibrated:
        version = calibrate(ws.tables, registry, name, version, quiet_run)["version"]
    module, meta = load(registry.artifact(name, version))
    assert meta["inputs"] == "delta_ext"
    row = next(r for r in registry.versions(name) if r["version"] == version)
    assert row["recipe"]["inputs"] == "delta_ext"  # recorded in MLflow with the run
    offset = module.inputs.offset.numpy()
    assert bool(np.any(offset != 0)) == calibrated  # a calibration set τ_ext offsets
    x = load_windows(ws.tables, "target", 1, None, "3class").x[:64]  # raw windows
    expected = _reference(module, "delta_ext", offset, x)
    with torch.no_grad():
        scripted = module(torch.from_numpy(x)).numpy()
    session = ort.InferenceSession(
        str(registry.artifact(name, version, "onnx")), providers=["CPUExecutionProvider"]
    )
    onnx_probs = session.run(None, {"windows": x.reshape(len(x), -1)})[0]
    frame = mlflow.pyfunc.load_model(f"models:/{name}/{version}").predict(x.reshape(len(x), -1))
    pyfunc_probs = frame[list(meta["classes"])].to_numpy()
    for probs in (scripted, onnx_probs, pyfunc_probs):
        np.testing.assert_allclose(probs, expected, rtol=0, atol=1e-5)
    # and not what the network gives the raw windows unrepresented
    assert np.abs(_reference(module, "raw", np.zeros(N_CHANNELS), x) - expected).max() > 1e-3


def test_the_recipe_carries_inputs_over_http_and_in_retrain_policies():
    from pydantic import ValidationError

    from api.http.schemas import RetrainPolicyUpdate, TrainingRequest
    from api.jobs.requests import TrainJob

    body = TrainingRequest(dataset="panda", inputs="delta")
    job = TrainJob("panda", 1, body.model_dump(include={"arch", "inputs"}))
    assert job.config().inputs == "delta"
    assert TrainJob.from_params(job.params()).config().inputs == "delta"
    with pytest.raises(ValidationError, match="'raw', 'delta' or 'delta_ext'"):
        TrainingRequest(dataset="panda", inputs="level")
    assert RetrainPolicyUpdate(inputs="delta_ext").inputs == "delta_ext"
    with pytest.raises(TrainerError, match="unknown inputs 'level'"):
        TrainJob("panda", 1, {"inputs": "level"}).config()
