"""Token management (admin): create, list, revoke."""

from fastapi import APIRouter

from labeling import issue_token, list_tokens, revoke_token

from ..deps import Admin, ReaderDep, SessionDep
from ..schemas import PathName, TokenCreate, TokenCreated, TokenPublic, errors

router = APIRouter(prefix="/tokens", tags=["tokens"])


@router.post("", response_model=TokenCreated, status_code=201, operation_id="createToken")
def new_token(body: TokenCreate, session: SessionDep, _: Admin) -> TokenCreated:
    secret, row = issue_token(session, body.role, body.name, body.expires)
    return TokenCreated(token=secret, **TokenPublic.model_validate(row).model_dump())


@router.get("", response_model=list[TokenPublic], operation_id="listTokens")
def tokens(session: ReaderDep, _: Admin) -> list[TokenPublic]:
    return [TokenPublic.model_validate(row) for row in list_tokens(session)]


@router.post(
    "/{token_id}/revoke",
    response_model=TokenPublic,
    operation_id="revokeToken",
    responses=errors(404),
)
def revoke(token_id: PathName, session: SessionDep, _: Admin) -> TokenPublic:
    """Revoked at once: the token's next request gets 401. Revoking twice is harmless."""
    return TokenPublic.model_validate(revoke_token(session, token_id))
