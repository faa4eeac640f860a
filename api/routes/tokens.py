"""Token management (admin)."""

from fastapi import APIRouter

from labeling import create_token

from ..deps import Admin, SessionDep
from ..schemas import TokenCreate, TokenCreated, errors

router = APIRouter(prefix="/tokens", tags=["tokens"], responses=errors(401, 403, 422))


@router.post("", response_model=TokenCreated, status_code=201)
def new_token(body: TokenCreate, session: SessionDep, _: Admin) -> TokenCreated:
    return TokenCreated(token=create_token(session, body.role, body.name), role=body.role)
