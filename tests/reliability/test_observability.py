"""`/metrics` in the Prometheus format, `/readyz` apart from `/healthz`, request ids, JSON log lines."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import httpx
from prometheus_client.parser import text_string_to_metric_families
from support import ServerThread, api_client, make_settings

from app.api.logs import JsonFormatter, Redact, log_config, request_id
from app.config import Settings
from app.store.models import Region


def test_metrics_count_requests_frames_stages_jobs_and_the_cache(naip_region: tuple[Settings, Region],
                                                                  frame: bytes) -> None:
    settings, region = naip_region
    with ServerThread(settings) as server:
        base = f"http://127.0.0.1:{server.port}"
        fix = httpx.post(f"{base}/v1/localize", data={"region_id": region.id, "altitude_m": "400", "heading_deg": "0"},
                         files={"image": ("f.jpg", frame, "image/jpeg")}, timeout=60)
        httpx.get(f"{base}/v1/regions/nope")
        scrape = httpx.get(f"{base}/metrics")
    assert fix.status_code == 200
    assert scrape.status_code == 200 and scrape.headers["content-type"].startswith("text/plain")
    samples = {(s.name, tuple(sorted(s.labels.items()))): s.value
               for family in text_string_to_metric_families(scrape.text) for s in family.samples}
    assert samples[("vnps_http_requests_total", (("method", "POST"), ("route", "/v1/localize"), ("status", "200")))] == 1
    assert samples[("vnps_http_requests_total",
                    (("method", "GET"), ("route", "/v1/regions/{region_id}"), ("status", "404")))] == 1
    assert samples[("vnps_oneshots_total", (("outcome", fix.json()["status"]),))] == 1
    assert samples[("vnps_stage_seconds_count", (("kind", "oneshot"), ("stage", "verify")))] == 1
    assert samples[("vnps_sessions", ())] == 0
    assert samples[("vnps_regions", (("state", "ready"),))] >= 1
    assert samples[("vnps_jobs", (("kind", "ingest"), ("state", "succeeded")))] >= 1
    assert samples[("vnps_region_cache_loads_total", ())] == 1
    assert ("vnps_frames_skipped_total", ()) in samples


def test_readyz_is_503_until_the_models_load_and_healthz_stays_live(tmp_path: Path, model_dir: Path) -> None:
    missing = make_settings(tmp_path / "data", tmp_path / "no-models")
    with api_client(missing) as client:
        ready, live = client.get("/readyz"), client.get("/healthz")
    assert ready.status_code == 503 and ready.json()["status"] == "not_ready"
    assert ready.json()["checks"]["database"] == "ok" and ready.json()["checks"]["models"] != "ok"
    assert live.status_code == 200 and live.json()["status"] == "degraded"
    with api_client(make_settings(tmp_path / "data2", model_dir)) as client:
        ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json() == {
        "status": "ready", "checks": {"database": "ok", "migrations": "ok", "models": "ok"}}


def test_requests_carry_an_id_and_json_logs_carry_it(settings: Settings) -> None:
    with api_client(settings) as client:
        given = client.get("/healthz", headers={"X-Request-ID": "abc-123"})
        made = client.get("/healthz")
    assert given.headers["x-request-id"] == "abc-123"
    assert len(made.headers["x-request-id"]) == 16
    token = request_id.set("abc-123")
    try:
        record = logging.LogRecord("vnps.api", logging.INFO, __file__, 1, "GET %s", ("/x?token=vnps_secret",), None)
        Redact().filter(record)
        line = json.loads(JsonFormatter().format(record))
    finally:
        request_id.reset(token)
    assert line["message"] == "GET /x?token=***" and line["request_id"] == "abc-123" and line["level"] == "info"
    config = log_config(settings.model_copy(update={"log_format": "json"}))
    assert config["formatters"]["default"]["()"].endswith("JsonFormatter")
