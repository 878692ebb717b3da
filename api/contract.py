"""The versioned contract: where the routes are mounted, their operation ids, and the
OpenAPI document as clients get it.

Every resource is served under ``/v1`` (``V1``); the paths from before the version
(``/boilers/...``, ``/alarms/...``) still answer, the same handlers, and are marked
``deprecated`` in the document. ``/health`` and ``/metrics`` stay at the root too, not
deprecated: probes and Prometheus scrape them there.

Operation ids are the handlers' names in camel case (``get_boiler_state`` →
``getBoilerState``), ``Unversioned`` appended for the old paths. The document is
FastAPI's, finished by ``finish``: error answers as ``application/problem+json``, a 400
on every operation that reads a body, the cross-field rules an operation checks beyond
its schema (``x-rules``) written into its description and its 422, a
``servers`` entry, the role each operation needs (``x-role``, from its dependencies),
and, where a write may come with no owner to act for, ``user`` required in the
operator's notes (the server asks it then).
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi.routing import APIRoute, iter_route_contexts

from api.errors import PROBLEM_JSON, error_answer
from api.identities import Role, rank
from api.settings import ApiSettings
from twin_core.twin.bounds import MAX_FORECAST_HORIZON_S

V1 = "/v1"
RULES = "x-rules"
"""The operation extension listing the rules it checks beyond its schema, across fields
(since_s ≤ until_s) or against the server's limits, that a JSON Schema cannot state;
each broken one is a 422 naming its field."""

ROLE = "x-role"
"""The operation extension naming the role a key needs for it (api/identities.py)."""

ROOT_PATHS = ("/health", "/metrics")
"""Unversioned paths that are not deprecated."""

NOTES = ("OperatorNote", "ReasonedNote", "ShelveRequest")
"""The request bodies that carry an operator's ``user``."""


def operation_id(route: APIRoute) -> str:
    """``get_boiler_state`` → ``getBoilerState`` (under /v1), ``getBoilerStateUnversioned``
    (the old path)."""
    first, *rest = route.name.split("_")
    name = first + "".join(part.capitalize() for part in rest)
    return name if route.path.startswith(V1 + "/") else name + "Unversioned"


def role_of(route: Any) -> Role | None:
    """The highest role a route's dependencies need (api.deps.NEEDS; None: none);
    ``route``: an APIRoute, or FastAPI's RouteContext of one as mounted."""
    found: list[Role] = []
    stack = [route.dependant]
    while stack:
        dep = stack.pop()
        needed: Role | None = getattr(dep.call, "role", None)
        if needed is not None:
            found.append(needed)
        stack.extend(dep.dependencies)
    if not found:
        return None
    top: Role = max(found, key=rank)
    return top


def _role(op: dict[str, Any], role: Role) -> None:
    op[ROLE] = role
    above = "" if role == "admin" else " or above"
    text = f"**Role:** `{role}`{above} (a key in X-API-Key)."
    op["description"] = f"{op.get('description', '')}\n\n{text}".lstrip()


def rules(*texts: str) -> dict[str, Any]:
    """``openapi_extra`` of an operation that checks these rules beyond its schema."""
    return {RULES: list(texts)}


def _problem_json(answer: dict[str, Any]) -> None:
    content = answer.get("content", {})
    if "application/json" in content:
        content[PROBLEM_JSON] = content.pop("application/json")


def _user_required(schemas: dict[str, Any]) -> None:
    for name in NOTES:
        schema = schemas.get(name)
        if schema is None:
            continue
        user = schema["properties"]["user"]
        plain = next(s for s in user.pop("anyOf") if s.get("type") == "string")
        user.update(plain)
        user.pop("default", None)
        schema["required"] = sorted({*schema.get("required", []), "user"})


def _cap(schema: dict[str, Any], maximum: float) -> None:
    """``maximum`` on a number schema, or on the number branch of ``number | null``."""
    for branch in schema.get("anyOf", [schema]):
        if branch.get("type") == "number":
            branch["maximum"] = min(branch.get("maximum", maximum), maximum)


def _horizon_limit(doc: dict[str, Any], settings: ApiSettings) -> None:
    """The server's horizon limit (max_horizon_s, and the bus's) stated in the schema."""
    limit = min(settings.max_horizon_s, MAX_FORECAST_HORIZON_S)
    for item in doc["paths"].values():
        for op in item.values():
            for param in op.get("parameters", []):
                if param["name"] == "horizon_s":
                    _cap(param["schema"], limit)
    plan = doc["components"]["schemas"].get("WhatIfPlan")
    if plan is not None:
        _cap(plan["properties"]["horizon_s"], limit)


def servers(settings: ApiSettings) -> list[dict[str, str]]:
    """The ``servers`` entry: ``public_url`` where set, else this server (relative)."""
    if settings.public_url:
        return [{"url": settings.public_url, "description": "the API (public_url)"}]
    return [{"url": "/", "description": "this server (where the document was fetched)"}]


def finish(
    doc: dict[str, Any], settings: ApiSettings, roles: dict[str, Role] | None = None
) -> dict[str, Any]:
    """FastAPI's document as the contract states it (see the module's docstring);
    ``roles``: the role each operation (by id) needs."""
    for path, item in doc["paths"].items():
        for op in item.values():
            role = (roles or {}).get(op["operationId"])
            if role is not None:
                _role(op, role)
            if not path.startswith(V1 + "/") and path not in ROOT_PATHS:
                op["deprecated"] = True
            answers = op["responses"]
            for status, answer in answers.items():
                if int(status) >= 400:
                    _problem_json(answer)
            if "requestBody" in op and "400" not in answers:
                answers["400"] = error_answer(400)
            texts = op.get(RULES)
            if texts:
                listed = "; ".join(texts)
                answers["422"]["description"] += (
                    f"; or a rule beyond the schema is broken: {listed}"
                )
                op["description"] = (
                    (
                        op.get("description", "")
                        + "\n\n**Rules beyond the schema** (422 if broken): "
                    ).lstrip()
                    + listed
                    + "."
                )
    doc["paths"] = dict(sorted(doc["paths"].items(), key=lambda kv: not kv[0].startswith(V1)))
    if settings.ownerless_writes:
        _user_required(doc["components"]["schemas"])
    _horizon_limit(doc, settings)
    return doc


def install_document(app: FastAPI, settings: ApiSettings) -> None:
    """Serve ``finish``'s document at /openapi.json (built once, at the first ask)."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            doc = get_openapi(
                title=app.title,
                version=app.version,
                openapi_version=app.openapi_version,
                description=app.description,
                routes=app.routes,
                tags=app.openapi_tags,
                servers=app.servers,
            )
            roles = {  # each route as mounted, with the routers' dependencies
                route.unique_id: role
                for route in iter_route_contexts(app.routes)
                if isinstance(route.original_route, APIRoute)
                and (role := role_of(route)) is not None
            }
            app.openapi_schema = finish(doc, settings, roles)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]  # FastAPI's documented override
