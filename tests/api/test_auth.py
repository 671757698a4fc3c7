"""API keys over HTTP: roles, revocation, `?token=`, and auth off only on loopback."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
from pydantic import ValidationError
from support import VNPS, api_client, make_settings

from app.config import Settings
from app.store import open_stores


@pytest.fixture
def auth_settings(settings: Settings) -> Settings:
    """The test settings with API keys required."""
    return settings.model_copy(update={"auth": True})


def keys(settings: Settings) -> dict[str, tuple[str, str]]:
    """Create one operator and one station key: role -> (key id, secret)."""
    stores = open_stores(settings)
    made = {role: stores.keys.create_key(f"{role}-1", role) for role in ("operator", "station")}  # type: ignore[arg-type]
    stores.close()
    return {role: (key.id, secret) for role, (key, secret) in made.items()}


def bearer(secret: str) -> dict[str, str]:
    """The Authorization header for a key."""
    return {"Authorization": f"Bearer {secret}"}


def test_no_key_is_401(auth_settings: Settings) -> None:
    with api_client(auth_settings) as client:
        for method, url in (("GET", "/v1/regions"), ("GET", "/v1/jobs"), ("POST", "/v1/localize"),
                            ("POST", "/v1/regions"), ("DELETE", "/v1/regions/x")):
            r = client.request(method, url)
            assert r.status_code == 401, (method, url)
            assert r.json()["code"] == "unauthorized" and r.headers["www-authenticate"] == "Bearer"
        r = client.get("/v1/regions", headers={"Authorization": "Basic dXNlcjpwdw=="})
        assert r.status_code == 401 and "Bearer" in r.json()["detail"]
        assert client.get("/v1/regions", headers=bearer("vnps_made_up")).status_code == 401


def test_station_key_reads_and_localizes_but_not_operator_routes(auth_settings: Settings) -> None:
    made = keys(auth_settings)
    with api_client(auth_settings, headers=bearer(made["station"][1])) as client:
        assert client.get("/v1/regions").status_code == 200
        assert client.get("/v1/regions/nope").status_code == 404  # admitted, then not found
        r = client.post("/v1/localize", data={"region_id": "nope"}, files={"image": ("f.png", b"x")})
        assert r.status_code == 404  # admitted, then the region is not found
        for method, url in (("GET", "/v1/jobs"), ("GET", "/v1/jobs/x"), ("POST", "/v1/regions"),
                            ("DELETE", "/v1/regions/x"), ("GET", "/v1/regions/x/jobs")):
            r = client.request(method, url)
            assert r.status_code == 403, (method, url)
            assert r.json() == {"detail": "a station key may not do this; an operator key is needed", "code": "forbidden"}


def test_operator_key_may_do_everything(auth_settings: Settings) -> None:
    made = keys(auth_settings)
    with api_client(auth_settings, headers=bearer(made["operator"][1])) as client:
        assert client.get("/v1/regions").status_code == 200
        assert client.get("/v1/jobs").json() == []
        assert client.get("/v1/jobs/x").status_code == 404
        assert client.delete("/v1/regions/x").status_code == 404
        r = client.post("/v1/regions", data={"name": "x"})
        assert r.status_code == 422 and "exactly one of" in r.json()["detail"]


def test_token_query_parameter_only_for_tiles_and_revocation(auth_settings: Settings) -> None:
    made = keys(auth_settings)
    key_id, secret = made["operator"]
    with api_client(auth_settings) as client:
        refused = client.get("/v1/jobs", params={"token": secret})  # a header can be sent here: no key in URLs
        assert refused.status_code == 401 and "only for WebSockets and tiles" in refused.json()["detail"]
        assert client.get("/v1/regions/nope/tilejson.json", params={"token": secret}).status_code == 404  # admitted
        assert client.get("/v1/regions/nope/tilejson.json").status_code == 401
        assert client.get("/v1/jobs", headers=bearer(secret)).status_code == 200
        assert client.get("/v1/jobs", headers=bearer(made["station"][1])).status_code == 403
        client.app.state.services.stores.keys.revoke_key(key_id)
        r = client.get("/v1/jobs", headers=bearer(secret))
        assert r.status_code == 401 and r.json()["detail"] == "unknown or revoked API key"
        assert client.get("/v1/regions/nope/tilejson.json", params={"token": secret}).status_code == 401
        assert client.get("/v1/regions", headers=bearer(secret)).status_code == 401
        assert client.get("/v1/regions", headers=bearer(made["station"][1])).status_code == 200


def test_auth_off_is_open_on_loopback(settings: Settings) -> None:
    with api_client(settings) as client:  # the test settings run with auth off
        assert client.get("/v1/jobs").status_code == 200
        assert client.get("/healthz").json()["status"] == "ok"


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.10", "::"])
def test_auth_off_refused_off_loopback(host: str, tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match="only allowed when bound to loopback"):
        Settings(auth=False, host=host, data_dir=tmp_path)
    for loopback in ("127.0.0.1", "localhost", "::1"):
        assert Settings(auth=False, host=loopback).auth is False
    assert Settings(auth=True, host=host).host == host


def test_auth_off_from_environment_off_loopback_is_refused(tmp_path: Path, model_dir: Path) -> None:
    env = os.environ | {"VNPS_AUTH": "false", "VNPS_HOST": "0.0.0.0", "VNPS_DATA_DIR": str(tmp_path)}
    run = subprocess.run([str(VNPS), "regions", "list"], env=env, capture_output=True, text=True, timeout=60)
    assert run.returncode != 0 and "only allowed when bound to loopback" in run.stderr


def test_cli_created_station_key_works_once_printed(tmp_path: Path, model_dir: Path) -> None:
    data = tmp_path / "data"
    env = os.environ | {"VNPS_DATA_DIR": str(data), "VNPS_MODEL_DIR": str(model_dir)}
    run = subprocess.run([str(VNPS), "keys", "create", "--role", "station", "--name", "gs-7"], env=env,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    secret = run.stdout.strip().splitlines()[-1]
    assert secret.startswith("vnps_") and run.stdout.count(secret) == 1 and "shown once" in run.stdout
    listed = subprocess.run([str(VNPS), "keys", "list"], env=env, capture_output=True, text=True, timeout=60)
    assert "station" in listed.stdout and "gs-7" in listed.stdout and secret not in listed.stdout
    settings = make_settings(data, model_dir, auth=True)
    with api_client(settings, headers=bearer(secret)) as client:
        assert client.get("/v1/regions").status_code == 200
        assert client.get("/v1/jobs").status_code == 403
