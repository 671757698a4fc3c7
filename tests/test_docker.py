"""The container's entry command, run the way the image runs it (no Docker engine here)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import yaml
from support import free_port, healthz_of

from app.config import Settings
from app.runtime import allocator

REPO = Path(__file__).resolve().parents[1]
DOCKERFILE = REPO / "docker" / "Dockerfile"


def dockerfile_env() -> dict[str, str]:
    """The ENV assignments of the Dockerfile (continuation lines joined)."""
    text = DOCKERFILE.read_text().replace("\\\n", " ")
    env: dict[str, str] = {}
    for line in text.splitlines():
        if line.startswith("ENV "):
            env.update(dict(re.findall(r"(\w+)=(\S+)", line)))
    return env


def entry_command() -> list[str]:
    """ENTRYPOINT + CMD as the exec-form lists they are written in."""
    text = DOCKERFILE.read_text()
    entry = yaml.safe_load(re.search(r"^ENTRYPOINT (\[.*\])$", text, re.M).group(1))  # type: ignore[union-attr]
    cmd = yaml.safe_load(re.search(r"^CMD (\[.*\])$", text, re.M).group(1))  # type: ignore[union-attr]
    return entry + cmd


def test_dockerfile_lints_clean() -> None:
    hadolint = shutil.which("hadolint") or str(Path(sys.executable).parent / "hadolint")
    if not Path(hadolint).exists():
        pytest.skip("hadolint is not installed")
    result = subprocess.run([hadolint, str(DOCKERFILE)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_the_image_installs_the_allocator_the_server_runs_on() -> None:
    assert re.search(r"apt-get install -y --no-install-recommends libjemalloc2\b", DOCKERFILE.read_text())


def test_compose_file_runs_api_and_worker_on_one_volume() -> None:
    compose = yaml.safe_load((REPO / "docker" / "compose.yaml").read_text())
    api, worker = compose["services"]["api"], compose["services"]["worker"]
    assert api["command"] == ["serve", "--no-worker"] and worker["command"] == ["worker"]
    assert api["volumes"] == worker["volumes"] == ["vnps-data:/data"]
    assert "vnps-data" in compose["volumes"]
    assert worker["build"]["args"] == {"WITH_TRAINING": "true"}  # the worker can run adaptation jobs
    assert 'ARG WITH_TRAINING=false' in DOCKERFILE.read_text()


def test_scale_compose_file_runs_two_apis_and_two_workers_on_one_postgresql() -> None:
    """docker/compose.scale.yaml: the commands the fleet test runs outside Docker
    (tests/reliability/test_postgres_fleet.py), on one pgvector database and one data volume."""
    compose = yaml.safe_load((REPO / "docker" / "compose.scale.yaml").read_text())
    services = compose["services"]
    db, api, worker = services["db"], services["api"], services["worker"]
    assert db["image"].startswith("pgvector/pgvector:")
    assert api["command"] == ["serve", "--no-worker"] and worker["command"] == ["worker"]
    assert api["deploy"]["replicas"] == worker["deploy"]["replicas"] == 2
    env = db["environment"]
    url = f"postgresql://{env['POSTGRES_USER']}:{env['POSTGRES_PASSWORD']}@db/{env['POSTGRES_DB']}"
    assert api["environment"]["VNPS_DATABASE_URL"] == worker["environment"]["VNPS_DATABASE_URL"] == url
    assert Settings(database_url=url).database_url == url  # a URL the settings take
    assert api["volumes"] == worker["volumes"] == ["vnps-data:/data"] and {"vnps-data", "vnps-db"} <= set(compose["volumes"])
    assert all(s["depends_on"]["db"]["condition"] == "service_healthy" for s in (api, worker))
    assert all(port.startswith("127.0.0.1:") for port in api["ports"])  # published on the host's loopback only
    assert worker["build"]["args"] == {"WITH_TRAINING": "true"}


def test_image_entry_command_serves_health(tmp_path: Path, model_dir: Path) -> None:
    """`vnps serve` with the image's environment (data dir and paths mapped to this checkout)."""
    env = dockerfile_env()
    assert env["VNPS_DATA_DIR"] == "/data" and env["VNPS_HOST"] == "0.0.0.0"
    command = entry_command()
    assert command == ["vnps", "serve"]
    port = free_port()
    run_env = {**os.environ, **env, "VNPS_DATA_DIR": str(tmp_path), "VNPS_HOST": "127.0.0.1",
               "VNPS_PORT": str(port), "VNPS_MIGRATIONS_DIR": str(REPO / "migrations"),
               "VNPS_STATIC_DIR": str(REPO / "static"), "VNPS_MODEL_DIR": str(model_dir)}
    vnps = str(Path(sys.executable).parent / command[0])
    proc = subprocess.Popen([vnps, *command[1:]], env=run_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        health = healthz_of(proc, port)
        assert health["status"] == "ok" and health["worker"] is True
        # the image has jemalloc: `vnps serve` starts itself again on it (VNPS_ALLOCATOR=auto)
        assert health["allocator"] == ("jemalloc" if allocator.jemalloc_library() else "glibc")
        assert (tmp_path / "vnps.db").exists()
        # auth is on in the image: the API refuses a request without a key
        assert httpx.get(f"http://127.0.0.1:{port}/v1/regions", timeout=5).status_code == 401
    finally:
        proc.terminate()
        proc.wait(20)
