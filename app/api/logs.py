"""Log lines: API keys redacted everywhere (uvicorn's access log included), request and session ids on
every line, and JSON lines as an option (`VNPS_LOG_FORMAT=json`)."""

from __future__ import annotations

import json
import logging
import re
import time
from contextvars import ContextVar
from typing import Any

from app.config import Settings

request_id: ContextVar[str | None] = ContextVar("vnps_request_id", default=None)
session_id: ContextVar[str | None] = ContextVar("vnps_session_id", default=None)

SECRET = re.compile(r"(token=|[Bb]earer\s+|vnps_)[A-Za-z0-9_\-.~%]+")
SERVER_LOGGERS = ("uvicorn", "uvicorn.access", "uvicorn.error", "vnps", "vnps.worker", "vnps.api")
TEXT_FORMAT = "%(asctime)s %(levelname)s %(name)s%(ids)s: %(message)s"


def redact(text: str) -> str:
    """`text` with every API key (`?token=...`, `Bearer ...`, `vnps_...`) replaced by `***`."""
    return SECRET.sub(lambda m: m.group(1) + "***" if not m.group(1).startswith("vnps_") else "vnps_***", text)


class Redact(logging.Filter):
    """Redacts keys in a record's message and arguments, and adds its request and session ids."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):  # redacted in place: formatters such as uvicorn's unpack them
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: redact(v) if isinstance(v, str) else v for k, v in record.args.items()}
        rid = getattr(record, "request_id", None) or request_id.get()
        sid = getattr(record, "session_id", None) or session_id.get()
        ids = [f"{k}={v}" for k, v in (("request", rid), ("session", sid)) if v]
        record.__dict__.update(request_id=rid, session_id=sid, ids=f" [{' '.join(ids)}]" if ids else "")
        return True


class JsonFormatter(logging.Formatter):
    """One JSON object per line: time, level, logger, message, ids, and the trace of an exception."""

    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, Any] = {
            "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(), "logger": record.name, "message": record.getMessage(),
        }
        for key in ("request_id", "session_id", "trace_id"):
            value = getattr(record, key, None)
            if value:
                entry[key] = value
        if record.exc_info:
            entry["exception"] = redact(self.formatException(record.exc_info))
        return json.dumps(entry)


class TextFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        record.__dict__.setdefault("ids", "")
        return redact(super().format(record))


def install_redaction() -> None:
    """Put the redacting filter on the server's loggers (idempotent)."""
    for name in SERVER_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(f, Redact) for f in logger.filters):
            logger.addFilter(Redact())


def log_config(settings: Settings, level: str = "info") -> dict[str, Any]:
    """A `logging.config.dictConfig` for uvicorn and the service, text or JSON lines."""
    formatter = {"()": f"{__name__}.JsonFormatter"} if settings.log_format == "json" else {
        "()": f"{__name__}.TextFormatter", "fmt": TEXT_FORMAT}
    handler = {"class": "logging.StreamHandler", "formatter": "default", "stream": "ext://sys.stderr",
               "filters": ["redact"]}
    loggers = {name: {"handlers": ["default"], "level": level.upper(), "propagate": False}
               for name in ("uvicorn", "uvicorn.access", "uvicorn.error", "vnps")}
    loggers["uvicorn.error"]["handlers"] = []  # uvicorn.error propagates to uvicorn
    loggers["uvicorn.error"]["propagate"] = True
    return {"version": 1, "disable_existing_loggers": False, "filters": {"redact": {"()": f"{__name__}.Redact"}},
            "formatters": {"default": formatter}, "handlers": {"default": handler}, "loggers": loggers}
