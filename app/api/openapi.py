"""What the OpenAPI document says beyond the routes themselves: error answers, form bodies, examples."""

from __future__ import annotations

import re
from typing import Any

from fastapi import FastAPI
from fastapi.routing import APIRoute
from pydantic import BaseModel

from app.api.schemas import ErrorBody

WHY = {
    400: "the request is malformed (not a form, an unreadable body)",
    401: "missing, malformed, unknown or revoked API key (`WWW-Authenticate: Bearer`)",
    403: "the key's role may not do this; or, with auth off, a foreign Host or Origin",
    404: "unknown region, job, session or tile",
    409: "the region is not ready (`not_ready`) or another job runs on it (`conflict`)",
    413: "the upload, image or request is over a configured limit (`too_large`)",
    422: "a field, image or raster that is malformed or out of range (`invalid_input`, `bad_image`, `bad_raster`)",
    503: "a capacity limit, a missing optional part, or a full disk (`busy`, `unavailable`)",
}
AUTHED = (401, 403)  # every route behind a key
BODY = (400, 413, 422)  # every route that reads a body


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses` entries for these error statuses, each with the `{"detail", "code"}` body."""
    return {code: {"model": ErrorBody, "description": WHY[code]} for code in codes}


def operation_id(route: APIRoute) -> str:
    """Operation ids are the route functions' names (`upload_region`, `localize`, ...)."""
    return route.name


def form_body(model: type[BaseModel], file_field: str, file_required: bool, file_doc: str) -> dict[str, Any]:
    """An `openapi_extra` request body: a multipart form with `model`'s fields and one file part."""
    schema = model.model_json_schema()
    properties: dict[str, Any] = {}
    for name, prop in schema.get("properties", {}).items():
        branches = [b for b in prop.get("anyOf", [prop]) if b.get("type") != "null"]
        clean = {k: v for k, v in (branches[0] if branches else prop).items() if k != "title"}
        if "description" in prop:
            clean["description"] = prop["description"]
        properties[name] = clean
    properties[file_field] = {"type": "string", "format": "binary", "description": file_doc}
    required = list(schema.get("required", [])) + ([file_field] if file_required else [])
    body: dict[str, Any] = {"type": "object", "properties": properties}
    if required:
        body["required"] = required
    return {"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": body}}}}


def allowed_methods(app: FastAPI, path: str) -> set[str]:
    """The methods the API documents for `path` (empty: no documented path matches it)."""
    table: list[tuple[re.Pattern[str], set[str]]] | None = getattr(app.state, "method_table", None)
    if table is None:
        table = []
        for template, operations in app.openapi().get("paths", {}).items():
            pattern = re.compile("^" + re.sub(r"\\\{[^}]+\\\}", "[^/]+", re.escape(template)) + "$")
            methods = {m.upper() for m in operations}
            table.append((pattern, methods | ({"HEAD"} if "GET" in methods else set())))
        app.state.method_table = table
    return {m for pattern, methods in table if pattern.match(path) for m in methods}


def install(app: FastAPI) -> None:
    """Make the generated document say what the API does: every 422 has the `{"detail", "code"}` body
    (FastAPI's default validation-error schema is never what it sends)."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        doc = generate()
        error = {"content": {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorBody"}}}}
        for methods in doc.get("paths", {}).values():
            for op in methods.values():
                response = op.get("responses", {}).get("422")
                if response is not None and "HTTPValidationError" in str(response):
                    op["responses"]["422"] = {"description": WHY[422], **error}
        schemas = doc.get("components", {}).get("schemas", {})
        for name in ("HTTPValidationError", "ValidationError"):
            schemas.pop(name, None)
        if "ErrorBody" not in schemas:
            schemas["ErrorBody"] = ErrorBody.model_json_schema()
        app.openapi_schema = doc
        return doc

    app.openapi = openapi  # type: ignore[method-assign]
