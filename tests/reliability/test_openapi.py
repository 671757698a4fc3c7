"""The OpenAPI document tells the truth: schemathesis, an API client nobody here wrote, runs every check
against a live `vnps serve` with a ready region and an operator key, for a bounded number of examples."""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from app.config import Settings
from app.store import open_stores
from app.store.models import Region
from reliability.servers import ServerProcess

MAX_EXAMPLES = 12
CONFIG = Path(__file__).with_name("schemathesis.toml")
TIME_BUDGET_S = 75


@pytest.fixture(scope="module")
def fuzzed(
    naip_region: tuple[Settings, Region], tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[tuple[ServerProcess, str]]:
    """A server with auth on over a copy of the NAIP data directory (the fuzzer may delete what it finds)."""
    settings, _ = naip_region
    data = tmp_path_factory.mktemp("fuzz") / "data"
    shutil.copytree(settings.data_dir, data)
    copy = settings.model_copy(update={"data_dir": data, "auth": True})
    stores = open_stores(copy)
    _, secret = stores.keys.create_key("fuzzer", "operator")
    stores.close()
    with ServerProcess(copy, data.parent / "server.log") as server:
        yield server, secret


def test_the_document_declares_security_errors_and_operation_ids(fuzzed: tuple[ServerProcess, str]) -> None:
    server, _ = fuzzed
    doc = httpx.get(f"{server.url}/openapi.json").json()
    assert {"HTTPBearer", "APIKeyQuery"} <= set(doc["components"]["securitySchemes"])
    for path, methods in doc["paths"].items():
        for method, op in methods.items():
            assert op["operationId"] and " " not in op["operationId"], (path, method)
            if path.startswith("/v1/"):
                assert op.get("security"), (path, method)
                for status in ("401", "403"):
                    body = op["responses"][status]["content"]["application/json"]["schema"]
                    assert body == {"$ref": "#/components/schemas/ErrorBody"}, (path, method, status)


def test_schemathesis_finds_no_server_error_and_no_schema_violation(fuzzed: tuple[ServerProcess, str],
                                                                    tmp_path: Path) -> None:
    server, secret = fuzzed
    report = tmp_path / "schemathesis.txt"
    run = subprocess.run(
        [sys.executable, "-m", "schemathesis.cli", "--config-file", str(CONFIG), "run", f"{server.url}/openapi.json",
         "--checks", "all",
         "--max-examples", str(MAX_EXAMPLES), "--workers", "1", "--max-time", str(TIME_BUDGET_S),
         "--request-timeout", "60", "--seed", "1", "--suppress-health-check", "all",
         "-H", f"Authorization: Bearer {secret}"],
        capture_output=True, text=True, timeout=TIME_BUDGET_S + 120,
    )
    report.write_text(run.stdout + run.stderr)
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]
    assert server.alive()
