"""The spec's conventions: operationIds from the route functions' names, and per operation
exactly the error responses it can give.

A route declares the domain errors it raises (``responses=errors(404, 409)``). The rest
follow from how it is built, so they are added here rather than repeated on every route:
401 where a token is needed, 403 where the role needed is above viewer (every token can
read), 413 where there is a request body (the body limit), and FastAPI's 422 only where a
parameter or the body can fail validation (an unconstrained text in the path cannot), with
the one error body (``detail``: a line of text, or FastAPI's list of invalid fields).
``tests/api/http/test_openapi.py`` reaches every documented error of every operation, and the
Schemathesis run (``tests/api/http/test_fuzz.py``) fails on any status the spec leaves out.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, routing
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute

from .schemas import ErrorBody, errors

__all__ = ["install", "operation_id"]


def operation_id(route: APIRoute) -> str:
    """``list_runs`` → ``listRuns``: generated clients name their modules after it."""
    head, *rest = route.name.split("_")
    return head + "".join(word.capitalize() for word in rest)


def install(app: FastAPI) -> None:
    """Wrap ``app.openapi`` so the spec it builds (once) carries each route's errors."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        spec = build()
        # Routes of included routers are reached through their contexts (the path prefixed).
        for route in routing.iter_route_contexts(app.routes):
            if isinstance(route.original_route, APIRoute) and route.include_in_schema:
                for method in route.methods or ():  # an APIRoute always has its methods
                    _document_errors(route, spec["paths"][route.path_format][method.lower()])
        schemas = spec.setdefault("components", {}).setdefault("schemas", {})
        for name, schema in _error_schemas().items():
            schemas.setdefault(name, schema)
        return spec

    app.openapi = openapi  # type: ignore[method-assign]  # FastAPI's way to extend the spec


def _document_errors(route: Any, operation: dict[str, Any]) -> None:  # an APIRoute's context
    responses: dict[str, Any] = operation["responses"]
    role = _role(route.dependant)
    derived: list[int] = []
    if role:
        derived.append(401)
        if role != "viewer":
            derived.append(403)
    if "requestBody" in operation:
        derived.append(413)
    declared = {str(code) for code in route.responses}
    if "422" in responses and "422" not in declared:
        if _validates(route):
            # FastAPI's own 422 says detail is a list; a domain refusal's is one line of text.
            responses["422"] = _as_spec(errors(422)[422])
        else:
            del responses["422"]
    for code, response in errors(*derived).items():
        responses.setdefault(str(code), _as_spec(response))
    operation["responses"] = dict(sorted(responses.items()))


def _role(dependant: Dependant) -> str | None:
    """The role the route's token check asks for (``deps.require``), if it has one."""
    for dep in dependant.dependencies:
        role = getattr(dep.call, "role", None) or _role(dep)
        if role:
            return str(role)
    return None


def _validates(route: Any) -> bool:
    """Whether a request can fail FastAPI's validation: a body, a query parameter, or a path
    parameter that is not plain text."""
    dependant = route.dependant
    if dependant.body_params or dependant.query_params:
        return True
    return any(
        p.field_info.annotation is not str or p.field_info.metadata for p in dependant.path_params
    )


def _as_spec(response: dict[str, Any]) -> dict[str, Any]:
    ref = {"$ref": f"#/components/schemas/{ErrorBody.__name__}"}
    return {
        "description": response["description"],
        "content": {"application/json": {"schema": ref}},
    }


def _error_schemas() -> dict[str, Any]:
    schema = ErrorBody.model_json_schema(ref_template="#/components/schemas/{model}")
    defs = schema.pop("$defs", {})
    return {ErrorBody.__name__: schema, **defs}
