"""`Client` and `AsyncClient`: the service's HTTP API (regions, jobs, one-shot fixes) and its stream."""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import NamedTuple, TypeAlias, TypedDict, Unpack
from urllib.parse import quote, urlsplit, urlunsplit

import httpx

from app.client.errors import APIError, JobFailed, error_of
from app.client.stream import JSON, AsyncStream, Stream, stream_url

Progress: TypeAlias = Callable[[JSON], None]
POLL_S = 0.3


class GridFields(TypedDict, total=False):
    """The optional grid fields of an upload (README, "Configuration")."""

    gsd_m: float
    cell_size_m: float
    stride_m: float
    altitude_m_min: float
    altitude_m_max: float
    ground_elevation_m: float  # the region's ground above mean sea level (fixes get altitude_msl_m)


class Prior(NamedTuple):
    """Where a one-shot fix may be: within `radius_m` of (lat, lon)."""

    lat: float
    lon: float
    radius_m: float


def _http_base(base_url: str) -> str:
    parts = urlsplit(base_url.rstrip("/"))
    return urlunsplit(parts._replace(scheme={"ws": "http", "wss": "https"}.get(parts.scheme, parts.scheme)))


def _checked(response: httpx.Response) -> httpx.Response:
    if response.is_error:
        raise APIError(response.status_code, *error_of(response.status_code, response.text))
    return response


def _object(response: httpx.Response) -> JSON:
    body = _checked(response).json()
    if not isinstance(body, dict):
        raise APIError(response.status_code, "bad_response", f"expected a JSON object, got {type(body).__name__}")
    return body


def _list(response: httpx.Response) -> list[JSON]:
    body = _checked(response).json()
    if not isinstance(body, list):
        raise APIError(response.status_code, "bad_response", f"expected a JSON list, got {type(body).__name__}")
    return body


def _upload_form(name: str, fields: GridFields) -> dict[str, str]:
    return {"name": name} | {k: str(v) for k, v in fields.items() if v is not None}


class OneShotFields(TypedDict, total=False):
    """The optional one-shot fields beyond the telemetry (README, "API"); `roll_deg` and `pitch_deg` are the
    camera's attitude away from nadir (README, "Camera attitude")."""

    time_usec: int
    altitude_msl_m: float
    camera_yaw_offset_deg: float
    roll_deg: float
    pitch_deg: float
    tilt_sigma_deg: float


TRACK_FORMATS = {"geojson": "track", "gpx": "track.gpx", "kml": "track.kml"}


def _track_path(session_id: str, format: str) -> str:
    if format not in TRACK_FORMATS:
        raise ValueError(f"unknown track format {format!r}; choose from {', '.join(TRACK_FORMATS)}")
    return f"/v1/sessions/{quote(session_id, safe='')}/{TRACK_FORMATS[format]}"


def _localize_form(region_id: str | None, altitude_m: float | None, heading_deg: float | None, hfov_deg: float | None,
                   prior: tuple[float, float, float] | None, extra: OneShotFields | None = None) -> dict[str, str]:
    values: dict[str, object] = {"altitude_m": altitude_m, "heading_deg": heading_deg, "hfov_deg": hfov_deg}
    values |= dict(extra or {})
    if prior is not None:
        values |= dict(zip(("prior_lat", "prior_lon", "prior_radius_m"), prior, strict=True))
    named = {} if region_id is None else {"region_id": region_id}
    return named | {k: str(v) for k, v in values.items() if v is not None}


def _job_done(job: JSON) -> bool:
    if job["state"] == "failed":
        raise JobFailed(job)
    return bool(job["state"] == "succeeded")


class _Base:
    def __init__(self, base_url: str, api_key: str | None, headers: Mapping[str, str] | None) -> None:
        self.base_url = _http_base(base_url)
        self.headers = dict(headers or {}) | ({"Authorization": f"Bearer {api_key}"} if api_key else {})

    def _url(self, path: str) -> str:
        return self.base_url + path


class Client(_Base):
    """The service over HTTP (httpx.Client) and its stream (websockets.sync); errors raise `APIError`.

    `http`: send the requests through this client instead (e.g. a FastAPI TestClient); it is not closed here.
    """

    def __init__(self, base_url: str, api_key: str | None = None, timeout: float = 60.0, *,
                 headers: Mapping[str, str] | None = None, http: httpx.Client | None = None) -> None:
        super().__init__(base_url, api_key, headers)
        self.timeout = timeout
        self._owned = http is None
        self.http = http if http is not None else httpx.Client(timeout=timeout)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the HTTP connections (not a client given as `http`)."""
        if self._owned:
            self.http.close()

    def regions(self) -> list[JSON]:
        """All regions, newest first."""
        return _list(self.http.get(self._url("/v1/regions"), headers=self.headers))

    def region(self, region_id: str) -> JSON:
        """One region."""
        return _object(self.http.get(self._url(f"/v1/regions/{quote(region_id, safe='')}"), headers=self.headers))

    def find_region(self, name: str) -> JSON | None:
        """The newest ready region called `name`, if any."""
        return next((r for r in self.regions() if r["name"] == name and r["state"] == "ready"), None)

    def delete_region(self, region_id: str) -> None:
        """Delete a region with its vectors, jobs and raster."""
        _checked(self.http.delete(self._url(f"/v1/regions/{quote(region_id, safe='')}"), headers=self.headers))

    def job(self, job_id: str) -> JSON:
        """One job."""
        return _object(self.http.get(self._url(f"/v1/jobs/{quote(job_id, safe='')}"), headers=self.headers))

    def upload_region(self, path: str | os.PathLike[str], name: str, **fields: Unpack[GridFields]) -> JSON:
        """Upload a GeoTIFF as a new region; returns `{"region", "job"}` (the ingestion job is queued)."""
        path = Path(path)
        with path.open("rb") as fh:
            return _object(self.http.post(self._url("/v1/regions"), files={"file": (path.name, fh, "image/tiff")},
                                          data=_upload_form(name, fields), headers=self.headers))

    def wait_job(self, job_id: str, timeout_s: float = 3600.0, on_progress: Progress | None = None,
                 poll_s: float = POLL_S) -> JSON:
        """Poll a job until it succeeds (returns it); `JobFailed` if it fails, TimeoutError past `timeout_s`.

        `on_progress` gets the job at every poll, the last one included."""
        deadline = time.monotonic() + timeout_s
        while True:
            job = self.job(job_id)
            if on_progress is not None:
                on_progress(job)
            if _job_done(job):
                return job
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} did not finish within {timeout_s:g} s (at {job['progress']:.0%})")
            time.sleep(poll_s)

    def add_region(self, path: str | os.PathLike[str], name: str, *, timeout_s: float = 3600.0,
                   on_progress: Progress | None = None, poll_s: float = POLL_S, **fields: Unpack[GridFields]) -> JSON:
        """Upload a GeoTIFF and wait for its ingestion; returns the ready region."""
        created = self.upload_region(path, name, **fields)
        self.wait_job(created["job"]["id"], timeout_s, on_progress, poll_s)
        return self.region(created["region"]["id"])

    def localize(self, region_id: str | None, image: bytes, altitude_m: float | None = None,
                 heading_deg: float | None = None, hfov_deg: float | None = None,
                 prior: tuple[float, float, float] | None = None,
                 **extra: Unpack[OneShotFields]) -> JSON:
        """One-shot fix of an encoded image (JPEG/PNG/TIFF); `prior` is (lat, lon, radius_m), see `Prior`."""
        form = _localize_form(region_id, altitude_m, heading_deg, hfov_deg, prior, extra)
        return _object(self.http.post(self._url("/v1/localize"), files={"image": ("frame.jpg", image, "image/jpeg")},
                                      data=form, headers=self.headers))

    def stream(self, region_id: str | None, timeout: float | None = None, camera_yaw_offset_deg: float | None = None,
               *, handover: bool = False, prior: tuple[float, float, float] | None = None) -> Stream:
        """A streaming session on a region (None: the server chooses; see `stream_url`), opened by `with` (or
        `open()`); `timeout` bounds each answer."""
        return Stream(stream_url(self.base_url, region_id, camera_yaw_offset_deg, handover=handover, prior=prior),
                      self.headers,
                      self.timeout if timeout is None else timeout)

    def sessions(self) -> list[JSON]:
        """Live, then recently closed, streaming sessions."""
        return _list(self.http.get(self._url("/v1/sessions"), headers=self.headers))

    def session(self, session_id: str) -> JSON:
        """One live or recently closed session."""
        return _object(self.http.get(self._url(f"/v1/sessions/{quote(session_id, safe='')}"), headers=self.headers))

    def track(self, session_id: str, format: str = "geojson") -> JSON | bytes:
        """A session's track: GeoJSON (a dict), or the bytes of a `gpx` or `kml` document."""
        response = _checked(self.http.get(self._url(_track_path(session_id, format)), headers=self.headers))
        return _object(response) if format == "geojson" else response.content

    def report_gnss(self, session_id: str, report: Mapping[str, object]) -> JSON:
        """Record a GNSS comparison on a session (`POST /v1/sessions/{id}/gnss`); returns the session."""
        return _object(self.http.post(self._url(f"/v1/sessions/{quote(session_id, safe='')}/gnss"), json=dict(report),
                                      headers=self.headers))


class AsyncClient(_Base):
    """`Client` over httpx.AsyncClient and websockets' asyncio client: the same methods, as coroutines."""

    def __init__(self, base_url: str, api_key: str | None = None, timeout: float = 60.0, *,
                 headers: Mapping[str, str] | None = None, http: httpx.AsyncClient | None = None) -> None:
        super().__init__(base_url, api_key, headers)
        self.timeout = timeout
        self._owned = http is None
        self.http = http if http is not None else httpx.AsyncClient(timeout=timeout)

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        """Close the HTTP connections (not a client given as `http`)."""
        if self._owned:
            await self.http.aclose()

    async def regions(self) -> list[JSON]:
        """All regions, newest first."""
        return _list(await self.http.get(self._url("/v1/regions"), headers=self.headers))

    async def region(self, region_id: str) -> JSON:
        """One region."""
        return _object(await self.http.get(self._url(f"/v1/regions/{quote(region_id, safe='')}"), headers=self.headers))

    async def find_region(self, name: str) -> JSON | None:
        """The newest ready region called `name`, if any."""
        return next((r for r in await self.regions() if r["name"] == name and r["state"] == "ready"), None)

    async def delete_region(self, region_id: str) -> None:
        """Delete a region with its vectors, jobs and raster."""
        _checked(await self.http.delete(self._url(f"/v1/regions/{quote(region_id, safe='')}"), headers=self.headers))

    async def job(self, job_id: str) -> JSON:
        """One job."""
        return _object(await self.http.get(self._url(f"/v1/jobs/{quote(job_id, safe='')}"), headers=self.headers))

    async def upload_region(self, path: str | os.PathLike[str], name: str, **fields: Unpack[GridFields]) -> JSON:
        """Upload a GeoTIFF as a new region; returns `{"region", "job"}` (the ingestion job is queued)."""
        path = Path(path)
        with path.open("rb") as fh:
            return _object(await self.http.post(self._url("/v1/regions"), files={"file": (path.name, fh, "image/tiff")},
                                                data=_upload_form(name, fields), headers=self.headers))

    async def wait_job(self, job_id: str, timeout_s: float = 3600.0, on_progress: Progress | None = None,
                       poll_s: float = POLL_S) -> JSON:
        """Poll a job until it succeeds (returns it); `JobFailed` if it fails, TimeoutError past `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while True:
            job = await self.job(job_id)
            if on_progress is not None:
                on_progress(job)
            if _job_done(job):
                return job
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} did not finish within {timeout_s:g} s (at {job['progress']:.0%})")
            await asyncio.sleep(poll_s)

    async def add_region(self, path: str | os.PathLike[str], name: str, *, timeout_s: float = 3600.0,
                         on_progress: Progress | None = None, poll_s: float = POLL_S,
                         **fields: Unpack[GridFields]) -> JSON:
        """Upload a GeoTIFF and wait for its ingestion; returns the ready region."""
        created = await self.upload_region(path, name, **fields)
        await self.wait_job(created["job"]["id"], timeout_s, on_progress, poll_s)
        return await self.region(created["region"]["id"])

    async def localize(self, region_id: str | None, image: bytes, altitude_m: float | None = None,
                       heading_deg: float | None = None, hfov_deg: float | None = None,
                       prior: tuple[float, float, float] | None = None, **extra: Unpack[OneShotFields]) -> JSON:
        """One-shot fix of an encoded image (JPEG/PNG/TIFF); `prior` is (lat, lon, radius_m), see `Prior`."""
        form = _localize_form(region_id, altitude_m, heading_deg, hfov_deg, prior, extra)
        return _object(await self.http.post(self._url("/v1/localize"),
                                            files={"image": ("frame.jpg", image, "image/jpeg")}, data=form,
                                            headers=self.headers))

    def stream(self, region_id: str | None, timeout: float | None = None,
               camera_yaw_offset_deg: float | None = None, *, handover: bool = False,
               prior: tuple[float, float, float] | None = None) -> AsyncStream:
        """A streaming session on a region (None: the server chooses; see `stream_url`), opened by `async with`
        (or `await open()`); `timeout` bounds each answer."""
        return AsyncStream(stream_url(self.base_url, region_id, camera_yaw_offset_deg, handover=handover,
                                      prior=prior), self.headers,
                           self.timeout if timeout is None else timeout)

    async def sessions(self) -> list[JSON]:
        """Live, then recently closed, streaming sessions."""
        return _list(await self.http.get(self._url("/v1/sessions"), headers=self.headers))

    async def session(self, session_id: str) -> JSON:
        """One live or recently closed session."""
        return _object(await self.http.get(self._url(f"/v1/sessions/{quote(session_id, safe='')}"),
                                           headers=self.headers))

    async def track(self, session_id: str, format: str = "geojson") -> JSON | bytes:
        """A session's track: GeoJSON (a dict), or the bytes of a `gpx` or `kml` document."""
        response = _checked(await self.http.get(self._url(_track_path(session_id, format)), headers=self.headers))
        return _object(response) if format == "geojson" else response.content

    async def report_gnss(self, session_id: str, report: Mapping[str, object]) -> JSON:
        """Record a GNSS comparison on a session (`POST /v1/sessions/{id}/gnss`); returns the session."""
        return _object(await self.http.post(self._url(f"/v1/sessions/{quote(session_id, safe='')}/gnss"),
                                            json=dict(report), headers=self.headers))


