"""Domain errors to HTTP status codes: the one table."""

from __future__ import annotations

import errno
import logging
import uuid

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from app import errors
from app.api.openapi import allowed_methods
from app.localize.cancel import Cancelled

log = logging.getLogger("vnps.api")

STATUS: dict[type[errors.VNPSError], int] = {
    errors.NotFound: 404,
    errors.NotReady: 409,
    errors.TooLarge: 413,
    errors.BadImage: 422,
    errors.BadRaster: 422,
    errors.InvalidInput: 422,
    errors.Unauthorized: 401,
    errors.Forbidden: 403,
    errors.Conflict: 409,
    errors.Busy: 503,
    errors.Unavailable: 503,
}
CODE: dict[type[errors.VNPSError], str] = {
    errors.NotFound: "not_found",
    errors.NotReady: "not_ready",
    errors.TooLarge: "too_large",
    errors.BadImage: "bad_image",
    errors.BadRaster: "bad_raster",
    errors.InvalidInput: "invalid_input",
    errors.Unauthorized: "unauthorized",
    errors.Forbidden: "forbidden",
    errors.Conflict: "conflict",
    errors.Busy: "busy",
    errors.Unavailable: "unavailable",
}


HTTP_CODES = {400: "bad_request", 404: "not_found", 405: "method_not_allowed", 413: "too_large",
              422: "invalid_input", 503: "unavailable"}


def status_of(exc: errors.VNPSError) -> tuple[int, str]:
    """(HTTP status, short code) for a domain error; the most specific class wins."""
    for cls in type(exc).__mro__:
        if cls in STATUS:
            return STATUS[cls], CODE[cls]
    return 500, "internal"


def install(app: FastAPI) -> None:
    """Register the handlers that turn every VNPSError (and bad request field) into `{"detail", "code"}`."""

    async def handle(_: Request, exc: Exception) -> JSONResponse:
        status, code = status_of(exc)  # type: ignore[arg-type]
        headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
        return JSONResponse({"detail": str(exc), "code": code}, status_code=status, headers=headers)

    async def handle_validation(_: Request, exc: Exception) -> JSONResponse:
        # a bad form field gets the same `{"detail": msg, "code"}` body as every other error
        first = exc.errors()[0]  # type: ignore[attr-defined]
        where = ".".join(str(p) for p in first["loc"] if p not in ("body", "query", "path")) or "request"
        return JSONResponse({"detail": f"{where}: {first['msg']}", "code": "invalid_input"}, status_code=422)

    async def handle_unexpected(request: Request, exc: Exception) -> JSONResponse:
        # a full disk is a condition of the server, not a bug: 503 (never the path it happened on)
        if disk_full(exc):
            log.error("%s %s: the disk is full (%s)", request.method, request.url.path, type(exc).__name__)
            return JSONResponse({"detail": "the server's disk is full; try again later", "code": "unavailable"},
                                status_code=503)
        if isinstance(exc, ClientDisconnect):  # nobody is there to read an answer
            return JSONResponse({"detail": "the client went away", "code": "bad_request"}, status_code=400)
        if isinstance(exc, Cancelled):
            return JSONResponse({"detail": "the request was cancelled", "code": "cancelled"}, status_code=503)
        trace = uuid.uuid4().hex[:12]
        log.error("%s %s failed (trace %s)", request.method, request.url.path, trace, exc_info=exc,
                  extra={"trace_id": trace})
        return JSONResponse({"detail": f"internal error (trace {trace})", "code": "internal"}, status_code=500)

    async def handle_http(request: Request, exc: Exception) -> JSONResponse:
        # routing and framework errors (404, 405, an unparsable body) get the same body as every other error
        status = getattr(exc, "status_code", 500)
        detail = str(getattr(exc, "detail", "") or "error")
        headers = dict(getattr(exc, "headers", None) or {})
        if status == 405:
            allowed = allowed_methods(request.app, request.url.path)
            if allowed:
                headers["Allow"] = ", ".join(sorted(allowed))
        return JSONResponse({"detail": detail, "code": HTTP_CODES.get(status, "error")}, status_code=status,
                            headers=headers or None)

    app.add_exception_handler(StarletteHTTPException, handle_http)
    app.add_exception_handler(errors.VNPSError, handle)
    app.add_exception_handler(RequestValidationError, handle_validation)
    app.add_exception_handler(Exception, handle_unexpected)


def disk_full(exc: BaseException) -> bool:
    """Whether an exception says the disk (or a file size limit) is full."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        return True
    return type(exc).__name__ == "OperationalError" and "full" in str(exc)
