"""Error bodies: readable validation problems instead of pydantic's raw error dumps."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field


class Problem(BaseModel):
    field: str = Field(description="where, e.g. 'body.description' or 'query.after'")
    message: str
    type: str = Field(description="machine-readable kind, e.g. 'string_too_short'")


class ValidationProblem(BaseModel):
    """The 422 body: one line to show a person, and every problem with its place."""

    summary: str
    detail: list[Problem]


class ErrorDetail(BaseModel):
    """401/404 bodies (FastAPI's HTTPException shape)."""

    detail: str


def _message(error: dict[str, Any]) -> str:
    kind = error.get("type", "")
    if kind == "extra_forbidden":
        return "unknown field (not part of this request's schema; check the spelling)"
    if kind == "missing":
        return "required but not given"
    if kind == "json_invalid":
        reason = (error.get("ctx") or {}).get("error", "")
        return f"the body is not valid JSON{': ' + str(reason) if reason else ''}"
    return str(error.get("msg", "invalid value"))


def problems(errors: Sequence[Any]) -> list[Problem]:
    found: list[Problem] = []
    for error in errors:
        loc = [str(part) for part in error.get("loc", ())]
        if error.get("type") == "json_invalid":
            loc = loc[:1]  # pydantic puts the character offset here, not a field name
        found.append(
            Problem(
                field=".".join(loc) or "(request)",
                message=_message(error),
                type=str(error.get("type", "value_error")),
            )
        )
    return found


def validation_problem(errors: Sequence[Any]) -> ValidationProblem:
    found = problems(errors)
    summary = "; ".join(f"{p.field}: {p.message}" for p in found) or "invalid request"
    return ValidationProblem(summary=summary, detail=found)


async def request_validation_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    body = validation_problem(exc.errors())
    return JSONResponse(status_code=422, content=body.model_dump())


def invalid(
    field: tuple[str, ...], message: str, kind: str = "value_error"
) -> RequestValidationError:
    """A 422 raised by a handler itself, shaped like the framework's own."""
    return RequestValidationError([{"loc": field, "msg": message, "type": kind}])


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    401: {"model": ErrorDetail, "description": "the operator token is missing or wrong"},
    422: {"model": ValidationProblem, "description": "the request is malformed"},
}


STATE_CHANGING = ("post", "put", "patch", "delete")
_SCHEMAS = "#/components/schemas/"


def document_error_bodies(app: FastAPI) -> None:
    """Make ``/openapi.json`` say what the server really answers: the 422 body is
    :class:`ValidationProblem` (not FastAPI's default), every route can answer 400 (a host
    name it does not serve, :mod:`api.guards`), and every state-changing one 401 and 413."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = get_openapi(
            title=app.title, version=app.version, description=app.description, routes=app.routes
        )
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        for model in (ValidationProblem, ErrorDetail):
            found = model.model_json_schema(ref_template=_SCHEMAS + "{model}")
            components.update(found.pop("$defs", {}))
            components[model.__name__] = found

        def error(model: type[BaseModel], description: str) -> dict[str, Any]:
            ref = {"$ref": _SCHEMAS + model.__name__}
            return {"description": description, "content": {"application/json": {"schema": ref}}}

        for methods in schema.get("paths", {}).values():
            for method, operation in methods.items():
                answers = operation.setdefault("responses", {})
                if "422" in answers:
                    answers["422"] = error(ValidationProblem, "the request is malformed")
                answers.setdefault(
                    "400", error(ErrorDetail, "the Host header names no host this server answers")
                )
                if method in STATE_CHANGING:
                    answers.setdefault(
                        "401", error(ErrorDetail, "the operator token is missing or wrong")
                    )
                    answers.setdefault(
                        "413", error(ErrorDetail, "the body is larger than this route takes")
                    )
        for unused in ("HTTPValidationError", "ValidationError"):
            components.pop(unused, None)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
