"""The automatic-retraining policy and the history of retrains."""

from fastapi import APIRouter

from .. import retrain
from ..deps import Admin, ReaderDep, SessionDep, Viewer
from ..schemas import RetrainEventPublic, RetrainPolicyPublic, RetrainPolicyUpdate, errors

router = APIRouter(prefix="/retrain", tags=["retrain"], responses=errors(401, 403, 422))


@router.get("/policy", response_model=RetrainPolicyPublic)
def policy(session: ReaderDep, _: Viewer) -> dict:
    return retrain.get_policy(session)


@router.put("/policy", response_model=RetrainPolicyPublic)
def update_policy(body: RetrainPolicyUpdate, session: SessionDep, _: Admin) -> dict:
    return retrain.set_policy(session, body.model_dump(exclude_none=True))


@router.get("/history", response_model=list[RetrainEventPublic])
def history(session: ReaderDep, _: Viewer) -> list[dict]:
    return retrain.history(session)
