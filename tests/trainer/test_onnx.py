"""The ONNX twin of the deployable: same probabilities as TorchScript, self-describing."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import onnxruntime as ort
import pytest
import torch

from api.services.training import registry_for
from dataset.versions import get_manifest
from trainer.data import classes_for, load_windows
from trainer.errors import TrainerError, UnknownModelError
from trainer.export import load

# Run in a fresh interpreter (-I: no PYTHONPATH, no site dir of the user) with only numpy and
# onnxruntime, as a robot-side Python would: the class names come from the file itself.
SCRIPT = """
import json, sys, numpy as np, onnxruntime as ort
session = ort.InferenceSession(sys.argv[1], providers=["CPUExecutionProvider"])
x = np.load(sys.argv[2])
meta = session.get_modelmeta().custom_metadata_map
out = {"classes": json.loads(meta["contactlab.classes"]),
       "window": json.loads(meta["contactlab.window"]),
       "input_shape": session.get_inputs()[0].shape,
       "outputs": [o.name for o in session.get_outputs()]}
for n in (1, 37):
    probs, embeddings = session.run(None, {"windows": x[:n]})
    out[n] = {"probabilities": probs.tolist(), "embeddings": embeddings.tolist()}
print(json.dumps(out))
"""


def test_onnx_matches_torchscript_in_a_fresh_interpreter(registered, tmp_path):
    ws, trained = registered
    registry = registry_for(ws.settings)
    onnx_path = registry.artifact(trained["model"], trained["version"], "onnx")
    module, _ = load(registry.artifact(trained["model"], trained["version"]))
    windows = load_windows(ws.tables, "source", 1, "test", "3class")
    assert len(windows) >= 37
    x = windows.x[:37]
    np.save(tmp_path / "x.npy", x.reshape(37, -1))  # (n, 784) rows, as over HTTP
    out = subprocess.run(
        [sys.executable, "-I", "-c", SCRIPT, str(onnx_path), str(tmp_path / "x.npy")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    result = json.loads(out.strip().splitlines()[-1])
    assert result["classes"] == list(classes_for("3class"))
    assert result["window"] == get_manifest(ws.tables, "source", 1)["window"]
    assert result["input_shape"] == ["n", 784]  # a dynamic batch axis
    assert result["outputs"] == ["probabilities", "embeddings"]
    with torch.no_grad():
        expected = module(torch.from_numpy(x)).numpy()
        embeddings = module.embed(torch.from_numpy(x)).numpy()
    for n in ("1", "37"):
        k = int(n)
        np.testing.assert_allclose(result[n]["probabilities"], expected[:k], rtol=0, atol=1e-5)
        np.testing.assert_allclose(result[n]["embeddings"], embeddings[:k], rtol=0, atol=1e-4)


def test_onnx_file_declares_opset_and_metadata(registered):
    import onnx

    ws, trained = registered
    model = onnx.load(
        str(registry_for(ws.settings).artifact(trained["model"], trained["version"], "onnx"))
    )
    assert max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx")) >= 17
    props = {p.key: p.value for p in model.metadata_props}
    assert json.loads(props["contactlab.channels"])[:2] == ["tau_J_1", "tau_J_2"]
    assert json.loads(props["contactlab.json"])["arch"] == "conv1d"
    assert props["contactlab.layout"] == "row-major (time 28, channel 28)"


def test_onnx_download_over_http(registered):
    from fastapi.testclient import TestClient

    from api.http.app import create_app
    from tests.conftest import make_tokens

    ws, trained = registered
    viewer = {"Authorization": f"Bearer {make_tokens(ws.settings)['viewer']}"}
    url = f"/api/v1/models/{trained['model']}/versions/{trained['version']}/artifact"
    windows = load_windows(ws.tables, "source", 1, "test", "3class").x[:5]
    module, _ = load(registry_for(ws.settings).artifact(trained["model"], trained["version"]))
    with TestClient(create_app(ws.settings)) as client:
        blob = client.get(url, params={"format": "onnx"}, headers=viewer)
        assert blob.status_code == 200
        assert blob.headers["content-disposition"].endswith('contact-3class-v1.onnx"')
        session = ort.InferenceSession(blob.content, providers=["CPUExecutionProvider"])
        (probs, _) = session.run(None, {"windows": windows.reshape(5, -1)})
        with torch.no_grad():
            np.testing.assert_allclose(
                probs, module(torch.from_numpy(windows)).numpy(), rtol=0, atol=1e-5
            )
        default = client.get(url, headers=viewer)
        assert default.status_code == 200 and default.content[:2] == b"PK"  # TorchScript zip
        bad = client.get(url, params={"format": "pickle"}, headers=viewer)
        assert bad.status_code == 422
        assert "'torchscript' or 'onnx'" in bad.json()["detail"][0]["msg"]
        missing = client.get(
            f"/api/v1/models/{trained['model']}/versions/9/artifact?format=onnx", headers=viewer
        )
        assert (
            missing.status_code == 404 and missing.json()["detail"] == "no model contact-3class@9"
        )


def test_unknown_artifact_format_is_refused(registered):
    ws, trained = registered
    registry = registry_for(ws.settings)
    with pytest.raises(TrainerError, match="unknown format 'pickle'; choose torchscript, onnx"):
        registry.artifact(trained["model"], trained["version"], "pickle")
    with pytest.raises(UnknownModelError, match="no model contact-3class@9"):
        registry.artifact(trained["model"], 9, "onnx")


def test_a_version_registered_before_onnx_has_none_to_download(registered, tmp_path):
    """A registry from before ONNX holds versions with only the TorchScript file."""
    ws, trained = registered
    registry = registry_for(ws.settings)
    torchscript = registry.artifact(trained["model"], trained["version"])
    registry._use()
    with registry.mlflow.start_run(experiment_id=registry.experiment_id) as run:
        registry.mlflow.log_artifact(str(torchscript), "deploy")
    registry.client.create_registered_model("legacy")
    registry.client.create_model_version(
        "legacy", f"runs:/{run.info.run_id}/deploy", run.info.run_id
    )
    assert registry.artifact("legacy", 1).read_bytes() == torchscript.read_bytes()
    with pytest.raises(UnknownModelError, match=r"^legacy v1 has no onnx file$"):
        registry.artifact("legacy", 1, "onnx")
