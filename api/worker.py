"""The background worker: a thread that runs queued jobs one at a time."""

from __future__ import annotations

import logging
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dataset import DatasetError
from dataset.versions import BuildRequest
from ingest import IngestError, RunIngest
from labeling import LabelingError

from . import jobs
from .services.datasets import build_dataset, manifest_summary
from .services.ingest import ingest_path, run_summary
from .workspace import Workspace

log = logging.getLogger("contactlab.worker")
BAD_INPUT: tuple[type[Exception], ...] = (IngestError, DatasetError, LabelingError)
try:  # the trainer needs torch, an optional extra
    from trainer.errors import TrainerError

    BAD_INPUT = (*BAD_INPUT, TrainerError)
except ImportError:
    pass
PROGRESS_EVERY_S = 0.5


class Worker:
    def __init__(self, ws: Workspace, poll_s: float = 0.2) -> None:
        self.ws = ws
        self.poll_s = poll_s
        self.name = f"worker-{uuid.uuid4().hex[:8]}"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=self.name, daemon=True)
        self.handlers: dict[str, Callable[[str, dict[str, Any]], dict[str, Any]]] = {
            "ingest": self._ingest,
            "dataset_build": self._dataset_build,
            "train": self._train,
            "retrain": self._retrain,
        }
        self._last_check = float("-inf")

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30)

    def _loop(self) -> None:
        while not self._stop.is_set():
            self._check_retrain()
            if not self.run_one():
                self._stop.wait(self.poll_s)

    def _check_retrain(self) -> None:
        """Evaluate the retrain policy every ``check_every_s`` seconds."""
        from .retrain import evaluate_trigger, get_policy

        try:
            with self.ws.reader() as session:  # read each time: the policy may just have changed
                interval = float(
                    get_policy(session, self.ws.settings.retrain_enabled)["check_every_s"]
                )
            if time.monotonic() - self._last_check < interval:
                return
            self._last_check = time.monotonic()
            evaluate_trigger(self.ws)
        except Exception:  # a failed check must not stop the worker; the next one retries
            log.error("retrain check failed:\n%s", traceback.format_exc())

    def run_one(self) -> bool:
        """Run the next queued job, if any; True if one ran."""
        with self.ws.session() as session:
            job = jobs.claim_next(session, self.name)
            if job is None:
                return False
            job_id, kind, params = job.id, job.kind, dict(job.params)
        try:
            result = self.handlers[kind](job_id, params)
        except BAD_INPUT as err:
            self._finish(job_id, error=" ".join(str(err).split()))
        except Exception as err:
            log.error("job %s failed:\n%s", job_id, traceback.format_exc())
            self._finish(job_id, error=f"internal error: {type(err).__name__}: {err}")
        else:
            self._finish(job_id, result=result)
        return True

    def _finish(self, job_id: str, **kwargs: Any) -> None:
        with self.ws.session() as session:
            jobs.finish(session, job_id, **kwargs)

    def _progress(self, job_id: str) -> Callable[[RunIngest], Callable[[int], None]]:
        """Ingest progress: messages decoded out of those the log's index announced."""

        def factory(run: RunIngest) -> Callable[[int], None]:
            update, done = self._fraction_progress(job_id), 0

            def count(n: int) -> None:
                nonlocal done
                done += n
                update(done / max(run.info.messages_expected, 1), "decoding")

            return count

        return factory

    def _fraction_progress(self, job_id: str, start: float = 0.0) -> Callable[[float, str], None]:
        """A trainer progress callback mapping its 0–1 onto ``start``–1 of the job, throttled."""
        last = 0.0

        def update(fraction: float, _what: str) -> None:
            nonlocal last
            if time.monotonic() - last >= PROGRESS_EVERY_S:
                last = time.monotonic()
                with self.ws.session() as session:
                    jobs.set_progress(session, job_id, start + (1 - start) * fraction)

        return update

    def _ingest(self, job_id: str, params: dict[str, Any]) -> dict[str, Any]:
        if params.get("log_uri") and not Path(params["log_entry"]).exists():
            from dataset.storage import fetch_from_store

            fetch_from_store(
                params["log_uri"], Path(params["log_entry"]), self.ws.tables.storage_options or {}
            )
        outcomes = ingest_path(
            self.ws,
            Path(params["path"]),
            topic=params.get("topic"),
            robot=params.get("robot", "panda"),
            progress=self._progress(job_id),
        )
        return {
            "run_ids": [o.run.run_id for o in outcomes],
            "runs": [run_summary(o.run) | {"created": o.created} for o in outcomes],
        }

    def _train(self, job_id: str, params: dict[str, Any]) -> dict[str, Any]:
        from trainer.train import TrainConfig

        from .services.training import train_model

        config = TrainConfig(**{k: v for k, v in params.items() if k not in ("dataset", "version")})
        progress = self._fraction_progress(job_id)
        return train_model(self.ws, params["dataset"], params["version"], config, progress)

    def _retrain(self, job_id: str, params: dict[str, Any]) -> dict[str, Any]:
        """Build the next version of the policy's dataset, train, register, maybe promote."""
        from trainer.train import TrainConfig

        from .services.training import train_model

        manifest, created = build_dataset(self.ws, BuildRequest(params["dataset"]))
        with self.ws.session() as session:
            jobs.set_progress(session, job_id, 0.1)
        config = TrainConfig(
            arch=params["arch"],
            loss=params["loss"],
            target=params["target"],
            epochs=params["epochs"],
        )
        progress = self._fraction_progress(job_id, start=0.1)
        result = train_model(self.ws, params["dataset"], manifest["version"], config, progress)
        return result | {"dataset_created": created, "promoted": result["champion"]}

    def _dataset_build(self, job_id: str, params: dict[str, Any]) -> dict[str, Any]:
        runs = params.get("runs")
        request = BuildRequest(
            name=params["name"],
            runs=tuple(runs) if runs is not None else None,
            policy=params["policy"],
            split=params["split"],
            test_fraction=params["test_fraction"],
            seed=params["seed"],
        )
        manifest, created = build_dataset(self.ws, request)
        return manifest_summary(manifest) | {"created": created}
