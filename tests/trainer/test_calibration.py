"""Calibration for a new robot: refusals with their reasons, the offsets it fits, and a new
registered version (CLI and HTTP) whose artifact applies them."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from api.services.training import registry_for
from dataset.schema import CHANNELS, N_CHANNELS, WindowSpec
from trainer.calibrated import run_samples
from trainer.calibration import Stretch, check_quiet, choose_stretch, fit_offset
from trainer.data import load_windows
from trainer.decision import POLICY_TAG
from trainer.errors import CalibrationError
from trainer.export import load

EXT = [i for i, name in enumerate(CHANNELS) if name.startswith("tau_ext")]
RATE = 200.0


def _quiet(seconds: float, level: np.ndarray, seed: int = 0) -> np.ndarray:
    """Samples of a still, untouched arm: ``level`` plus noise whose median is exactly 0."""
    n = int(seconds * RATE) | 1  # odd: the median of ±a pairs and one 0 is 0
    half = np.abs(np.random.default_rng(seed).normal(0, 0.3, (n // 2, N_CHANNELS)))
    noise = np.concatenate([half, -half, np.zeros((1, N_CHANNELS))])
    return (level + noise).astype(np.float32)


def test_stretches_too_short_or_outside_the_run_are_refused():
    t = np.arange(int(10 * RATE)) / RATE
    x = _quiet(10.0, np.zeros(N_CHANNELS))[: len(t)]
    with pytest.raises(
        CalibrationError, match=r"the stretch 0-1\.5 s is too short: .* at least 2 s"
    ):
        choose_stretch("r1", t, x, 0.0, 1.5, RATE)
    with pytest.raises(
        CalibrationError, match=r"8-14 s lies outside run r1, which holds 0-10\.00 s"
    ):
        choose_stretch("r1", t, x, 8.0, 14.0, RATE)
    with pytest.raises(CalibrationError, match=r"-1-3 s lies outside run r1"):
        choose_stretch("r1", t, x, -1.0, 3.0, RATE)
    holed = np.r_[t[:300], t[1900:]]  # samples 1.5-9.5 s missing
    with pytest.raises(CalibrationError, match=r"holds only 0\.50 s of samples in 1-6 s"):
        choose_stretch("r1", holed, x[: len(holed)], 1.0, 6.0, RATE)
    assert choose_stretch("r1", t, x, 0.0, 5.0, RATE).x.shape == (1000, N_CHANNELS)


def test_stretches_holding_contact_or_motion_are_refused():
    still = _quiet(5.0, np.zeros(N_CHANNELS))
    check_quiet(Stretch("r1", 0.0, 5.0, still))  # quiet: accepted
    touched = still.copy()
    touched[400:520, EXT[4]] += np.hanning(120) * 6.0  # a 0.6 s push of 6 Nm on joint 5
    with pytest.raises(CalibrationError, match=r"0-5 s of run r1 holds contact: tau_ext_5 departs"):
        check_quiet(Stretch("r1", 0.0, 5.0, touched))
    moving = still.copy()
    moving[:, CHANNELS.index("tau_J_2")] += np.linspace(0.0, 9.0, len(moving))  # gravity moves
    with pytest.raises(CalibrationError, match=r"holds motion: tau_J_2 spans 9\.\d Nm"):
        check_quiet(Stretch("r1", 0.0, 5.0, moving))


def test_a_model_without_a_level_to_calibrate_is_refused():
    stretch = Stretch("r1", 0.0, 5.0, _quiet(5.0, np.zeros(N_CHANNELS)))
    with pytest.raises(CalibrationError, match="inputs 'delta' keeps no τ_ext level"):
        fit_offset("delta", stretch, np.zeros(N_CHANNELS))


def test_an_offset_robot_scores_like_the_source_once_calibrated(registered):
    """Source windows with every τ_ext read 3 Nm high (another arm's sensor offsets): the raw
    model misjudges them; calibrated on a quiet stretch of that arm, it scores them exactly as
    it scores the source's own windows."""
    ws, trained = registered
    module, meta = load(registry_for(ws.settings).artifact(trained["model"], trained["version"]))
    assert meta["inputs"] == "raw"
    x = load_windows(ws.tables, "source", 1, "test", "3class").x
    shift = np.zeros(N_CHANNELS, np.float32)
    shift[EXT] = 3.0
    level = np.asarray(meta["quiet_level"], np.float32)
    offset = fit_offset("raw", Stretch("new", 0.0, 5.0, _quiet(5.0, level + shift)), level)
    np.testing.assert_allclose(offset, shift, atol=1e-5)  # τ_ext only, 3 Nm each
    with torch.no_grad():
        source = module(torch.from_numpy(x)).numpy()
        shifted = module(torch.from_numpy(x + shift)).numpy()
        module.inputs.offset.copy_(torch.from_numpy(offset))
        calibrated = module(torch.from_numpy(x + shift)).numpy()
    assert np.abs(shifted - source).max() > 0.1  # the offsets alone change its verdicts
    np.testing.assert_allclose(calibrated, source, atol=1e-5)


def test_cli_calibrates_a_version_on_a_runs_first_seconds(calibratable, cli):
    ws, trained, quiet_run = calibratable
    cli.data_dir = ws.settings.data_dir
    name, version = trained["model"], trained["version"]
    registry = registry_for(ws.settings)
    before = len(registry.versions(name))
    policy = '{"policy": "debounce:3"}'  # as choose-policy records it on the source version
    registry.client.set_model_version_tag(name, str(version), POLICY_TAG, policy)
    (out,) = cli.json("calibrate", "--model", f"{name}@{version}", "--run", quiet_run)
    assert set(out) == {"model", "version", "calibrated_on", "calibrated_from"}
    assert (out["model"], out["calibrated_on"], out["calibrated_from"]) == (
        name, quiet_run, version,
    )  # fmt: skip
    row = next(r for r in registry.versions(name) if r["version"] == out["version"])
    assert row["tags"]["calibrated_on"] == quiet_run
    assert row["tags"]["calibrated_from"] == str(version)
    assert row["tags"][POLICY_TAG] == policy  # it detects as the version it came from
    assert not row["champion"]  # never promoted by calibrating
    _, meta = load(registry.artifact(name, out["version"]))
    t_s, samples = run_samples(ws.tables, quiet_run, WindowSpec(**meta["window"]))
    first = samples[t_s < 5.0][:, EXT]
    expected = np.median(first, axis=0) - np.asarray(meta["quiet_level"])[EXT]
    offsets = meta["calibration"]["offsets"]
    np.testing.assert_allclose([offsets[CHANNELS[c]] for c in EXT], expected, atol=1e-5)
    moving = cli("calibrate", "--model", f"{name}@{version}", "--run", quiet_run,
                 "--start-s", "7", "--end-s", "15")  # fmt: skip
    assert moving.exit_code == 2
    assert f"7-15 s of run {quiet_run} holds" in moving.stderr
    outside = cli("calibrate", "--model", f"{name}@{version}", "--run", quiet_run,
                  "--start-s", "10", "--end-s", "30")  # fmt: skip
    assert outside.exit_code == 2
    assert f"10-30 s lies outside run {quiet_run}, which holds 0-15.9" in outside.stderr
    assert len(registry.versions(name)) == before + 1  # the refusals registered nothing


def test_http_calibration_is_an_admin_job(calibratable, tmp_path):
    from fastapi.testclient import TestClient

    from api.http.app import create_app
    from tests.conftest import Api, make_tokens

    ws, trained, quiet_run = calibratable
    name, version = trained["model"], trained["version"]
    tokens = make_tokens(ws.settings)
    path = f"/models/{name}/versions/{version}/calibrations"
    with TestClient(create_app(ws.settings)) as client:
        api = Api(client, tokens, ws.settings)
        body = {"run_id": quiet_run, "start_s": 0.0, "end_s": 5.0}
        assert api("POST", path, role="labeler", json=body).status_code == 403
        short = api("POST", path, json=body | {"end_s": 1.0})
        assert short.status_code == 422
        assert "too short" in json.dumps(short.json())
        assert api("POST", path, json=body | {"run_id": "nope"}).status_code == 404
        accepted = api("POST", path, json=body)
        assert accepted.status_code == 202
        job = api.wait(accepted.json()["job_id"], timeout=120)
        assert job["state"] == "succeeded", job
        result = job["result"]
        assert (result["calibrated_on"], result["calibrated_from"]) == (quiet_run, version)
        failed = api.wait(
            api("POST", path, json=body | {"start_s": 8.0, "end_s": 15.0}).json()["job_id"]
        )
        assert failed["state"] == "failed"
        assert f"8-15 s of run {quiet_run} holds" in failed["error"]
