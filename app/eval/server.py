"""`python -m app.eval.server`: the service for evaluation runs, in its own process (so its RSS is its own).

Settings come from VNPS_* variables as for `vnps serve`; VNPS_EVAL_PRESET names the engine configuration
of every request and session of this server, one of `app.localize.config.PRESETS` (default "ours"; the
others switch one part of the streaming matcher off, e.g. "ours -sparse").
"""

from __future__ import annotations

import os

import uvicorn

from app.api.app import create_app, server_options
from app.config import Settings
from app.localize.config import PRESETS, EngineConfig

PRESET_VAR = "VNPS_EVAL_PRESET"


def preset_config(name: str) -> EngineConfig:
    """The engine configuration of a named preset; SystemExit for an unknown name."""
    if name not in PRESETS:
        raise SystemExit(f"{PRESET_VAR}={name!r} is not a preset; choose one of {', '.join(map(repr, PRESETS))}")
    return PRESETS[name]


def main() -> None:
    settings = Settings()
    config = preset_config(os.environ.get(PRESET_VAR, "ours"))
    app = create_app(settings, engine_config=config)
    uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning", **server_options(settings))


if __name__ == "__main__":
    main()
