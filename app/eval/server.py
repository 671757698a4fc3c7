"""`python -m app.eval.server`: the service for evaluation runs, in its own process (so its RSS is its own).

Settings come from VNPS_* variables as for `vnps serve`; VNPS_EVAL_STREAM (JSON, e.g. {"sparse": false})
turns ablation switches of StreamConfig off for every session of this server.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import AsyncIterator
from dataclasses import replace

import uvicorn
from fastapi import FastAPI

from app.api.app import create_app
from app.config import Settings
from app.localize.session import StreamConfig


def eval_app(settings: Settings, switches: dict[str, bool]) -> FastAPI:
    """`create_app(settings)` whose engine runs StreamConfig with `switches` applied."""
    app = create_app(settings)
    inner = app.router.lifespan_context

    @contextlib.asynccontextmanager
    async def lifespan(a: FastAPI) -> AsyncIterator[None]:
        async with inner(a):
            a.state.services.engine.stream_config = replace(StreamConfig(), **switches)
            yield

    app.router.lifespan_context = lifespan
    return app


def main() -> None:
    settings = Settings()
    switches = json.loads(os.environ.get("VNPS_EVAL_STREAM", "{}"))
    uvicorn.run(eval_app(settings, switches), host=settings.host, port=settings.port, log_level="warning")


if __name__ == "__main__":
    main()
