"""Models as a use case: calibrating a registered version for a new robot.

The run is checked against the label store first (an unknown one is 404 with the nearest ids),
then ``trainer.calibrated`` fits and registers on this data dir's tables and registry.
"""

from __future__ import annotations

from typing import Any

from labeling import require_run

from .training import registry_for
from .workspace import Workspace


def calibrate_model(
    ws: Workspace, name: str, version: int | None, run_id: str, start_s: float, end_s: float
) -> dict[str, Any]:
    """A new version of ``name`` (v``version``; None: the champion) calibrated on ``run_id``'s
    contact-free ``start_s``–``end_s``: {model, version, calibrated_on, calibrated_from}."""
    from trainer.calibrated import calibrate
    from trainer.registry import ModelRef

    with ws.reader() as session:
        require_run(session, run_id)
    registry = registry_for(ws.settings)
    number, _ = registry.version(ModelRef(name, version, None if version else "champion"))
    return calibrate(ws.tables, registry, name, number, run_id, start_s, end_s)
