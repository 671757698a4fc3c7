"""Domain errors to HTTP status codes: the one table."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from app import errors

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

    app.add_exception_handler(errors.VNPSError, handle)
    app.add_exception_handler(RequestValidationError, handle_validation)
