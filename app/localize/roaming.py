"""A stream not tied to one region: it searches its candidate regions until one locks, then tracks there and
hands the track over to a neighbouring or overlapping region as the flight nears its region's edge."""

from __future__ import annotations

import math
import time
from typing import TypeAlias

import numpy as np

from app.errors import NotFound, NotReady, VNPSError
from app.localize.choice import conflict
from app.localize.config import EngineConfig
from app.localize.context import RegionCache, RegionContext
from app.localize.fix import Fix
from app.localize.frame import Telemetry
from app.localize.handover import LocalMap
from app.localize.regions import gap_m, servable
from app.localize.session import StreamFix, StreamSession, TrackState
from app.localize.track_log import TrackLog
from app.localize.tracker import ConstantVelocityFilter
from app.store.interfaces import RegionStore

RAYS = np.array([(math.sin(a), math.cos(a)) for a in np.radians(np.arange(0.0, 360.0, 45.0))])


class RoamingSession:
    """One ground station's stream over whichever of several regions holds it (same interface as StreamSession
    where the API reads it: process, region_id, reported_state, frames, heading_deg, filter, track, last_active)."""

    def __init__(
        self, regions: list[str], cache: RegionCache, store: RegionStore, default_hfov_deg: float,
        config: EngineConfig | None = None, camera_yaw_offset_deg: float = 0.0, max_regions: int = 4,
    ) -> None:
        """`regions`: the candidates searched until one locks (at least one); `max_regions`: how many neighbours
        a handover may consider at once (VNPS_MAX_SEARCH_REGIONS)."""
        if not regions:
            raise ValueError("a roaming session needs at least one candidate region")
        self.cache, self.store = cache, store
        self.engine_config = config or cache.config
        self.config = self.engine_config.stream
        self.camera_yaw_offset_deg = camera_yaw_offset_deg
        self.max_regions = max_regions
        self.candidates = [StreamSession(r, cache, store, default_hfov_deg, self.engine_config,
                                         camera_yaw_offset_deg=camera_yaw_offset_deg) for r in regions]
        self.active: StreamSession | None = None  # the session that locked; the others are dropped then
        self.state: TrackState = "initializing"
        self.frames = 0
        self.handovers = 0
        self.track = TrackLog(self.config.track_max_points)
        self.last_active = time.monotonic()
        self._next_look = 0  # the frame count from which the next look for a neighbouring region is due

    @property
    def reported_state(self) -> TrackState:
        """What the last frame's answer said."""
        return self.state

    @property
    def region_id(self) -> str:
        """The region the track is in (before a lock: the first candidate)."""
        return (self.active or self.candidates[0]).region_id

    @property
    def regions(self) -> list[str]:
        """The regions searched now: every candidate before a lock, then the track's."""
        return [s.region_id for s in ([self.active] if self.active is not None else self.candidates)]

    @property
    def heading_deg(self) -> float | None:
        """The track's heading, clockwise from true north (None before a lock)."""
        return self.active.heading_deg if self.active is not None else None

    @property
    def filter(self) -> ConstantVelocityFilter:
        """The track's filter (before a lock: the first candidate's, not initialised while it initializes)."""
        return (self.active or self.candidates[0]).filter

    def process(self, rgb: np.ndarray, telemetry: Telemetry, t: float) -> StreamFix:
        """Localize the next frame; InvalidInput (the session untouched) as StreamSession.process."""
        if self.active is None:
            result = self._search(rgb, telemetry, t)
        else:
            result = self.active.process(rgb, telemetry, t)
            if result.state == "tracking":
                self._hand_over_if_due()
        self.frames += 1
        self.last_active = time.monotonic()
        self.state = result.state
        fix = result.fix
        self.track.append({"t": t, "lat": fix.lat, "lon": fix.lon, "state": result.state,
                           "confidence": fix.confidence, "time_usec": fix.time_usec,
                           "uncertainty_m": fix.uncertainty_m, "altitude_msl_m": fix.altitude_msl_m})
        return result

    def _search(self, rgb: np.ndarray, telemetry: Telemetry, t: float) -> StreamFix:
        """The frame in every candidate region; the first lock that no other region contradicts wins."""
        results: list[tuple[StreamSession, StreamFix]] = []
        gone: VNPSError | None = None
        for session in list(self.candidates):
            try:
                results.append((session, session.process(rgb, telemetry, t)))
            except (NotFound, NotReady) as exc:  # deleted or unpublished since: search the others
                gone = exc
                self.candidates.remove(session)
        if not results:
            raise gone or NotReady("no candidate region is left to search")
        locked = [(s, r) for s, r in results if r.state == "tracking"]
        if locked:
            session, result = max(locked, key=lambda e: e[1].fix.confidence)
            reason = conflict([r.fix for _, r in locked], self.engine_config.oneshot.regions_agree_m)
            if reason is not None:  # two regions lock on different places: neither is vouched for
                fix = Fix("no_match", result.fix.region_id, result.fix.crs, reason=reason,
                          time_usec=result.fix.time_usec, timing_ms=dict(result.fix.timing_ms))
                return StreamFix("initializing", fix, False)
            self.active, self.candidates = session, [session]
            return result
        return max(results, key=lambda e: e[1].fix.confidence)[1]

    def _hand_over_if_due(self) -> None:
        """Move the track to another region when its frames near this region's edge and one has more room."""
        session = self.active
        state = session.filter.state if session is not None else None
        ctx = session.context if session is not None else None
        footprint = session.footprint_m if session is not None else None
        if session is None or state is None or ctx is None or footprint is None:
            return
        x, y = float(state[0]), float(state[1])
        margin = self.config.handover_margin_m
        need = footprint * math.sqrt(0.5) + margin
        reach = need + 2 * margin
        room = room_m(ctx, x, y, reach)
        if room >= need or self.frames < self._next_look:
            return
        self._next_look = self.frames + self.config.handover_check_every
        best = self._roomiest_neighbour(ctx, session.region_id, x, y, reach)
        if best is not None and best[0] >= room + margin:
            session.move_to(best[1], best[2])
            self.handovers += 1
            self._next_look = 0

    def _roomiest_neighbour(self, ctx: RegionContext, current: str, x: float, y: float,
                            reach: float) -> tuple[float, RegionContext, LocalMap] | None:
        """The servable region other than `current` with the most room around the track's position."""
        lon, lat = ctx.wgs84(x, y)
        near = [r for r in self.store.list_regions()
                if r.id != current and servable(r) and r.bounds is not None and gap_m(r.bounds, lat, lon) == 0.0]
        best: tuple[float, RegionContext, LocalMap] | None = None
        for region in near[: self.max_regions]:
            try:
                target = self.cache.of(region)
                mapping = LocalMap.between(ctx.crs, target.crs, x, y)
            except (VNPSError, ValueError):  # not loadable now, or the point is outside its projection
                continue
            room = room_m(target, float(mapping.image[0]), float(mapping.image[1]), reach)
            if best is None or room > best[0]:
                best = (room, target, mapping)
        return best


def room_m(ctx: RegionContext, x: float, y: float, reach_m: float) -> float:
    """How far (m, at most `reach_m`) one can go from working-CRS (x, y) in any of eight directions before
    leaving the region's valid map; 0 when the point itself is off it."""
    grid = ctx.grid
    step_px = max(1.0, grid.cell_px / 16.0)
    steps = np.arange(0.0, reach_m / grid.gsd_m + step_px, step_px)
    px, py = grid.crs_to_px(x, y)
    cols = float(px) + RAYS[:, :1] * steps[None, :]
    rows = float(py) - RAYS[:, 1:] * steps[None, :]
    inside = (cols >= 0) & (rows >= 0) & (cols < grid.width) & (rows < grid.height)
    ok = inside.copy()
    ci, ri = cols[inside].astype(np.int64), rows[inside].astype(np.int64)
    ok[inside] = ctx.raster.valid_at(ri, ci)
    first_bad = np.where(ok.all(axis=1), len(steps), np.argmin(ok, axis=1))
    return min(reach_m, float(first_bad.min()) * step_px * grid.gsd_m)

LiveSession: TypeAlias = StreamSession | RoamingSession
