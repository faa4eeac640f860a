"""Several workers opening the model registry of a fresh data dir at the same moment."""

from __future__ import annotations

import multiprocessing
import traceback

from api.services.settings import Settings


def _open_registry(settings: Settings, barrier, results) -> None:  # type: ignore[no-untyped-def]
    try:
        import trainer.registry  # noqa: F401  (MLflow loads before the race, not during it)
        from api.services.training import registry_for
        from api.services.workspace import Workspace

        ws = Workspace(settings)
        barrier.wait(timeout=120)
        registry = registry_for(settings)
        results.put(("ok", registry.names(), registry.experiment_id))
        ws.close()
    except Exception:
        results.put(("failed", traceback.format_exc(), None))


def test_workers_starting_together_initialise_the_registry_once(api_settings: Settings):
    """Each process opens MLflow's store the moment the others do: MLflow's own migrations
    ran in each at once before (``table … already exists``), and the registry stayed broken."""
    ctx = multiprocessing.get_context("spawn")
    n = 4
    barrier, results = ctx.Barrier(n), ctx.Queue()
    procs = [
        ctx.Process(target=_open_registry, args=(api_settings, barrier, results)) for _ in range(n)
    ]
    for p in procs:
        p.start()
    outcomes = [results.get(timeout=240) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    failures = [detail for state, detail, _ in outcomes if state != "ok"]
    assert failures == []
    assert {(tuple(names), experiment) for _, names, experiment in outcomes} == {
        ((), outcomes[0][2])
    }  # one experiment, the same for all, and no model yet
    from api.services.training import registry_for

    later = registry_for(api_settings)  # this process opens it afresh: a store that works
    assert later.names() == [] and later.experiment_id == outcomes[0][2]
