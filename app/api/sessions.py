"""Streaming sessions and their tracks (GeoJSON, GPX, KML), for the viewer; GNSS reports from bridges.

The engine forgets a session when its stream closes. So that a viewer can still show a flight that just
ended (after a page reload too), the app keeps the last few closed sessions for a while
(`SessionArchive`); the stream registers each session when it opens and when it closes.

`POST /v1/sessions/{id}/gnss` records what a bridge (`vnps bridge`) found when it compared the
autopilot's own GNSS with the visual fixes: the session's `gnss` field then says whether they agree,
how often they stopped agreeing, and the last report (see the README, "Connecting an autopilot").
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, Literal

from fastapi import APIRouter, FastAPI, Request, Response
from pydantic import BaseModel, Field

from app.api.deps import ServicesDep, StationDep
from app.api.openapi import AUTHED, BODY, errors
from app.api.session_registry import SessionMirror, last_fix_of, uncertainty_of
from app.api.trackfiles import GPX_TYPE, KML_TYPE, gpx, kml
from app.errors import NotFound
from app.localize.engine import Engine
from app.localize.frame import MAX_TIME_USEC
from app.localize.roaming import LiveSession
from app.store.models import SessionRecord

router = APIRouter(prefix="/v1/sessions", tags=["sessions"], dependencies=[StationDep])

KEEP_CLOSED_S = 600.0
KEEP_CLOSED_MAX = 20


GnssState = Literal["agree", "disagree", "unknown"]


class GnssReport(BaseModel):
    """A bridge's comparison of the autopilot's own GNSS with the session's visual fixes."""

    model_config = {"extra": "forbid"}

    state: GnssState = Field(description="agree, disagree (beyond both uncertainties for several frames), unknown")
    time_usec: int | None = Field(None, ge=0, le=MAX_TIME_USEC, description="capture time of the frame compared")
    distance_m: float | None = Field(None, ge=0, le=2e7, description="GNSS position to visual fix, metres")
    gnss_lat: float | None = Field(None, ge=-90, le=90)
    gnss_lon: float | None = Field(None, ge=-180, le=180)
    gnss_uncertainty_m: float | None = Field(None, ge=0, le=1e6, description="95 % radius of the GNSS position")
    fix_uncertainty_m: float | None = Field(None, ge=0, le=1e6, description="95 % radius of the visual fix")
    frames: int = Field(0, ge=0, le=10**9, description="consecutive frames in this state")
    source: str = Field("", max_length=40, description="the MAVLink message compared, e.g. GPS_RAW_INT")


class GnssStatus(BaseModel):
    state: GnssState
    disagreements: int = Field(description="how many times the state turned to disagree")
    since_usec: int | None = Field(description="capture time of the report that began the current state")
    last: GnssReport


@dataclass
class Seen:
    session: LiveSession
    closed_at: float | None = None  # time.monotonic() when its stream closed
    gnss: GnssStatus | None = None


class SessionArchive:
    """Sessions seen recently, live or closed; closed ones expire after `keep_s` (at most `keep_max`)."""

    def __init__(self, keep_s: float = KEEP_CLOSED_S, keep_max: int = KEEP_CLOSED_MAX) -> None:
        self.keep_s = keep_s
        self.keep_max = keep_max
        self._seen: dict[str, Seen] = {}
        self._lock = threading.Lock()

    def sync(self, engine: Engine) -> None:
        """Record the engine's live sessions and mark the ones that are gone as closed."""
        live = dict(engine.sessions)
        now = time.monotonic()
        with self._lock:
            for sid, session in live.items():
                if sid not in self._seen:
                    self._seen[sid] = Seen(session)
            for sid, seen in self._seen.items():
                if sid not in live and seen.closed_at is None:
                    seen.closed_at = now
            self._expire(now)

    def snapshot(self, engine: Engine) -> list[tuple[str, Seen]]:
        """(id, record) of every known session, live first, each group newest first."""
        self.sync(engine)
        with self._lock:
            items = list(self._seen.items())
        items.reverse()
        return sorted(items, key=lambda kv: kv[1].closed_at is not None)

    def get(self, engine: Engine, session_id: str) -> Seen:
        """A live or recently closed session, or NotFound."""
        self.sync(engine)
        with self._lock:
            if session_id not in self._seen:
                raise NotFound(f"session {session_id!r} does not exist (or closed too long ago)")
            return self._seen[session_id]

    def report_gnss(self, engine: Engine, session_id: str, report: GnssReport) -> Seen:
        """Record a bridge's GNSS report on a live or recently closed session."""
        seen = self.get(engine, session_id)
        with self._lock:
            old = seen.gnss
            turned = old is None or old.state != report.state
            disagreements = (old.disagreements if old else 0) + int(turned and report.state == "disagree")
            since = report.time_usec if turned or old is None else old.since_usec
            seen.gnss = GnssStatus(state=report.state, disagreements=disagreements, since_usec=since, last=report)
        return seen

    def _expire(self, now: float) -> None:
        closed = [(sid, s.closed_at) for sid, s in self._seen.items() if s.closed_at is not None]
        closed.sort(key=lambda kv: kv[1])
        excess = len(closed) - self.keep_max
        for i, (sid, closed_at) in enumerate(closed):
            if i < excess or now - closed_at > self.keep_s:
                del self._seen[sid]


def archive_of(app: FastAPI) -> SessionArchive:
    """The app's session archive, made on first use."""
    if getattr(app.state, "session_archive", None) is None:
        app.state.session_archive = SessionArchive()
    return app.state.session_archive


class LastFix(BaseModel):
    t: float
    lat: float | None
    lon: float | None
    state: str
    confidence: float | None


class SessionPublic(BaseModel):
    id: str
    region_id: str
    state: Literal["initializing", "tracking", "lost"]
    live: bool
    frames: int
    heading_deg: float | None
    uncertainty_m: float | None
    last_fix: LastFix | None
    gnss: GnssStatus | None = Field(None, description="the last GNSS comparison a bridge reported (None: none)")
    instance: str | None = Field(None, description="the API process holding the session's stream (host:pid:id); "
                                 "its track and GNSS reports are served by that process")


def mirror_of(app: FastAPI) -> SessionMirror | None:
    """The app's side of the shared session registry (None before the app started)."""
    return getattr(app.state, "session_mirror", None)


def _public(session_id: str, seen: Seen, instance: str | None = None) -> SessionPublic:
    s = seen.session
    last = last_fix_of(s)
    return SessionPublic(
        id=session_id, region_id=s.region_id, state=s.reported_state, live=seen.closed_at is None, frames=s.frames,
        heading_deg=s.heading_deg, uncertainty_m=uncertainty_of(s),
        last_fix=LastFix(**last) if last else None, gnss=seen.gnss, instance=instance,
    )


def _remote(record: SessionRecord) -> SessionPublic:
    state = record.state if record.state in ("initializing", "tracking", "lost") else "lost"
    fix = record.last_fix
    last = LastFix(**{k: fix.get(k) for k in LastFix.model_fields}) if isinstance(fix, dict) and "t" in fix else None
    return SessionPublic(
        id=record.id, region_id=record.region_id, state=state, live=record.live, frames=record.frames,
        heading_deg=record.heading_deg, uncertainty_m=record.uncertainty_m if record.live else None, last_fix=last,
        instance=record.instance,
    )


@router.get("", response_model=list[SessionPublic], responses=errors(*AUTHED))
def list_sessions(request: Request, services: ServicesDep) -> list[SessionPublic]:
    """Live sessions of every API process on the database, then recently closed ones (`live: false`), newest
    first within each; a session whose process stopped heartbeating is listed as closed."""
    mirror = mirror_of(request.app)
    instance = mirror.instance if mirror is not None else None
    local = [_public(sid, seen, instance) for sid, seen in archive_of(request.app).snapshot(services.engine)]
    known = {s.id for s in local}
    remote = [_remote(r) for r in services.stores.sessions.list_sessions(exclude_instance=instance)
              if r.id not in known]
    return sorted([*local, *remote], key=lambda s: not s.live)  # stable: each group keeps its order


@router.get("/{session_id}", response_model=SessionPublic, responses=errors(*AUTHED, 404))
def get_session(session_id: str, request: Request, services: ServicesDep) -> SessionPublic:
    """One session's state and latest fix (of any API process on the database)."""
    mirror = mirror_of(request.app)
    try:
        return _public(session_id, archive_of(request.app).get(services.engine, session_id),
                       mirror.instance if mirror is not None else None)
    except NotFound:
        record = services.stores.sessions.get_session(session_id)
        if record is None or (mirror is not None and record.instance == mirror.instance):
            raise
        return _remote(record)


@router.get("/{session_id}/track", responses=errors(*AUTHED, 404))
def get_track(session_id: str, request: Request, services: ServicesDep) -> dict[str, Any]:
    """The session's track as GeoJSON: a LineString of its fixes and a Point at the current position."""
    seen = archive_of(request.app).get(services.engine, session_id)
    summary = _public(session_id, seen)
    points = [p for p in list(seen.session.track) if p["lat"] is not None and p["lon"] is not None]
    coords = [[round(float(p["lon"]), 7), round(float(p["lat"]), 7)] for p in points]  # type: ignore[arg-type]
    common = {"session_id": session_id, "region_id": summary.region_id, "live": summary.live}
    features: list[dict[str, Any]] = [{
        "type": "Feature", "geometry": {"type": "LineString", "coordinates": coords},
        "properties": common | {"kind": "track", "times": [p["t"] for p in points],
                                "time_usec": [p.get("time_usec") for p in points],
                                "states": [p["state"] for p in points]},
    }]
    if points:
        last = points[-1]
        features.append({
            "type": "Feature", "geometry": {"type": "Point", "coordinates": coords[-1]},
            "properties": common | {
                "kind": "position", "t": last["t"], "state": summary.state, "confidence": last["confidence"],
                "heading_deg": summary.heading_deg, "uncertainty_m": summary.uncertainty_m,
                "frames": summary.frames,
            },
        })
    return {"type": "FeatureCollection", "features": features}


def _download(body: bytes, media_type: str, name: str) -> Response:
    return Response(body, media_type=media_type, headers={"Content-Disposition": f'attachment; filename="{name}"'})


@router.get("/{session_id}/track.gpx", response_class=Response,
            responses={200: {"content": {GPX_TYPE: {}}}, **errors(*AUTHED, 404)})
def get_track_gpx(session_id: str, request: Request, services: ServicesDep) -> Response:
    """The session's track as GPX 1.1 (a segment per run of located frames; ele = altitude above sea level)."""
    seen = archive_of(request.app).get(services.engine, session_id)
    return _download(gpx(session_id, seen.session.region_id, list(seen.session.track)), GPX_TYPE,
                     f"vnps-{session_id}.gpx")


@router.get("/{session_id}/track.kml", response_class=Response,
            responses={200: {"content": {KML_TYPE: {}}}, **errors(*AUTHED, 404)})
def get_track_kml(session_id: str, request: Request, services: ServicesDep) -> Response:
    """The session's track as KML 2.2 (LineStrings and the last position)."""
    seen = archive_of(request.app).get(services.engine, session_id)
    return _download(kml(session_id, seen.session.region_id, list(seen.session.track)), KML_TYPE,
                     f"vnps-{session_id}.kml")


@router.post("/{session_id}/gnss", response_model=SessionPublic, responses=errors(*AUTHED, *BODY, 404))
async def post_gnss(session_id: str, report: GnssReport, request: Request, services: ServicesDep) -> SessionPublic:
    """Record a bridge's comparison of the autopilot's GNSS with the visual fixes (the session's `gnss`)."""
    # async: the event feed is published from the event loop
    seen = archive_of(request.app).report_gnss(services.engine, session_id, report)
    services.events.publish({"type": "gnss", "session_id": session_id, "region_id": seen.session.region_id,
                             **report.model_dump()})
    return _public(session_id, seen)
