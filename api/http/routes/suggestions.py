"""Active learning: the unlabelled stretches the champion is least sure of, to label next."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Response
from pydantic import BaseModel

from labeling import require_run

from ...services.suggestions import all_suggestions, run_suggestions
from ..deps import Viewer, WorkspaceDep
from ..schemas import PathName, errors

router = APIRouter(tags=["suggestions"])
Limit = Annotated[int, Query(ge=1, le=1000, description="at most this many, in the ranked order")]
UNSCORED = "X-Unscored-Runs"  # runs left out of /suggestions: their predictions not computed yet


class SuggestionPublic(BaseModel):
    run_id: str
    start_ns: int
    end_ns: int
    score: float  # 1 - the champion's mean top probability over the stretch: higher, less sure
    predicted: str  # the champion's class over the stretch


@router.get(
    "/runs/{run_id}/suggestions",
    response_model=list[SuggestionPublic],
    responses=errors(404, 409),
)
def list_run_suggestions(
    run_id: PathName,
    ws: WorkspaceDep,
    _: Viewer,
    model: str = "contact-3class",
    limit: Limit = 20,
) -> list[dict[str, Any]]:
    """The run's unlabelled stretches, what to label next: the predicted classes in turn, each
    most uncertain first. The first request on a run scores it with the champion (as
    /predictions does, and shares the cache)."""
    with ws.reader() as session:
        found = require_run(session, run_id)
    return run_suggestions(ws, found, model, limit)


@router.get("/suggestions", response_model=list[SuggestionPublic], responses=errors(409))
def list_suggestions(
    response: Response,
    ws: WorkspaceDep,
    _: Viewer,
    model: str = "contact-3class",
    limit: Limit = 20,
) -> list[dict[str, Any]]:
    """Across runs, the predicted classes in turn, each most uncertain first. Only runs whose
    predictions by the champion are computed take part; the X-Unscored-Runs header says how
    many did not."""
    found, unscored = all_suggestions(ws, model, limit)
    response.headers[UNSCORED] = str(unscored)
    return found
