"""The client's exceptions: every error answer of the service is an `APIError` (status, code, detail)."""

from __future__ import annotations

import json
from typing import Any


class APIError(Exception):
    """An error answer of the service: HTTP `status` (None on a stream), `code` and `detail` of its body."""

    def __init__(self, status: int | None, code: str, detail: str) -> None:
        super().__init__(f"{code}: {detail}" if status is None else f"{status} {code}: {detail}")
        self.status, self.code, self.detail = status, code, detail


class StreamRefused(APIError):
    """The stream's first message was an `error` (busy, unauthorized, unknown region...): that `message`, the
    connection's `close_code`; or its handshake failed with HTTP `status`."""

    def __init__(self, status: int | None, code: str, detail: str, close_code: int | None = None,
                 message: dict[str, Any] | None = None) -> None:
        super().__init__(status, code, f"the server refused the stream: {detail}")
        self.close_code, self.message = close_code, message


class JobFailed(APIError):
    """A job ended `failed`; `job` is its last state and `detail` its error."""

    def __init__(self, job: dict[str, Any]) -> None:
        super().__init__(None, "job_failed", f"job {job.get('id')} ({job.get('kind')}) failed: {job.get('error')}")
        self.job = job


def error_of(status: int, text: str) -> tuple[str, str]:
    """(code, detail) of an error body `{"detail", "code"}`, or of whatever else came back."""
    try:
        body = json.loads(text)
    except ValueError:
        return f"http_{status}", text
    if not isinstance(body, dict):
        return f"http_{status}", text
    detail = body.get("detail")
    return str(body.get("code") or f"http_{status}"), detail if isinstance(detail, str) else json.dumps(detail)


