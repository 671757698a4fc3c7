"""Helpers shared by the tests: paths, tiny encoders, settings, GeoTIFF writers and in-process ingestion."""

from __future__ import annotations

import json
import socket
import subprocess
import threading
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import rasterio
import uvicorn
from affine import Affine
from fastapi.testclient import TestClient
from rasterio.crs import CRS

from app.config import Settings
from app.runtime.encoder import Encoders
from app.store import Stores
from app.store.models import Job, Region
from workers.runner import Worker

REPO = Path(__file__).resolve().parents[1]
NAIP_DIR = REPO / "data" / "naip"
NAIP_2012 = NAIP_DIR / "m_4709963_se_14_1_20120731.tif"
NAIP_2020 = NAIP_DIR / "m_4709963_se_14_1_20200831.tif"
SHIPPED_MODELS = REPO / "app" / "assets" / "models"
VNPS = REPO / ".venv" / "bin" / "vnps"
DEMO_ALTITUDES = (380.0, 480.0)
LOCAL_URL = "http://127.0.0.1"  # base URL of in-process test clients
MEAN = [0.485, 0.456, 0.406]
STD = [0.229, 0.224, 0.225]


def shipped_models_present() -> bool:
    """True when the trained encoders and their manifest are in `app/assets/models`."""
    manifest = SHIPPED_MODELS / "manifest.json"
    if not manifest.exists():
        return False
    entries = json.loads(manifest.read_text()).get("encoders", {})
    return all((SHIPPED_MODELS / entries[n]["file"]).exists() for n in ("baseline", "realtime"))


def build_tiny_encoders(out: Path, width: int = 8, extra_convs: int = 0, seed: int = 0) -> Path:
    """Write a random ONNX encoder pair (N x 3 x 96 x 96 `image` -> N x 1000 `embedding`) and its manifest.

    `extra_convs` full-width 3x3 convolutions make the encoders deliberately slower (crash tests).
    """
    import torch
    from torch import nn

    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    encoders: dict[str, dict[str, Any]] = {}
    for name in ("baseline", "realtime"):
        layers: list[nn.Module] = [nn.Conv2d(3, width, 3, stride=2, padding=1), nn.ReLU()]
        for _ in range(extra_convs):
            layers += [nn.Conv2d(width, width, 3, padding=1), nn.ReLU()]
        layers += [
            nn.Conv2d(width, 2 * width, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d(4), nn.Flatten(), nn.Linear(2 * width * 16, 1000),
        ]
        net = nn.Sequential(*layers).eval()
        path = out / f"{name}.onnx"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(net, torch.zeros(1, 3, 96, 96), str(path), input_names=["image"],
                              output_names=["embedding"], dynamic_axes={"image": {0: "n"}, "embedding": {0: "n"}},
                              opset_version=17, dynamo=False)
        encoders[name] = {"file": path.name, "input_size": 96, "mean": MEAN, "std": STD}
    manifest = {"version": f"test-random-{width}-{extra_convs}", "embedding_dim": 1000, "encoders": encoders}
    (out / "manifest.json").write_text(json.dumps(manifest))
    return out


def make_settings(data_dir: Path, model_dir: Path, **overrides: Any) -> Settings:
    """Settings over `data_dir` with auth off, no in-process worker and one onnxruntime thread."""
    base: dict[str, Any] = dict(data_dir=data_dir, model_dir=model_dir, auth=False, run_worker=False,
                                ort_threads=1, encode_batch=16, worker_poll_s=0.05)
    return Settings(**(base | overrides))


def enqueue_ingest(stores: Stores, source: Path, name: str = "test", generation: int = 1,
                   region_id: str | None = None, **params: float) -> tuple[str, Job]:
    """Create a region (unless `region_id` is given) and queue an ingestion of `source`."""
    if region_id is None:
        region_id = stores.regions.create_region(name, params).id
    job = stores.jobs.enqueue("ingest", region_id, {**params, "source": str(source), "generation": generation})
    return region_id, job


def run_jobs(stores: Stores, settings: Settings, encoders: Encoders, job_id: str) -> Job:
    """Run queued jobs in-process until `job_id` has run; returns it."""
    worker = Worker(settings, stores, encoders)
    while (done := worker.run_once()) is not None and done.id != job_id:
        pass
    return stores.jobs.get_job(job_id)


def ingest(stores: Stores, settings: Settings, encoders: Encoders, source: Path, name: str = "test",
           **params: float) -> tuple[Region, Job]:
    """Create a region for `source` and ingest it in-process; returns the region and its job afterwards."""
    region_id, job = enqueue_ingest(stores, source, name, **params)
    job = run_jobs(stores, settings, encoders, job.id)
    return stores.regions.get_region(region_id), job


def ingest_in(data_dir: Path, model_dir: Path, encoders: Encoders, source: Path, name: str,
              **params: float) -> tuple[Settings, Region]:
    """Settings over a fresh `data_dir` with `source` ingested as one region there (the job must succeed)."""
    from app.store import open_stores

    settings = make_settings(data_dir, model_dir)
    stores = open_stores(settings)
    try:
        region, job = ingest(stores, settings, encoders, source, name, **params)
    finally:
        stores.close()
    assert job.state == "succeeded", job.error
    return settings, region


def naip_rgb(window: tuple[int, int, int, int] = (300, 250, 256, 256), path: Path = NAIP_2012) -> np.ndarray:
    """Three bands (3 x H x W uint8) of a real NAIP window (col, row, width, height)."""
    with rasterio.open(path) as src:
        return src.read([1, 2, 3], window=rasterio.windows.Window(*window))


def write_geotiff(path: Path, data: np.ndarray, crs: CRS | str | None, transform: Affine | None,
                  **profile: Any) -> Path:
    """Write `data` (bands x H x W) as a GeoTIFF with the given georeferencing and creation options."""
    count, height, width = data.shape
    options: dict[str, Any] = dict(driver="GTiff", width=width, height=height, count=count, dtype=data.dtype)
    if crs is not None:
        options["crs"] = crs
    if transform is not None:
        options["transform"] = transform
    options |= profile
    with rasterio.open(path, "w", **options) as ds:
        ds.write(data)
    return path


def free_port() -> int:
    """A TCP port free on loopback right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def healthz_of(proc: subprocess.Popen[bytes], port: int, timeout_s: float = 60.0) -> dict[str, Any]:
    """The `/healthz` answer of a server process starting on loopback `port`, once it answers; AssertionError
    with the process's output when it exits or takes longer than `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return dict(httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=2).json())
        except httpx.HTTPError:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(proc.stdout.read().decode() if proc.stdout else "server exited")  # noqa: B904
            time.sleep(0.3)


class ServerThread:
    """A real uvicorn server for `create_app(settings)` in a background thread (on `port`, else a free one)."""

    def __init__(self, settings: Settings, port: int | None = None) -> None:
        from app.api.app import create_app, server_options

        self.port = port or free_port()
        config = uvicorn.Config(create_app(settings), host="127.0.0.1", port=self.port, log_level="warning",
                                **server_options(settings))
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    @property
    def ws_url(self) -> str:
        """Base WebSocket URL of the server."""
        return f"ws://127.0.0.1:{self.port}"

    def __enter__(self) -> ServerThread:
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the test server did not start")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(10)


@contextmanager
def api_client(settings: Settings, headers: dict[str, str] | None = None) -> Iterator[TestClient]:
    """An HTTP client for `create_app(settings)` with its lifespan (stores, worker) running."""
    from app.api.app import create_app

    # the in-process transport reports the server socket from this URL: a loopback one, as on a real server
    with TestClient(create_app(settings), base_url=LOCAL_URL, headers=headers or {}) as client:
        yield client


def wait_job(client: TestClient, job_id: str, timeout_s: float = 60.0) -> dict[str, Any]:
    """Poll `GET /v1/jobs/{id}` until the job ends; returns its last state."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = client.get(f"/v1/jobs/{job_id}").json()
        if job["state"] in ("succeeded", "failed"):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not end within {timeout_s} s")


def centre_frame_jpeg(tif: Path, altitude_m: float = 430.0, heading_deg: float = 30.0, seed: int = 1) -> bytes:
    """A JPEG frame over the centre of a GeoTIFF (the default camera, one seed of its noise)."""
    import cv2

    from app.sim.flight import Camera, load_rgb, render_frame
    from app.sim.route import Pose

    image, transform = load_rgb(tif)
    cx = transform.c + image.shape[1] * transform.a / 2
    cy = transform.f + image.shape[0] * transform.e / 2
    rgb = render_frame(image, transform, Pose(0.0, cx, cy, altitude_m, heading_deg), Camera(),
                       np.random.default_rng(seed))
    return bytes(cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1].tobytes())
