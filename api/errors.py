"""Error answers: one body for every 4xx and 5xx, naming the field or the limit at fault.

Every error the API sends is an RFC 9457 problem (``application/problem+json``), the
``ErrorBody``: ``type`` (a tag URI per error code), ``title`` (the same for every problem
of that type), ``status``, ``detail`` (what went wrong) and ``instance`` (the request's
path), and as extension members the fields the API always had: a stable ``error`` code,
a ``message`` a person can read (the same text as ``detail``), the ``field`` at fault
(``body.duration_s``, ``query.horizon_s``, ``path.vessel``, ``header.X-API-Key``) and,
for a request that asks too much, the ``limit`` it broke (a setting of api/settings.py)
with its ``allowed`` value. Handlers raise ``ApiError``; request validation, unparseable
bodies, unknown routes and methods (405 with the path's real ``Allow``) and anything
unexpected are turned into the same body here, so a client parses one shape.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

log = logging.getLogger("boiler_twin.api")

PROBLEM_JSON = "application/problem+json"
PROBLEM_TYPE = "tag:boiler-twin,2026:problem/"
"""The ``type`` of a problem is this prefix and its ``error`` code (RFC 9457 §3.1.1:
a tag URI names the type without promising a page to fetch)."""


class FieldError(BaseModel):
    """One problem with one field of the request."""

    field: str = Field(description="where: body.…, query.…, path.… or header.…")
    message: str
    type: str = Field(description="pydantic's error type, e.g. missing, greater_than")


class ErrorBody(BaseModel):
    """The body of every error answer."""

    model_config = ConfigDict(
        json_schema_extra={
            "example": {
                "type": PROBLEM_TYPE + "limit_exceeded",
                "title": "Limit exceeded",
                "status": 422,
                "detail": "duration_s = 864000 exceeds the limit max_duration_s = 86400",
                "instance": "/v1/scenarios/runs",
                "error": "limit_exceeded",
                "message": "duration_s = 864000 exceeds the limit max_duration_s = 86400",
                "field": "body.duration_s",
                "limit": "max_duration_s",
                "allowed": 86400,
                "errors": [],
            }
        }
    )

    type: str = Field(
        default="about:blank",
        description=f"the problem type: `{PROBLEM_TYPE}` and the `error` code",
    )
    title: str = Field(default="", description="the type's short summary, e.g. `Limit exceeded`")
    status: int = Field(default=500, ge=400, le=599, description="the HTTP status code")
    detail: str = Field(default="", description="this occurrence, as `message`")
    instance: str | None = Field(default=None, description="the path the request was sent to")
    error: str = Field(description="a stable code: validation_error, limit_exceeded, …")
    message: str = Field(description="what went wrong, naming the field or limit")
    field: str | None = Field(default=None, description="the field at fault, if one is")
    limit: str | None = Field(default=None, description="the limit broken, if one was")
    allowed: float | None = Field(default=None, description="the limit's value")
    role: str | None = Field(default=None, description="the role needed, on a 403 for one")
    key_id: str | None = Field(default=None, description="the key's id, on a 403 for a role")
    errors: list[FieldError] = Field(
        default_factory=list, description="every field problem (validation errors)"
    )


class ApiError(Exception):
    """An answer other than success, raised by handlers and dependencies."""

    def __init__(
        self,
        status: int,
        error: str,
        message: str,
        *,
        field: str | None = None,
        limit: str | None = None,
        allowed: float | None = None,
        role: str | None = None,
        key_id: str | None = None,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(message)
        self.status = status
        self.body = ErrorBody(
            error=error,
            message=message,
            field=field,
            limit=limit,
            allowed=allowed,
            role=role,
            key_id=key_id,
        )
        self.headers = dict(headers or {})

    def with_headers(self, headers: Mapping[str, str]) -> ApiError:
        self.headers.update(headers)
        return self


def limit_exceeded(
    limit: str, allowed: float, message: str, *, field: str | None, status: int = 422
) -> ApiError:
    """A request that asks for more than a configured limit allows."""
    return ApiError(
        status,
        "limit_exceeded",
        f"{message} exceeds the limit {limit} = {allowed:g}",
        field=field,
        limit=limit,
        allowed=allowed,
    )


def title_of(error: str) -> str:
    """A problem type's title, from its code: ``limit_exceeded`` → ``Limit exceeded``."""
    return error.replace("_", " ").capitalize()


def error_response(
    status: int,
    body: ErrorBody,
    headers: Mapping[str, str] | None = None,
    instance: str | None = None,
) -> Response:
    """The problem+json answer: ``body`` with its RFC 9457 members filled in."""
    problem = body.model_copy(
        update={
            "type": PROBLEM_TYPE + body.error,
            "title": title_of(body.error),
            "status": status,
            "detail": body.message,
            "instance": instance,
        }
    )
    return Response(
        problem.model_dump_json(),
        status_code=status,
        headers=dict(headers or {}),
        media_type=PROBLEM_JSON,
    )


_CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    406: "not_acceptable",
    409: "conflict",
    413: "body_too_large",
    415: "unsupported_media_type",
    422: "validation_error",
    429: "too_many_requests",
    500: "internal_error",
    502: "bad_gateway",
    503: "unavailable",
    504: "timeout",
}

_WHERE = {"body", "query", "path", "header", "cookie"}
# The scenario validators name their field at the start of the message:
# "initial.phi_k = 5: …", "inputs.mu_x: …", "dt_s (0.5) must …", "output_dt_s: …".
_LEADING_FIELD = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z0-9_]+)*)(?=[ :(=.]|$)")
_NOT_FIELDS = {"the", "document"}


def _loc_text(loc: Sequence[Any]) -> str:
    parts: list[str] = []
    for item in loc:
        text = str(item)
        if text.startswith("function-") or text in {"tagged-union", "union", "[key]"}:
            continue
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(("." if parts else "") + text)
    return "".join(parts).replace(".[", "[")


def field_of(loc: Sequence[Any], message: str) -> str:
    """The field an error names: its location, or (for a whole-document rule, located at
    the document itself) the field its message starts with."""
    where = _loc_text(loc) or "body"
    if where in _WHERE:
        m = _LEADING_FIELD.match(message)
        if m:
            name = m.group(1)
            looks_like_field = "_" in name or "." in name or message[m.end() :].startswith(":")
            if looks_like_field and name.split(".")[0] not in _NOT_FIELDS:
                return f"{where}.{name}"
    return where


def _clean(msg: str) -> str:
    return msg.removeprefix("Value error, ").removeprefix("Assertion failed, ")


def validation_body(errors: Sequence[Mapping[str, Any]]) -> ErrorBody:
    """A RequestValidationError's errors as one body; the first names the field."""
    items = []
    for e in errors[:20]:
        msg = _clean(str(e.get("msg", "invalid")))
        kind = str(e.get("type", "value_error"))
        if kind == "extra_forbidden":
            msg = "unknown field"
        elif kind == "json_invalid":
            msg = f"not valid JSON: {e.get('ctx', {}).get('error', msg)}"
        loc = tuple(e.get("loc", ()))
        where = str(loc[0]) if loc else "body"
        field = where if kind == "json_invalid" else field_of(loc, msg)
        items.append(FieldError(field=field, message=msg, type=kind))
    if not items:
        return ErrorBody(error="validation_error", message="the request is not valid")
    first = items[0]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    where, _, rest = first.field.partition(".")
    # "body.inputs.mu_p: starts at …" rather than "body.inputs.mu_p: inputs.mu_p: starts …"
    text = (
        f"{where}.{first.message}"
        if rest and first.message.startswith(rest)
        else (f"{first.field}: {first.message}")
    )
    return ErrorBody(
        error="validation_error",
        message=f"{text}{more}",
        field=first.field,
        errors=items,
    )


async def _on_api_error(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, ApiError)
    return error_response(exc.status, exc.body, exc.headers, request.url.path)


async def _on_validation(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, RequestValidationError)
    return error_response(422, validation_body(exc.errors()), None, request.url.path)


def allowed_methods(request: Request) -> list[str]:
    """Every method the document gives the request's path (Starlette's own 405 names only
    the first route that matched the path, not the others on it)."""
    templates: list[tuple[re.Pattern[str], set[str]]] | None = getattr(
        request.app.state, "path_methods", None
    )
    if templates is None:
        templates = []
        for path, item in request.app.openapi()["paths"].items():
            template = re.sub(r"\\\{[^/]+?\\\}", "[^/]+", re.escape(path))
            templates.append((re.compile(template), {m.upper() for m in item}))
        request.app.state.path_methods = templates
    methods: set[str] = set()
    for compiled, served in templates:
        if compiled.fullmatch(request.url.path):
            methods |= served
    return sorted(methods)


async def _on_http(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, StarletteHTTPException)
    status = exc.status_code
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    if status == 404 and detail == "Not Found":
        detail = f"no such resource: {request.url.path}"
    headers = dict(getattr(exc, "headers", None) or {})
    if status == 405:
        allowed = allowed_methods(request) or sorted(
            m.strip() for m in headers.get("Allow", "").split(",") if m.strip()
        )
        detail = (
            f"method {request.method} is not allowed on {request.url.path}; "
            f"allowed: {', '.join(allowed)}"
        )
        headers["Allow"] = ", ".join(allowed)
    elif status == 400 and detail == "There was an error parsing the body":
        detail = "the body cannot be parsed (not UTF-8 text, or not the declared form)"
    field = "body" if status == 400 else None
    body = ErrorBody(error=_CODES.get(status, "error"), message=detail, field=field)
    return error_response(status, body, headers, request.url.path)


async def _on_anything(request: Request, exc: Exception) -> Response:
    log.exception("unexpected error on %s %s", request.method, request.url.path)
    body = ErrorBody(error="internal_error", message="an unexpected error; see the server log")
    return error_response(500, body, None, request.url.path)


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(ApiError, _on_api_error)
    app.add_exception_handler(RequestValidationError, _on_validation)
    app.add_exception_handler(StarletteHTTPException, _on_http)
    app.add_exception_handler(Exception, _on_anything)


# -- OpenAPI: the error answers of each route ------------------------------------------

_DESCRIPTIONS = {
    400: "The body cannot be parsed: not UTF-8 text, or not in its declared form",
    401: "No or wrong API key (X-API-Key) on a write, or on a read where reads are closed",
    403: "The key lacks the role the operation needs (role_required, naming both), or "
    "writes (or closed reads) are disabled: the server has no API key configured",
    404: "No such resource",
    409: "Not possible in the resource's present state (a run not finished, an alarm "
    "command the twin refuses)",
    413: "The request body exceeds max_body_bytes",
    422: "A field is invalid or a request asks more than a limit allows (named in the body)",
    429: "Too many at once: runs beyond max_concurrent_runs, forecasts beyond the twin's "
    "queue, or failed authentications from this address (auth_max_failures; Retry-After)",
    502: "The twin answered with something that is not a valid message",
    503: "No twin serves this boiler now, or the zenoh session is down",
    504: "The twin did not answer in time",
}

_EXAMPLES: dict[int, dict[str, Any]] = {
    400: {
        "error": "bad_request",
        "message": "the body cannot be parsed (not UTF-8 text, or not the declared form)",
        "field": "body",
    },
    401: {
        "error": "unauthorized",
        "message": "this request needs the X-API-Key header",
        "field": "header.X-API-Key",
    },
    403: {
        "error": "role_required",
        "message": "this needs the operator role; key 'bridge-ro' has viewer",
        "field": "header.X-API-Key",
        "role": "operator",
        "key_id": "bridge-ro",
    },
    404: {"error": "not_found", "message": "no boiler aurora/aux9 is known"},
    409: {"error": "run_not_finished", "message": "run 5f0c… is running (42 %)"},
    413: {
        "error": "body_too_large",
        "message": "the body exceeds the limit max_body_bytes = 1048576",
        "limit": "max_body_bytes",
        "allowed": 1048576,
    },
    422: {
        "error": "validation_error",
        "message": "body.dt_s: Input should be greater than 0",
        "field": "body.dt_s",
        "errors": [
            {
                "field": "body.dt_s",
                "type": "greater_than",
                "message": "Input should be greater than 0",
            }
        ],
    },
    429: {
        "error": "limit_exceeded",
        "message": "2 runs are active; exceeds the limit max_concurrent_runs = 2",
        "limit": "max_concurrent_runs",
        "allowed": 2,
    },
    502: {"error": "twin_bad_reply", "message": "the twin's reply is not a valid forecast"},
    503: {"error": "twin_unavailable", "message": "no twin serves aurora/aux1 now"},
    504: {"error": "twin_timeout", "message": "the twin of aurora/aux1 did not answer in 2 s"},
}


def problem_example(status: int, instance: str = "/v1/boilers/aurora/aux1/state") -> Any:
    """The documented example of a status's problem, with its RFC 9457 members."""
    example = {"errors": [], **_EXAMPLES[status]}
    body = ErrorBody.model_validate(example)
    return {
        **example,
        "type": PROBLEM_TYPE + body.error,
        "title": title_of(body.error),
        "status": status,
        "detail": body.message,
        "instance": instance,
    }


def responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """The OpenAPI ``responses`` entries for these error statuses; 401, 403 and 429 (where
    a key is needed), 413 and 422 (any request can be too large or malformed) always; 400
    is added by api/contract.py to every operation that takes a body. FastAPI writes the
    model under ``application/json``; api/contract.py moves it to problem+json."""
    wanted = sorted({*statuses, 401, 403, 413, 422, 429})
    return {
        s: {
            "model": ErrorBody,
            "description": _DESCRIPTIONS[s],
            "content": {"application/json": {"example": problem_example(s)}},
        }
        for s in wanted
    }


def error_answer(status: int) -> dict[str, Any]:
    """One documented error answer, as it stands in the finished document."""
    return {
        "description": _DESCRIPTIONS[status],
        "content": {
            PROBLEM_JSON: {
                "schema": {"$ref": "#/components/schemas/ErrorBody"},
                "example": problem_example(status),
            }
        },
    }
