"""Liveness and the label vocabulary."""

from importlib.metadata import version

from fastapi import APIRouter

from dataset.schema import LABELS

from ..schemas import Health

router = APIRouter(tags=["meta"])


@router.get("/health", response_model=Health)
def get_health() -> Health:
    return Health(status="ok", version=version("contactlab"))


@router.get("/labels", response_model=list[str])
def list_label_names() -> list[str]:
    """The five labels, in the order of DESIGN.md (their 5-class index)."""
    return list(LABELS)
