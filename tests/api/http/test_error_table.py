"""The one error table: every domain error gets its status, subclasses before their bases."""

from __future__ import annotations

import itertools

from api.services.errors import ERRORS, exit_code, status_for
from dataset.errors import BadInputError, CorruptTableError, DatasetError
from ingest.errors import NoPandaTopicError
from labeling.errors import LabelConflictError
from trainer.errors import TrainerError, UnknownModelError


def test_no_row_is_shadowed_by_an_earlier_one() -> None:
    for (i, (early, *_)), (j, (late, *_)) in itertools.combinations(enumerate(ERRORS), 2):
        assert not issubclass(late, early), f"row {j} ({late.__name__}) never matches: {i}"


def test_statuses_and_exit_codes() -> None:
    cases = [
        (CorruptTableError("damaged"), 503, 1),
        (DatasetError("bad name"), 422, 2),
        (NoPandaTopicError("no topic"), 422, 2),
        (LabelConflictError("overlap"), 409, 2),
        (UnknownModelError("no model"), 404, 2),
        (TrainerError("no test windows"), 422, 2),
        (ValueError("a bug"), None, 1),
    ]
    for err, status, code in cases:
        assert (status_for(err), exit_code(err)) == (status, code), err
    assert all(issubclass(e, BadInputError) for e in (DatasetError, TrainerError))


def test_the_rows_added_for_roles_files_and_the_registry() -> None:
    from api.services.errors import RoleError, UnknownFileError
    from labeling.errors import AuthError
    from trainer.errors import RegistryUnavailableError

    cases = [
        (RoleError("needs admin"), 403, 2),
        (AuthError("unknown token"), 401, 2),
        (UnknownFileError("no plot x"), 404, 2),
        (RegistryUnavailableError("MLflow down"), 503, 1),
    ]
    for err, status, code in cases:
        assert (status_for(err), exit_code(err)) == (status, code), err
    # Not the caller's input: an unreachable registry must never read as "no model".
    assert not issubclass(RegistryUnavailableError, BadInputError)


def test_no_route_raises_an_http_exception_of_its_own() -> None:
    """Every refusal goes through the table: HTTPException is named only by the handler
    that answers the framework's own (no route, a body it cannot parse)."""
    import re
    from pathlib import Path

    import api

    root = Path(api.__file__).parent
    named = [
        str(path.relative_to(root))
        for path in root.rglob("*.py")
        if re.search(r"\bHTTPException\b", path.read_text())
    ]
    assert named == ["http/errors.py"]
