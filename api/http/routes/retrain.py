"""The automatic-retraining policy and the history of retrains."""

from fastapi import APIRouter

from ...jobs import retrain
from ..deps import Admin, ReaderDep, SessionDep, Viewer, WorkspaceDep
from ..schemas import RetrainEventPublic, RetrainPolicyPublic, RetrainPolicyUpdate

router = APIRouter(prefix="/retrain", tags=["retrain"])


@router.get("/policy", response_model=RetrainPolicyPublic)
def get_retrain_policy(ws: WorkspaceDep, session: ReaderDep, _: Viewer) -> retrain.RetrainSettings:
    return retrain.get_policy(session, ws.settings.retrain_enabled)


@router.put("/policy", response_model=RetrainPolicyPublic)
def update_retrain_policy(
    body: RetrainPolicyUpdate, ws: WorkspaceDep, session: SessionDep, _: Admin
) -> retrain.RetrainSettings:
    changes = body.model_dump(exclude_none=True)
    return retrain.set_policy(session, changes, ws.settings.retrain_enabled)


@router.get("/history", response_model=list[RetrainEventPublic])
def list_retrains(session: ReaderDep, _: Viewer) -> list[retrain.RetrainRow]:
    return retrain.history(session)
