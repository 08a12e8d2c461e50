"""Error bodies: readable validation problems instead of pydantic's raw error dumps."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from fastapi import Request
from fastapi.exceptions import RequestValidationError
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
