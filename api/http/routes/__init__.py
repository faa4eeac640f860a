"""HTTP routes, one module per resource, collected under /api/v1."""

from fastapi import APIRouter

from . import datasets, detect, health, jobs, models, resumable, retrain, runs, suggestions, tokens

api_router = APIRouter(prefix="/api/v1")
for module in (
    health,
    runs,
    resumable,
    jobs,
    datasets,
    models,
    detect,
    retrain,
    tokens,
    suggestions,
):
    api_router.include_router(module.router)

__all__ = ["api_router"]
