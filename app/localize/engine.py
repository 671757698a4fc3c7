"""The localization engine: what the API calls for one-shot fixes and streaming sessions."""

from __future__ import annotations

import math
import threading
import time
import uuid
from collections.abc import Callable

import numpy as np

from app.config import Settings
from app.errors import Busy, InvalidInput, NotFound, NotReady
from app.geo.camera import frame_gsd_m
from app.geo.grid import from_wgs84
from app.geo.raster_store import RasterStore
from app.localize.choice import best_fix
from app.localize.config import EngineConfig
from app.localize.context import RegionCache, RegionContext
from app.localize.enrich import complete, grid_telemetry, map_accuracy_m
from app.localize.fix import Fix
from app.localize.frame import Telemetry, hypotheses
from app.localize.oneshot import localize_once
from app.localize.regions import Prior, candidate_regions
from app.localize.roaming import LiveSession, RoamingSession
from app.localize.session import StreamSession
from app.localize.view import at_nadir, estimated_pose, pose_estimate, station_view
from app.runtime.encoder import Encoders
from app.store.interfaces import RegionStore
from app.store.models import Region

__all__ = ["Engine", "Prior"]


class Engine:
    """One-shot localization and the registry of streaming sessions, under one fixed `EngineConfig`."""

    def __init__(
        self, settings: Settings, store: RegionStore, encoders: Encoders, config: EngineConfig | None = None
    ) -> None:
        self.settings = settings
        self.store = store
        self.encoders = encoders
        self.config = config or EngineConfig()
        self.cache = RegionCache(
            store, encoders, (settings.default_altitude_min_m, settings.default_altitude_max_m), self.config,
            raster_location=RasterStore.of(settings).location,
        )
        self.sessions: dict[str, LiveSession] = {}
        self._attached: set[str] = set()  # sessions a stream owns (it closes them)
        self._lock = threading.Lock()

    def localize(
        self, region_id: str | None, image: np.ndarray | Callable[[], np.ndarray], telemetry: Telemetry,
        prior: Prior | None = None, camera_yaw_offset_deg: float = 0.0,
    ) -> Fix:
        """A one-shot fix of a single frame (RGB, or a function that decodes it once the region is known;
        `camera_yaw_offset_deg`: see `open_session`). Without `region_id`, every ready region the prior
        reaches (every ready one without a prior, up to VNPS_MAX_SEARCH_REGIONS) is searched and the best
        answer taken (`choice.best_fix`)."""
        t0 = time.perf_counter()
        telemetry = telemetry.validate(self.settings.default_hfov_deg)
        if region_id is None:
            return self._localize_across(image, telemetry, prior, camera_yaw_offset_deg, t0)
        region = self.store.get_region(region_id)  # the fix's one read of the region (404 first)
        rgb = image() if callable(image) else image  # then a bad image (422)
        return self._localize_in(region, rgb, telemetry, prior, camera_yaw_offset_deg, t0)

    def _localize_across(self, image: np.ndarray | Callable[[], np.ndarray], telemetry: Telemetry,
                         prior: Prior | None, camera_yaw_offset_deg: float, t0: float) -> Fix:
        """The one-shot search over the candidate regions; a region whose map the prior misses is skipped."""
        regions = candidate_regions(self.store.list_regions(), prior, self.settings.max_search_regions)
        rgb = image() if callable(image) else image
        fixes: list[Fix] = []
        refused: InvalidInput | NotReady | None = None
        for region in regions:
            try:
                fixes.append(self._localize_in(region, rgb, telemetry, prior, camera_yaw_offset_deg, t0))
            except (InvalidInput, NotReady) as exc:  # the prior misses its map, or it stopped being servable
                refused = exc
        if not fixes:
            assert refused is not None  # at least one candidate region, each answered or refused
            raise refused
        fix = best_fix(fixes, self.config.oneshot.regions_agree_m)
        fix.timing_ms["total"] = (time.perf_counter() - t0) * 1e3
        return fix

    def _localize_in(self, region: Region, rgb: np.ndarray, telemetry: Telemetry, prior: Prior | None,
                     camera_yaw_offset_deg: float, t0: float) -> Fix:
        """The one-shot fix in one region just read (telemetry validated)."""
        ctx = self.cache.of(region)  # then a region not ready (409); everything below uses ctx
        prior_xyr = _prior_in(ctx, prior) if prior is not None else None
        convergence = ctx.convergence_deg(*(prior_xyr[:2] if prior_xyr else (None, None)))
        keep = max(self.config.register.max_template_px, ctx.grid.cell_px)
        hfov = telemetry.hfov_deg or self.settings.default_hfov_deg
        att_cfg = self.config.attitude
        view = station_view(rgb, hfov, telemetry, att_cfg)
        hyps = hypotheses(view.rgb, grid_telemetry(telemetry, convergence), ctx.grid.gsd_m,
                          self.settings.default_hfov_deg, ctx.altitude_range_m, cfg=self.config.frame, keep_px=keep)
        fix, best, precise = localize_once(ctx, ctx.realtime, view.rgb, hyps, self.config, prior_xyr, hfov, view.mask)
        if best is not None and fix.x is not None:
            gsd_frame = best.hypothesis.scale * ctx.grid.gsd_m  # metres per frame pixel
            pose = estimated_pose(precise, view, att_cfg)
            at_nadir(ctx, fix, view, best.hypothesis.heading_deg, gsd_frame, pose_estimate(pose, view))
            fix.altitude_m = telemetry.altitude_m or (pose.height_m if pose is not None
                                                      else _altitude(gsd_frame, rgb.shape[1], hfov))
        if fix.status == "ok" and fix.confidence < self.config.oneshot.claim_min_confidence:
            fix.status = "ambiguous"  # a position, but not one to fly on
        at = (fix.x, fix.y) if fix.x is not None and fix.y is not None else (None, None)
        complete(fix, telemetry, convergence_deg=ctx.convergence_deg(*at), yaw_offset_deg=camera_yaw_offset_deg,
                 ground_elevation_m=ctx.region.ground_elevation_m, map_accuracy=map_accuracy_m(ctx.region))
        fix.timing_ms["total"] = (time.perf_counter() - t0) * 1e3
        return fix

    def open_session(
        self, region_id: str | None, camera_yaw_offset_deg: float = 0.0, attached: bool = False,
        prior: Prior | None = None, handover: bool = False,
    ) -> tuple[str, LiveSession]:
        """Start a stream over a ready region; raises Busy at the session limit.

        `camera_yaw_offset_deg`: the camera's yaw relative to the vehicle's nose, clockwise (fixes report
        `yaw_deg` = heading_deg - this). Every open session counts against VNPS_MAX_SESSIONS until
        `close_session`; an `attached` one (a WebSocket stream, which closes it itself) is never expired
        for idling here. Without `region_id` the session searches the regions `prior` reaches (every ready
        one without it, up to VNPS_MAX_SEARCH_REGIONS) until one locks, and hands its track over between
        regions (a `RoamingSession`); with one, `handover` lets it do the same from that region.
        """
        if not math.isfinite(camera_yaw_offset_deg):
            raise InvalidInput("camera_yaw_offset_deg must be a finite number")
        if region_id is not None:
            if prior is not None:
                raise InvalidInput("a stream given region_id takes no prior")
            self.cache.get(region_id)
            regions = [region_id]
        else:
            regions = [r.id for r in candidate_regions(self.store.list_regions(), prior,
                                                       self.settings.max_search_regions)]
        self.expire_idle()
        with self._lock:
            if len(self.sessions) >= self.settings.max_sessions:
                raise Busy(f"the server already runs {len(self.sessions)} sessions (VNPS_MAX_SESSIONS)")
            session_id = uuid.uuid4().hex[:12]
            session: LiveSession
            if region_id is not None and not handover:
                session = StreamSession(region_id, self.cache, self.store, self.settings.default_hfov_deg,
                                        self.config, camera_yaw_offset_deg=camera_yaw_offset_deg)
            else:
                session = RoamingSession(regions, self.cache, self.store, self.settings.default_hfov_deg,
                                         self.config, camera_yaw_offset_deg, self.settings.max_search_regions)
            self.sessions[session_id] = session
            if attached:
                self._attached.add(session_id)
        return session_id, session

    def close_session(self, session_id: str) -> None:
        """Free a session's state."""
        with self._lock:
            self.sessions.pop(session_id, None)
            self._attached.discard(session_id)

    def session(self, session_id: str) -> LiveSession:
        """A live session, or NotFound."""
        with self._lock:
            if session_id not in self.sessions:
                raise NotFound(f"session {session_id!r} does not exist")
            return self.sessions[session_id]

    def expire_idle(self) -> list[str]:
        """Close sessions idle longer than the configured limit; returns their ids."""
        limit = self.settings.session_idle_s
        now = time.monotonic()
        with self._lock:
            stale = [sid for sid, s in self.sessions.items()
                     if sid not in self._attached and now - s.last_active > limit]
            for sid in stale:
                del self.sessions[sid]
        return stale

    def forget_region(self, region_id: str) -> None:
        """Drop cached state of a deleted region."""
        self.cache.drop(region_id)


def _prior_in(ctx: RegionContext, prior: Prior) -> tuple[float, float, float]:
    """The prior as (x, y, radius_m) in the working CRS; InvalidInput when it cannot overlap the map."""
    prior.check()
    try:
        x, y = (float(v[0]) for v in from_wgs84(ctx.crs, [prior.lon], [prior.lat]))
    except Exception as exc:  # outside the working projection's domain: far from the map
        raise InvalidInput("the prior lies far outside the region's map") from exc
    (x0, x1), (y1, y0) = ctx.grid.px_to_crs(np.array([0, ctx.grid.width]), np.array([0, ctx.grid.height]))
    x0, x1, y0, y1 = float(x0), float(x1), float(y0), float(y1)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InvalidInput("the prior lies far outside the region's map")
    gap = math.hypot(max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1))
    if gap > prior.radius_m:
        raise InvalidInput(f"the prior's circle lies {gap - prior.radius_m:.0f} m outside the region's map")
    return x, y, min(prior.radius_m, math.hypot(x1 - x0, y1 - y0))


def _altitude(gsd_frame_m: float, width_px: int, hfov_deg: float) -> float:
    return gsd_frame_m * width_px / frame_gsd_m(1.0, hfov_deg, 1)
