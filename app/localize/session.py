"""A streaming session: tracking with a filter, the sliding window, relocalization when lost."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from app.errors import InvalidInput
from app.geo.camera import footprint_m
from app.localize.cancel import checkpoint
from app.localize.config import EngineConfig, StreamConfig
from app.localize.context import RegionCache, RegionContext
from app.localize.dead_reckoning import DeadReckoning
from app.localize.enrich import SIGMA_95, altitude_from_scale, complete, grid_telemetry, map_accuracy_m
from app.localize.evidence_clock import TOLERANCE_S, EvidenceClock
from app.localize.features import frame_features
from app.localize.fix import Fix
from app.localize.frame import Hypothesis, Telemetry, hypotheses
from app.localize.handover import LocalMap
from app.localize.hypotheses import HypothesisBank, Lock, Sighting
from app.localize.odometry import KeyedOdometry, RecentMotion, step_sigma_px
from app.localize.oneshot import fix_from, keypoint_placement, localize_once, retrieval_crop
from app.localize.pose import CameraPose
from app.localize.precise import PrecisePose, precise_hypothesis, precise_pose, with_precise
from app.localize.register import Placement, evidence, place, refine, template_of, template_side, weighed_score
from app.localize.sightings import probes, sightings_of
from app.localize.tilt import TiltEstimate, TiltTrack
from app.localize.track_log import TrackLog
from app.localize.tracker import ConstantVelocityFilter
from app.localize.view import (
    FrameView,
    at_nadir,
    estimated_pose,
    frame_view,
    fused_with_view,
    nadir_sigma_m,
    station_view,
)
from app.localize.window import SlidingWindow, WindowEntry
from app.runtime.pca import l2_normalise, project
from app.store.interfaces import RegionStore

__all__ = ["StreamConfig", "StreamFix", "StreamSession", "TrackState"]

TrackState = Literal["initializing", "tracking", "lost"]
MAX_STREAM_T = 1e11  # seconds: any epoch up to some 3000 years; beyond it a unit mistake (microseconds, say)


@dataclass
class StreamFix:
    """A fix in a stream: the tracking state plus the frame's own match."""

    state: TrackState
    fix: Fix
    accepted: bool


class StreamSession:
    """State of one ground station's stream over one region."""

    def __init__(
        self, region_id: str, cache: RegionCache, store: RegionStore,
        default_hfov_deg: float, config: EngineConfig | None = None, camera_yaw_offset_deg: float = 0.0,
    ) -> None:
        """`store` is kept for callers' sake: every read goes through the cache's context of the frame.

        `camera_yaw_offset_deg`: how far the image top is turned clockwise from the vehicle's nose (fixes
        report the vehicle's yaw as their heading minus this)."""
        self.region_id = region_id
        self.camera_yaw_offset_deg = camera_yaw_offset_deg
        self.convergence_deg = 0.0  # grid convergence where the last frame was matched (true = grid + this)
        self.cache = cache
        self.store = store
        self.generation = 0  # the region generation the sliding window's vectors belong to
        self.default_hfov = default_hfov_deg
        self.engine_config = config or cache.config
        self.config = self.engine_config.stream
        self.state: TrackState = "initializing"
        self.filter = ConstantVelocityFilter(self.engine_config.tracker)
        window = self.engine_config.window
        self.window = SlidingWindow(window if self.config.sliding_window else replace(window, w_min=1, w_max=1))
        self.heading_est: float | None = None
        self._est_t: float | None = None
        self._heading_rate = 0.0  # deg/s
        self._log_scale_rate = 0.0  # 1/s
        self._scale_bounds: tuple[float, float] = (0.0, math.inf)
        self._last_good: tuple[np.ndarray, float] | None = None  # last accepted position and its time
        self._reckoning: DeadReckoning | None = None  # the last fix carried by odometry (told heading and altitude)
        self._anchor: DeadReckoning | None = None  # the same from the last fix of an established track (`_search_bound`)
        self._frame_width: int | None = None
        self._hfov = default_hfov_deg
        self.scale_est: float | None = None
        self.misses = 0
        self._metric_failures = 0  # consecutive tracked frames where keypoints did not fit
        self._metric_tries = 0  # tracked frames that tried keypoints
        self._metric_fits = 0  # keypoint fits this stream has had (tracked or relocalized)
        self.frames = 0
        self.odometry = np.zeros(2)
        self._previous: Hypothesis | None = None
        self._previous_t: float | None = None
        self._motion = RecentMotion(self.engine_config.odometry)  # the recent odometry velocities
        self._keyed = KeyedOdometry(self.engine_config.odometry)  # steps measured from a keyframe
        self._key_basis: tuple[str, int] | None = None  # what the frames of the keyed chain are normalised with
        self._tracks_started = 0  # tracks locked so far: each one's estimates normalise its frames (untold)
        self._pending: tuple[np.ndarray, np.ndarray, float] | None = None  # candidate lock: position, odometry, t
        attitude_cfg = self.engine_config.attitude
        self._tilts = TiltTrack(attitude_cfg.tilt_tau_s, attitude_cfg.assumed_sigma_deg)  # estimated roll and pitch
        self._lens = (0.0, attitude_cfg.lens_prior_sigma**2)  # the camera's k1 as measured so far: mean, variance
        self._offset = np.zeros(2)  # image centre -> nadir of the previous frame, grid metres
        self._frame_pose = (0.0, 0.0)  # (grid heading, scale) the frame being processed is normalised with
        self._told_pose = False  # whether the station sent that frame's heading and altitude
        self._refined_at = -math.inf  # the last tracked frame whose heading and scale were refined
        self._frame_view = frame_view(np.zeros((1, 1, 3), np.uint8), default_hfov_deg, None, "assumed", 0.0,
                                      self.engine_config.attitude)  # the frame being processed
        self._track_fixes = 0  # fixes accepted on evidence steps since the last lock
        self._unconfirmed = False  # a lock that no search of its own frame found: not vouched for until a fix is
        self._matched_in_step = False  # whether a tracked frame was accepted since the last evidence step
        self._step_misses = 0  # consecutive evidence steps (each with the frames after it) without an accepted fix
        self._clock = EvidenceClock(self.engine_config.lock.observe_every_s)  # which frames bring new evidence
        self._measured_t: float | None = None  # capture time of the last tracked position measurement
        self._registered_t: float | None = None  # capture time of the last tracked frame registered against the map
        self._confidence = 0.0  # the last registered tracked frame's reported confidence (coasting frames keep it)
        self._prior: np.ndarray | None = None  # the filter's predicted nadir of the frame being tracked
        self._stage_ms: dict[str, float] = {}  # the frame being processed: ms per part of tracking (`_timed`)
        self.bank: HypothesisBank | None = None  # place hypotheses while locking (made with the first frame's grid)
        self.track = TrackLog(self.config.track_max_points)
        self.last_active = time.monotonic()
        self._last_t: float | None = None  # the capture time of the last frame taken
        self.context: RegionContext | None = None  # the region context of the last frame

    def process(self, rgb: np.ndarray, telemetry: Telemetry, t: float) -> StreamFix:
        """Localize the next frame of the stream; InvalidInput (the session untouched) for a capture time `t`
        that is not a finite number of seconds after the previous frame's, or for bad telemetry."""
        t0 = time.perf_counter()
        self._check_time(t)
        self._stage_ms = {}
        telemetry = telemetry.validate(self.default_hfov)
        self.last_active = time.monotonic()
        self.frames += 1
        self._clock.tick(t)
        self._last_t = t
        ctx = self.cache.get(self.region_id)  # the frame's one read of the region: everything below uses ctx
        if ctx.generation != self.generation:
            self._switch_generation(ctx)
        self.context = ctx
        tracked = self.filter.state is not None and self.state == "tracking"
        where = (float(self.filter.state[0]), float(self.filter.state[1])) if tracked else (None, None)  # type: ignore[index]
        self.convergence_deg = ctx.convergence_deg(*where)
        self._frame_width = rgb.shape[1]
        self._hfov = telemetry.hfov_deg or self.default_hfov
        view = self._frame_view = self._view(rgb, telemetry, t)
        hyps = self._hypotheses(ctx, view.rgb, grid_telemetry(telemetry, self.convergence_deg), t)
        main = hyps[len(hyps) // 2]  # the central hypothesis (the estimate itself when tracking)
        self._frame_pose = (main.heading_deg, main.scale)  # the station's heading, else the track's prediction
        self._told_pose = main.heading_known and main.scale_known  # the station sent heading and altitude
        self._key_on(self._normalised_with())
        t_norm = time.perf_counter()
        checkpoint()
        self._odometry_step(ctx, main, t, view)
        t_odo = time.perf_counter()
        tracking = self.state == "tracking"
        window_due = self.frames % self.config.window_every_tracking == 0 if tracking else self._searches_now()
        if window_due:
            crop = retrieval_crop(main.image, ctx.grid.cell_px)
            odometry = (float(self.odometry[0]), float(self.odometry[1]))
            if tracking:  # encoded only when a relocalization needs the window's vote
                entry = WindowEntry(None, 0.0, odometry, main.heading_deg, main.scale, ctx.realtime.resized(crop))
            else:
                unit, norm = self._encode(ctx, crop)
                entry = WindowEntry(unit, norm, odometry, main.heading_deg, main.scale)
            self.window.push(entry)
        t_enc = time.perf_counter()
        if self.state == "tracking" and not self._registers_now(t):
            result = self._coast(ctx, t)
        elif self.state == "tracking":
            result = self._track(ctx, view, hyps, t)
            if self._challenged():
                result = self._challenge(ctx, view, hyps, t, result)
        elif self._searches_now():
            result = self._relocalize(ctx, view, hyps, t)
        else:  # between evidence steps: the odometry above carries the hypotheses; the next step searches
            result = StreamFix(self.state, Fix("no_match", ctx.region.id, ctx.crs_name), False)
        if self._unconfirmed and result.state == "tracking":
            result = StreamFix("initializing", result.fix, False)  # tracked, but no fix of its own has matched yet
        self._complete(ctx, result, telemetry)
        if result.accepted:  # a matched frame starts the next chain: the frames that follow unmatched are keyed
            self._keyed.anchor(main.image)
        t_end = time.perf_counter()
        result.fix.timing_ms.update({
            "normalise": (t_norm - t0) * 1e3, "odometry": (t_odo - t_norm) * 1e3, "encode": (t_enc - t_odo) * 1e3,
            "match": (t_end - t_enc) * 1e3, "total": (t_end - t0) * 1e3,
        })
        for stage, ms in self._stage_ms.items():  # the tracked frame's parts of `match` (a one-shot's keep theirs)
            result.fix.timing_ms.setdefault(stage, ms)
        fix = result.fix
        self.track.append({"t": t, "lat": fix.lat, "lon": fix.lon, "state": result.state,
                           "confidence": fix.confidence, "time_usec": fix.time_usec,
                           "uncertainty_m": fix.uncertainty_m, "altitude_msl_m": fix.altitude_msl_m})
        return result

    @property
    def reported_state(self) -> TrackState:
        """The state the stream reports (`state` is the tracker's own): a track not yet vouched for is
        `initializing`."""
        return "initializing" if self._unconfirmed and self.state == "tracking" else self.state

    @staticmethod
    def _encode(ctx: RegionContext, crop: np.ndarray) -> tuple[np.ndarray, float]:
        """A frame's retrieval crop -> its unit PCA-space vector and the encoder output's magnitude."""
        vectors = ctx.realtime.encode([crop])
        return l2_normalise(project(ctx.pca, vectors))[0][0], float(np.linalg.norm(vectors[0]))

    @property
    def footprint_m(self) -> float | None:
        """How wide the ground the frames see is, metres, from the track's scale (None before a match)."""
        if self.scale_est is None or self._frame_width is None or self.context is None:
            return None
        return self.scale_est * self._frame_width * self.context.grid.gsd_m

    def _check_time(self, t: float) -> None:
        """Refuse a capture time the filter cannot use: not finite, absurdly large, or not after the last frame's."""
        if not (isinstance(t, int | float) and math.isfinite(t)) or abs(t) > MAX_STREAM_T:
            raise InvalidInput(f"t must be a finite number of seconds (at most {MAX_STREAM_T:g} in size), got {t!r}")
        if self._last_t is not None and t <= self._last_t:
            raise InvalidInput(f"t must increase from frame to frame: {t!r} comes after {self._last_t!r}")

    @property
    def heading_deg(self) -> float | None:
        """The track's heading estimate, clockwise from true north (None before the first match)."""
        return None if self.heading_est is None else (self.heading_est + self.convergence_deg) % 360.0

    def _complete(self, ctx: RegionContext, result: StreamFix, telemetry: Telemetry) -> None:
        """Capture time, altitudes, yaw, and (while tracking) the filter's velocity and covariance, to true north."""
        fix = result.fix
        if fix.x is not None and fix.y is not None:
            self.convergence_deg = ctx.convergence_deg(fix.x, fix.y)
        velocity, cov = None, None
        state = self.filter.state
        if result.state == "tracking" and self.config.use_filter and state is not None:
            cov = self.filter.cov[:2, :2]
            v_sigma = math.sqrt(max(float(np.linalg.eigvalsh(self.filter.cov[2:, 2:]).max()), 0.0))
            if v_sigma <= self.config.reported_velocity_sigma_mps:
                velocity = (state[2:].copy(), v_sigma)
        altitude = telemetry.altitude_m
        if altitude is None and self.scale_est is not None and self._frame_width:
            altitude = altitude_from_scale(self.scale_est, ctx.grid.gsd_m, self._frame_width, self._hfov)
        complete(fix, telemetry, convergence_deg=self.convergence_deg, yaw_offset_deg=self.camera_yaw_offset_deg,
                 ground_elevation_m=ctx.region.ground_elevation_m, altitude_m=altitude, velocity=velocity,
                 cov_grid=cov, map_accuracy=map_accuracy_m(ctx.region))

    def _hypotheses(self, ctx: RegionContext, rgb: np.ndarray, telemetry: Telemetry, t: float) -> list[Hypothesis]:
        """Hypotheses for this frame: what telemetry leaves open, narrowed by the track's estimates."""
        args = (rgb, telemetry, ctx.grid.gsd_m, self.default_hfov, ctx.altitude_range_m)
        frame = self.engine_config.frame
        keep = max(self.engine_config.register.max_template_px, ctx.grid.cell_px)
        if self.state != "tracking" or self.heading_est is None or self.scale_est is None:
            return hypotheses(*args, cfg=frame, keep_px=keep)
        heading, scale = self._predicted_pose(t)
        headings = tuple(heading + d for d in self.config.track_heading_steps_deg)
        scales = tuple(scale * f for f in self.config.track_scale_steps)
        return hypotheses(*args, headings=headings, scales=scales, cfg=frame, keep_px=keep)

    def _switch_generation(self, ctx: RegionContext) -> None:
        """A new generation of the region (re-ingest, adaptation): the window's old vectors do not compare with
        its; when its grid differs from the last frame's (`self.context`, not yet replaced: a re-ingest may change
        the GSD), neither do the frames normalised to the old one, so the odometry starts afresh at this frame."""
        self.window.clear()
        self.generation = ctx.generation
        if self.context is not None and self.context.grid != ctx.grid:
            self._previous, self._previous_t = None, None
            self._keyed.clear()

    def _view(self, rgb: np.ndarray, telemetry: Telemetry, t: float) -> FrameView:
        """The frame rectified with the station's attitude, else with the track's recent estimate, else as taken."""
        cfg = self.engine_config.attitude
        sent = station_view(rgb, self._hfov, telemetry, cfg)
        if sent.source == "telemetry":
            return sent
        self._tilts.sigma_deg = sent.sigma_deg  # the spread the estimate relaxes to between measurements
        predicted = self._tilts.predict(t) if cfg.estimate else None
        if predicted is not None:
            return frame_view(rgb, self._hfov, predicted[0], "estimated", predicted[1], cfg)
        return sent

    def _fused(self, camera: CameraPose | None, t: float, view: FrameView) -> TiltEstimate | None:
        """A frame's own tilt estimate fused with the station's when it sent one, else with the stream's recent
        estimates (None without one)."""
        if camera is None:
            return None
        self._lens = (camera.k1, max(camera.k1_var, self.engine_config.attitude.lens_min_sigma**2))
        if view.source == "telemetry":
            return fused_with_view(view, camera)
        attitude, sigma = self._tilts.update(camera.attitude, camera.cov[:2, :2], t)
        return TiltEstimate(attitude, sigma, camera.height_m, "estimated")

    def _odometry_step(self, ctx: RegionContext, hyp: Hypothesis, t: float, view: FrameView) -> None:
        """Integrate frame-to-frame motion (of the nadir); while tracking it also feeds the filter a velocity."""
        prev, prev_t = self._previous, self._previous_t
        self._previous, self._previous_t = hyp, t
        gsd = ctx.grid.gsd_m
        offset, self._offset = self._offset, view.nadir_offset_m(hyp.heading_deg, hyp.scale * gsd)
        if prev is None or prev_t is None:
            return
        odo = self.engine_config.odometry
        told = hyp.heading_known and hyp.scale_known  # the station's heading and altitude, not the track's
        threshold = odo.min_response if told else odo.untold_min_response
        shift = self._keyed.shift(prev.image, hyp.image, threshold)
        measured = None
        if shift is not None and shift[2] > threshold:
            measured = np.array([shift[0] * gsd, -shift[1] * gsd]) + (self._offset - offset)  # nadir = centre + offset
        sigma_m = step_sigma_px(prev.image, hyp.image, odo) * gsd
        step, trusted = self._motion.step(measured, sigma_m, t, t - prev_t)
        if told and measured is not None and step is not measured:  # refused as an outlier: the keyed motion
            self._keyed.anchor(hyp.image)  # holds it, and the next keyed step would carry its error back in
        if told:
            for reckoning in (self._reckoning, self._anchor):
                if reckoning is not None:
                    reckoning.advance(step, trusted and step is measured, t - prev_t)
        else:  # the track's own heading and scale: what the odometry carried is no bound any more; the step is
            # taken as measured (the hypotheses go by it), but only one that passes the outlier test feeds the
            # filter's velocity
            self._reckoning = self._anchor = None
            trusted = trusted and step is measured
            step = measured
        if step is None:
            return
        self.odometry += step
        if self.bank is not None:
            self.bank.advance(step, hyp.heading_deg, hyp.scale)
        if trusted and self.config.use_filter and self.state == "tracking" and self.filter.initialised:
            self.filter.predict(t)  # a dead-reckoned step tells the filter nothing its own prediction does not
            self.filter.update_velocity(step / (t - prev_t), sigma_m / (t - prev_t))

    @contextmanager
    def _timed(self, stage: str) -> Iterator[None]:
        """Add the time of the block to this frame's `stage` (milliseconds, in `timing_ms`)."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self._stage_ms[stage] = self._stage_ms.get(stage, 0.0) + (time.perf_counter() - start) * 1e3

    def _registers_now(self, t: float) -> bool:
        """Whether this tracked frame is registered against the map. It is on frames `stream.register_every_s`
        after the last registered one, on a young track's evidence steps (its fixes and challenges are counted
        on them), and whenever the filter is not tight: the station sends no heading or altitude (the track's
        own would drift), the last frame did not match, the filter's 95 % radius is over `coast_radius_m`, or
        the stream runs without the filter (`stream.use_filter` off). Else the frame coasts: at 10 Hz its ground
        is nearly the last one's, and its measurement would weigh a fraction of one (`stream.independent_after_s`)."""
        cfg = self.config
        if not cfg.use_filter:  # nothing to coast on: each frame is its own measurement
            return True
        if (self._clock.now and self._young()) or not self._told_pose or self.misses or self._registered_t is None:
            return True
        if t - self._registered_t >= cfg.register_every_s - TOLERANCE_S or not self.filter.initialised:
            return True
        return self.filter.position_sigma * cfg.reported_sigmas > cfg.coast_radius_m

    def _coast(self, ctx: RegionContext, t: float) -> StreamFix:
        """A tracked frame between registrations: the filter's prediction (its velocity fed by this frame's
        odometry), reported with the last registered frame's confidence and the prediction's growing radius,
        `method` "odometry"."""
        self.filter.predict(t)
        fix = Fix("no_match", ctx.region.id, ctx.crs_name, confidence=self._confidence, method="odometry")
        return StreamFix(self.state, self._filtered_fix(ctx, fix, False), False)

    def _track(self, ctx: RegionContext, view: FrameView, hyps: list[Hypothesis], t: float) -> StreamFix:
        cfg, engine = self.config, self.engine_config
        self._registered_t = t
        gsd = ctx.grid.gsd_m
        rgb = view.rgb
        if cfg.use_filter:
            pred, cov = self.filter.predict(t)
            self._prior = pred.copy()
            sigma = math.sqrt(max(np.linalg.eigvalsh(cov).max(), 0.0))
        else:
            pred, sigma = self.filter.state[:2].copy(), cfg.min_radius_m  # type: ignore[index]
        main = hyps[len(hyps) // 2]  # the predicted pose (or the telemetry's)
        pred = pred - view.nadir_offset_m(main.heading_deg, main.scale * gsd)  # the filter's nadir -> image centre
        sigma = math.hypot(sigma, view.attitude_sigma_m(main.scale * gsd))  # where the image centre is, not the nadir
        radius_m = max(cfg.min_radius_m, cfg.search_sigmas * sigma) if cfg.sparse else 1e9
        radius_px = min(radius_m / gsd, max(ctx.grid.width, ctx.grid.height))
        px, py = ctx.grid.crs_to_px(pred[0], pred[1])
        with self._timed("features"):
            frame = frame_features(rgb, engine.features, view.mask) if self._metric_due(ctx) else None
        self._metric_tries += frame is not None
        pose = None
        if frame is not None:  # keypoints around the prediction first: when they fit, no dense search is needed
            with self._timed("metric"):
                pose = precise_pose(ctx, frame, main.heading_deg, main.scale, float(px), float(py), sigma, engine)
        if pose is not None:
            return self._accept_precise(ctx, Fix("no_match", ctx.region.id, ctx.crs_name), pose, main, t, view)
        placement = None
        oneshot = engine.oneshot
        with self._timed("register"):
            if oneshot.keypoints and not (hyps[0].heading_known and hyps[0].scale_known):
                # no heading or altitude from the station: keypoints measure both, for one dense placement
                placement = keypoint_placement(ctx, rgb, hyps[0], (float(pred[0]), float(pred[1]), radius_m), engine,
                                               self._hfov)
            if placement is None or not oneshot.accepts(placement.peak):
                placements = [place(ctx, h, template_of(h, engine), float(px), float(py), radius_px, engine)
                              for h in hyps]
                placement = max((p for p in placements if p is not None), key=lambda p: evidence(p, engine),
                                default=None)  # scales compare by evidence: the smallest template is no favourite
            if placement is not None and cfg.refine and oneshot.accepts(placement.peak) and self._refine_due():
                placement = refine(ctx, rgb, placement, engine)
                self._refined_at = self.frames
        if placement is not None and placement.peak.curvature == (0.0, 0.0, 0.0):
            placement = None  # the best score sits on the window's edge: the true place is not inside
        fix = fix_from(ctx, placement, [placement] if placement else [], [], {}, engine)
        if frame is not None and placement is not None and fix.status == "ok" and fix.uncertainty_m is not None:
            hyp = placement.hypothesis
            with self._timed("metric"):
                pose = precise_pose(ctx, frame, hyp.heading_deg, hyp.scale, placement.cx, placement.cy,
                                    fix.uncertainty_m / 2.45, engine)
            if pose is not None:
                return self._accept_precise(ctx, fix, pose, hyp, t, view)
        if frame is not None:
            self._metric_failures += 1
        accepted = False
        if fix.status != "no_match" and fix.x is not None and fix.y is not None and placement is not None:
            hyp = placement.hypothesis
            # weak peaks get a wide measurement noise: they nudge the track, they cannot drag it
            sigma_m = max(float(fix.uncertainty_m or gsd) / cfg.measurement_uncertainty_divisor,
                          gsd * cfg.measurement_sigma_min_px) / max(fix.confidence, cfg.measurement_confidence_floor)
            at_nadir(ctx, fix, view, hyp.heading_deg, hyp.scale * gsd)
            sigma_m = self._per_step(math.hypot(sigma_m, self._attitude_sigma_m(view, hyp.scale * gsd)), t)
            z = np.array([fix.x, fix.y])
            accepted = self.filter.update(z, sigma_m) if cfg.use_filter else True
            if accepted and not cfg.use_filter:
                self.filter.reset(fix.x, fix.y, t, sigma_m)
        return self._conclude(ctx, fix, accepted, placement.hypothesis if placement else None, t)

    def _accept_precise(self, ctx: RegionContext, fix: Fix, pose: PrecisePose, hyp: Hypothesis, t: float,
                        view: FrameView) -> StreamFix:
        """Fuse a metric fit: its covariance (and the attitude's) is the measurement's."""
        self._metric_failures = 0
        self._metric_fits += 1
        fix = with_precise(ctx, fix, pose)
        metres_per_px = pose.scale * ctx.grid.gsd_m
        estimate = self._fused(estimated_pose(pose, view, self.engine_config.attitude, self._lens), t, view)
        # the nadir's share of the measurement noise is that of the attitude used: a fused one's is the tighter
        sigma = math.hypot(pose.uncertainty_m / 2.45, self._attitude_sigma_m(view, metres_per_px, estimate))
        sigma = self._per_step(sigma, t)
        at_nadir(ctx, fix, view, pose.heading_deg, metres_per_px, estimate)
        accepted = True
        if self.config.use_filter:
            z = np.array([fix.x, fix.y])
            accepted = self.filter.update(z, sigma)
            if not accepted and pose.fit.inliers >= self.engine_config.metric.trusted_inliers:
                self.filter.reanchor(z, sigma)  # matched inside the prediction's own gate: the filter was too sure
                accepted = True
        else:
            self.filter.reset(float(fix.x), float(fix.y), t, sigma)  # type: ignore[arg-type]  # located by with_precise
        return self._conclude(ctx, fix, accepted, precise_hypothesis(hyp, pose, self.engine_config.metric), t)

    def _per_step(self, sigma_m: float, t: float) -> float:
        """A tracked position measurement's 1-sigma, widened when it comes less than `stream.independent_after_s`
        after the previous one: such frames see nearly the same ground and share its errors, so the n
        measurements of that time tell the filter what one would (each weighs 1/n)."""
        last, self._measured_t = self._measured_t, t
        if last is None or t <= last:
            return sigma_m
        return sigma_m * math.sqrt(max(1.0, self.config.independent_after_s / (t - last)))

    def _attitude_sigma_m(self, view: FrameView, metres_per_px: float, estimate: TiltEstimate | None = None) -> float:
        """The attitude's share of a measurement's 1-sigma, metres. An assumed (nadir) attitude adds none: the
        measurement noise of untilted-looking frames was tuned with their usual tilt in it; the reported
        uncertainty still carries it."""
        if estimate is None and view.source == "assumed":
            return 0.0
        return nadir_sigma_m(view, metres_per_px, estimate)

    def _conclude(self, ctx: RegionContext, fix: Fix, accepted: bool, hyp: Hypothesis | None, t: float) -> StreamFix:
        """Book-keeping after a tracked frame: misses, the remembered pose, losing the track."""
        cfg = self.config
        if accepted and hyp is not None and fix.x is not None and fix.y is not None:
            self.misses = 0
            self._unconfirmed = False
            self._track_fixes += self._clock.now
            if self.bank is not None and self._track_fixes == self.engine_config.lock.challenge_fixes:
                self.bank.clear()  # established: no rival is judged any more
            self._remember(ctx, hyp, t)
            self._mark_good(np.array([fix.x, fix.y]), t)
        else:
            self.misses += 1
        self._count_step(accepted)
        lock = self.engine_config.lock
        young = self._young()
        if young and lock.young_max_misses and self._step_misses >= lock.young_max_misses:
            self.state = "initializing"  # a young track that stops matching is not vouched for; its place stays
        elif self._coasted_out() or self.filter.speed > cfg.max_speed_mps:
            self._lose()  # too many rejected frames, or a filter that no aircraft could follow
        reported = self._filtered_fix(ctx, fix, accepted, young)
        self._confidence = reported.confidence
        return StreamFix(self.state, reported, accepted)

    def _count_step(self, accepted: bool) -> None:
        """Keep count of the evidence steps without an accepted fix: a step misses when neither its own frame
        nor a tracked frame between it and the previous step was accepted (with a frame a second or slower,
        every frame is a step and this counts missed frames)."""
        self._matched_in_step |= accepted
        if self._clock.now:
            self._step_misses = 0 if self._matched_in_step else self._step_misses + 1
            self._matched_in_step = False

    def _young(self) -> bool:
        """Whether the track is not yet established: fewer than `lock.challenge_fixes` fixes on evidence steps."""
        lock = self.engine_config.lock
        return lock.enabled and self._track_fixes < lock.challenge_fixes

    def _coasted_out(self) -> bool:
        """Whether the rejected frames have run on too long: `lost_after` of them, unless the station sends heading
        and altitude and the track coasts on odometry with a 95 % radius still within `coast_radius_m` (then up to
        `coast_max_misses`). Without them the odometry's own heading and scale come from the track: a wrong track
        coasts as confidently as a right one."""
        cfg = self.config
        if self.misses < cfg.lost_after:
            return False
        if not self._told_pose:
            return True
        radius = self.filter.position_sigma * cfg.reported_sigmas if self.filter.initialised else math.inf
        return radius > cfg.coast_radius_m or self.misses >= cfg.coast_max_misses

    def _refine_due(self) -> bool:
        """Whether to polish this tracked frame's heading and scale: every `stream.refine_every_told` frames when
        the station sent both its heading and its altitude, else always (the track's own estimates would drift)."""
        if not self._told_pose:
            return True
        return self.frames - self._refined_at >= self.config.refine_every_told

    def _metric_due(self, ctx: RegionContext) -> bool:
        """Whether to try keypoints on this frame: always while they work, then only now and then."""
        cfg = self.engine_config.metric
        if not cfg.enabled or not ctx.features:
            return False
        if self._keypoints_unproven():
            return self._unproven_retry_due()  # never fitted here: the imagery does not allow it
        return self._metric_failures < cfg.failures_before_backoff or self.frames % cfg.lost_retry_every == 0

    def _searches_now(self) -> bool:
        """Whether a frame that is not tracked searches the region: on evidence steps (`lock.observe_every_s`)
        when the bank locks, on every frame without it."""
        return self._clock.now or not self.engine_config.lock.enabled

    def _keypoints_unproven(self) -> bool:
        """Whether this stream's first `metric.unproven_after` keypoint tries have all failed (cross-date imagery)."""
        return self._metric_fits == 0 and self._metric_tries >= self.engine_config.metric.unproven_after

    def _unproven_retry_due(self) -> bool:
        """Whether a stream whose keypoints never fitted tries them again on this frame: every
        `metric.unproven_retry_every` frames at first, the interval doubling with each failed tracked try after
        that, up to `metric.unproven_retry_max_every` (imagery that failed a dozen times rarely starts to fit)."""
        cfg = self.engine_config.metric
        retries = min(max(0, self._metric_tries - cfg.unproven_after), 30)
        every = min(cfg.unproven_retry_every << retries, max(cfg.unproven_retry_every, cfg.unproven_retry_max_every))
        return self.frames % every == 0

    def _search_metric_due(self) -> bool:
        """Whether a region search (relocalization, challenge) tries keypoints on its dense winner."""
        return not self._keypoints_unproven() or self._unproven_retry_due()

    def _normalised_with(self) -> tuple[str, int]:
        """What this frame is normalised with (see `_hypotheses`): the station's heading and altitude, the
        estimates of the track started `_tracks_started`-th, or the default hypotheses."""
        if self._told_pose:
            return ("told", 0)
        if self.state == "tracking" and self.heading_est is not None and self.scale_est is not None:
            return ("track", self._tracks_started)
        return ("default", 0)

    def _key_on(self, basis: tuple[str, int]) -> None:
        """Keep the keyed chain only while its frames share one normalisation: a frame normalised with another
        heading and scale than the key's would measure its motion in other units."""
        if basis != self._key_basis:
            self._keyed.clear()
            self._key_basis = basis

    def _lose(self) -> None:
        """Enter `lost`. A track lost before it was established may have been a wrong lock: its last
        position then does not bound where the relocalization may look (the last established track's still
        does: `_anchor`)."""
        self.state = "lost"
        self._pending = None
        self._unconfirmed = False
        if self.bank is not None:
            self.bank.clear()  # its hypotheses were last judged when the track was young: start afresh
        if self._track_fixes < self.config.established_fixes:
            self._last_good = None
            self._reckoning = None

    def _filtered_fix(self, ctx: RegionContext, fix: Fix, accepted: bool, young: bool = False) -> Fix:
        """The fix reported to the station: the filter's position when it runs, else the measurement. A young
        track's radius holds at least how far this frame's measurement moved the filter: its lock may still be
        wrong, and then the truth lies back at the prediction (a dense fix 53 m off with a 2 m radius, the frame
        after a lock, was reported within 2 m)."""
        cfg = self.config
        if not cfg.use_filter or self.filter.state is None:
            return fix
        x, y = float(self.filter.state[0]), float(self.filter.state[1])
        px, py = ctx.grid.crs_to_px(x, y)
        _, _, lat, lon = ctx.px_to_world(float(px), float(py))
        conf = fix.confidence if accepted else fix.confidence * cfg.miss_confidence_decay ** self.misses
        tracked = max(self.filter.position_sigma * cfg.reported_sigmas, cfg.reported_min_px * ctx.grid.gsd_m)
        if young and accepted and self._prior is not None:
            tracked = max(tracked, float(np.hypot(x - self._prior[0], y - self._prior[1])))
        assumed = (fix.attitude_source or self._frame_view.source) == "assumed"  # a coasting frame: the view's
        if assumed and self.scale_est is not None:  # the filter does not carry that part
            tracked = math.hypot(tracked, SIGMA_95 * self._frame_view.attitude_sigma_m(self.scale_est * ctx.grid.gsd_m))
        attitude, source = fix.attitude, fix.attitude_source
        if fix.image_center is not None and fix.x is not None and fix.y is not None:  # the same offset from the nadir
            cx, cy = fix.image_center["x"] + x - fix.x, fix.image_center["y"] + y - fix.y
        else:  # no measurement: the frame's view, heading and scale place the image centre
            view = self._frame_view
            heading, scale = self._frame_pose
            cx, cy = np.array([x, y]) - view.nadir_offset_m(heading, scale * ctx.grid.gsd_m)
            attitude = {"roll_deg": round(view.attitude.roll_deg, 3), "pitch_deg": round(view.attitude.pitch_deg, 3),
                        "yaw_deg": round((heading + self.convergence_deg) % 360.0, 3)}
            source = view.source
        clon, clat = ctx.wgs84(float(cx), float(cy))
        centre = {"lat": clat, "lon": clon, "x": float(cx), "y": float(cy)}
        return replace(fix, x=x, y=y, lat=lat, lon=lon, confidence=float(conf), image_center=centre,
                       attitude=attitude, attitude_source=source,
                       uncertainty_m=max(tracked, float(fix.uncertainty_m or 0.0) if accepted else 0.0),
                       status=fix.status if accepted else "no_match")

    def _reachable(self, position: np.ndarray, uncertainty_m: float, t: float) -> bool:
        """Whether a relocalization is within flying distance of the last accepted fix and, when the station
        sends heading and altitude, within reach of where the odometry has carried that fix, and the last
        established track's (`stream.reach_drift_share`; the latter also once a young track after it was lost)."""
        cfg = self.config
        if self._last_good is not None:
            last, when = self._last_good
            reach = cfg.max_speed_mps * max(0.0, t - when) + cfg.reach_sigmas * uncertainty_m + cfg.reach_slack_m
            if float(np.hypot(*(position - last))) > reach:
                return False
        if not self._told_pose:
            return True
        return all(r.allows(position, cfg.reach_sigmas * uncertainty_m, self.odometry, cfg.reach_drift_share,
                            cfg.max_speed_mps, cfg.reach_slack_m)
                   for r in (self._reckoning, self._anchor) if r is not None)

    def _search_bound(self, ctx: RegionContext) -> tuple[float, float, float] | None:
        """Where a search after an established track was lost can find an acceptable fix (`_reachable`), as a
        prior (x, y, radius_m; grid metres): the disc around where the odometry carried that track's last fix, when
        the station sends heading and altitude; None without it or when the disc holds the whole region. One cell
        side is added to the reach (and the slack): a placement inside may come from a cell whose centre is not."""
        if self._anchor is None or not self._told_pose:
            return None
        cfg, grid = self.config, ctx.grid
        centre = self._anchor.position(self.odometry)
        radius = (self._anchor.reach_m(cfg.reach_drift_share, cfg.max_speed_mps) + cfg.reach_slack_m
                  + grid.cell_px * grid.gsd_m)
        if radius >= math.hypot(grid.width, grid.height) * grid.gsd_m:
            return None
        return float(centre[0]), float(centre[1]), float(radius)

    def _weak_counts(self, bound: tuple[float, float, float] | None) -> bool:
        """Whether a search over `bound` (`_search_bound`) counts weak placements as sightings
        (`lock.bounded_min_score`): only while the anchor's dead-reckoned reach is within
        `lock.bounded_weak_reach_m`."""
        if bound is None or self._anchor is None:
            return False
        reach = self._anchor.reach_m(self.config.reach_drift_share, self.config.max_speed_mps)
        return reach <= self.engine_config.lock.bounded_weak_reach_m

    def _mark_good(self, position: np.ndarray, t: float) -> None:
        """Keep this accepted fix as the last good one, and dead-reckon from it on when the station sends heading
        and altitude (else no odometry bound is kept)."""
        self._last_good = (position, t)
        self._reckoning = None
        if self._told_pose:
            radius = self.filter.position_sigma * self.config.reported_sigmas if self.filter.initialised else 0.0
            self._reckoning = DeadReckoning(position.copy(), radius, self.odometry.copy())
            if self._track_fixes >= self.config.established_fixes:
                self._anchor = DeadReckoning(position.copy(), radius, self.odometry.copy())

    def _remember(self, ctx: RegionContext, hyp: Hypothesis, t: float) -> None:
        """Keep the matched heading and scale, and their rates of change (to predict the next frame)."""
        cfg = self.config
        heading, scale = hyp.heading_deg, hyp.scale
        if self.heading_est is not None and self.scale_est is not None and self._est_t is not None and t > self._est_t:
            dt = t - self._est_t
            turn = (heading - self.heading_est + 180.0) % 360.0 - 180.0
            self._heading_rate = float(np.clip(turn / dt, -cfg.max_turn_rate_dps, cfg.max_turn_rate_dps))
            zoom = self._max_zoom_rate(ctx, scale)
            self._log_scale_rate = float(np.clip(math.log(scale / self.scale_est) / dt, -zoom, zoom))
        self.scale_est, self.heading_est, self._est_t = scale, heading, t
        self._scale_bounds = self._scale_range(ctx, hyp.scale_known)

    def _max_zoom_rate(self, ctx: RegionContext, scale: float) -> float:
        """The fastest change of log scale a track may predict, 1/s: `max_zoom_rate`, and no more than the fastest
        climb served (`max_climb_mps`) over the altitude this scale means. Two frames' scales, each matched to a
        few percent, would otherwise predict a runaway zoom that the next match follows."""
        cfg = self.config
        altitude = altitude_from_scale(scale, ctx.grid.gsd_m, self._frame_width or 1, self._hfov)
        return min(cfg.max_zoom_rate, cfg.max_climb_mps / max(altitude, 1.0))

    def _predicted_pose(self, t: float) -> tuple[float, float]:
        """Heading and scale expected at time t from the last match and its rates (scale kept in range)."""
        dt = max(0.0, t - (self._est_t or t))
        scale = (self.scale_est or 1.0) * math.exp(self._log_scale_rate * dt)
        lo, hi = self._scale_bounds
        return (self.heading_est or 0.0) + self._heading_rate * dt, float(np.clip(scale, lo, hi))

    def _scale_range(self, ctx: RegionContext, scale_known: bool) -> tuple[float, float]:
        """Scales (working px per frame px) of the region's altitude range, with a wide margin.

        Without altitude telemetry the scale is only known from matching; this keeps it from drifting
        to an altitude the region was never meant for.
        """
        if scale_known:
            return (0.0, math.inf)
        width = self._frame_width or 1
        lo_alt, hi_alt = ctx.altitude_range_m
        lo_margin, hi_margin = self.config.scale_margin
        per_metre = footprint_m(1.0, self._hfov) / width / ctx.grid.gsd_m
        return lo_alt * lo_margin * per_metre, hi_alt * hi_margin * per_metre

    def _relocalize(self, ctx: RegionContext, view: FrameView, hyps: list[Hypothesis], t: float) -> StreamFix:
        cfg, engine = self.config, self.engine_config
        grid = ctx.grid
        rgb = view.rgb
        self.window.fill(lambda crop: self._encode(ctx, crop))  # the frames the track took unencoded
        vote = ctx.vote(self.window, engine)
        bound = self._search_bound(ctx)  # beyond it no fix can be accepted: the search looks there only
        prior = None
        if vote is not None and vote.frames >= cfg.vote_min_frames and vote.share >= cfg.vote_min_share:
            if bound is None or math.hypot(vote.x - bound[0], vote.y - bound[1]) <= bound[2]:
                prior = (vote.x, vote.y, grid.cell_px * grid.gsd_m)
        seen: list[Placement] = []
        metric = self._search_metric_due()
        first = prior or bound
        fix, placement, precise = localize_once(ctx, ctx.realtime, rgb, hyps, engine, first, self._hfov, view.mask,
                                                seen, metric)
        if prior is not None and fix.status == "no_match":
            fix, placement, precise = localize_once(ctx, ctx.realtime, rgb, hyps, engine, bound, self._hfov,
                                                    view.mask, seen, metric)
        matched = fix.status != "no_match" and fix.x is not None and fix.y is not None and placement is not None
        self._metric_fits += precise is not None
        if matched and placement is not None:
            estimate = self._fused(estimated_pose(precise, view, engine.attitude, self._lens), t, view)
            at_nadir(ctx, fix, view, placement.hypothesis.heading_deg, placement.hypothesis.scale * grid.gsd_m,
                     estimate)
        if engine.lock.enabled:
            return self._lock_by_bank(ctx, view, hyps, fix, placement if matched else None, seen, t,
                                      self._weak_counts(bound))
        if not matched or fix.x is None or fix.y is None or placement is None:
            return StreamFix(self.state, fix, False)
        position = np.array([fix.x, fix.y])
        if not self._reachable(position, float(fix.uncertainty_m or 0.0), t):
            return StreamFix(self.state, fix, False)  # farther than the aircraft can have flown since it was lost
        # a lone confident fix may start a track, but a lost track needs two consistent ones to resume
        confirmed = self.state == "initializing" and fix.confidence >= cfg.lock_alone_confidence and fix.status == "ok"
        consistent = False
        if self._pending is not None and fix.confidence >= cfg.lock_confidence:
            moved = self.odometry - self._pending[1]
            expected = self._pending[0] + moved
            agree_m = max(cfg.consistent_strides * grid.stride_px * grid.gsd_m, cfg.consistent_min_m)
            consistent = float(np.hypot(*(position - expected))) <= agree_m
        confirmed |= consistent
        previous = self._pending
        self._pending = (position, self.odometry.copy(), t)
        if confirmed:
            self.state = "tracking"
            self.misses = self._step_misses = self._track_fixes = 0
            self.filter.reset(fix.x, fix.y, t, max(float(fix.uncertainty_m or 1.0), grid.gsd_m))
            if consistent and previous is not None and t > previous[2]:  # only a consistent pair gives a velocity
                velocity = (position - previous[0]) / (t - previous[2])
                speed = float(np.hypot(*velocity))
                if speed <= cfg.max_speed_mps:
                    self.filter.set_velocity(velocity)
            self._remember(ctx, placement.hypothesis, t)
            self._mark_good(position, t)
        return StreamFix(self.state, fix, confirmed)

    def _bank(self, ctx: RegionContext) -> HypothesisBank:
        """The session's hypothesis bank (its gate in the region's grid strides)."""
        if self.bank is None:
            self.bank = HypothesisBank(self.engine_config.lock, ctx.grid.stride_px * ctx.grid.gsd_m)
        return self.bank

    def _lock_by_bank(self, ctx: RegionContext, view: FrameView, hyps: list[Hypothesis], fix: Fix,
                      best: Placement | None, seen: list[Placement], t: float, bounded: bool = False) -> StreamFix:
        """Relocalization through the hypothesis bank: the frame's matches are judged against every hypothesis
        carried by odometry; the track (re)starts only on a hypothesis that clearly beats its rivals. `bounded`:
        the search looked only where the lost track can be (`_search_bound`), so weaker matches count."""
        bank = self._bank(ctx)
        sightings = sightings_of(ctx, view, seen, fix, best, self.engine_config, bounded)
        bank.observe(sightings + probes(ctx, view, hyps, bank, sightings, self.engine_config, bounded))
        verdict = bank.verdict()
        if verdict is None or not verdict.locked:
            return StreamFix(self.state, fix, False)
        if not self._reachable(np.array([verdict.x, verdict.y]), self._lock_sigma_m(ctx, fix, verdict), t):
            return StreamFix(self.state, fix, False)  # farther than the aircraft can have flown since it was lost
        return StreamFix("tracking", self._start_track(ctx, fix, verdict, t, self._found(bank, sightings, verdict)), True)

    @staticmethod
    def _found(bank: HypothesisBank, sightings: list[Sighting], verdict: Lock) -> bool:
        """Whether the frame's own search (not a probe, not evidence carried from earlier steps) put its strongest
        match on the leading hypothesis."""
        if not sightings:
            return False
        top = max(sightings, key=lambda s: s.score)
        return math.hypot(top.x - verdict.x, top.y - verdict.y) <= bank.gate_m(verdict.hypothesis)

    @staticmethod
    def _at_lead(fix: Fix, verdict: Lock) -> bool:
        """Whether the frame's own fix is the leading hypothesis's latest match."""
        return fix.x is not None and fix.y is not None and math.hypot(fix.x - verdict.x, fix.y - verdict.y) < 1.0

    def _lock_sigma_m(self, ctx: RegionContext, fix: Fix, verdict: Lock) -> float:
        """The 1-sigma-ish radius a lock starts the filter with: the fix's own when it is the leader's match."""
        at_lead = self._at_lead(fix, verdict)
        radius = float(fix.uncertainty_m or 0.0) if at_lead else self._bank(ctx).gate_m(verdict.hypothesis)
        return max(radius, ctx.grid.gsd_m)

    def _start_track(self, ctx: RegionContext, fix: Fix, verdict: Lock, t: float, found: bool) -> Fix:
        """Start (or move) the track onto the bank's leading hypothesis; returns the fix reported there. `found`:
        the frame's own search matched it best (else the track is not vouched for until a tracked frame is)."""
        sigma = self._lock_sigma_m(ctx, fix, verdict)
        self.state = "tracking"
        self.misses = self._step_misses = self._track_fixes = 0
        self._matched_in_step = False  # the frames after this step, up to the next, make its span
        self._pending = None
        self.filter.reset(verdict.x, verdict.y, t, sigma)  # its velocity comes from the odometry that follows
        # locked on a probe or the bank's carried evidence while the frame's own search won elsewhere: the track
        # is followed, but reported `initializing` until a tracked frame of its own matches it
        self._unconfirmed = not found
        self._tracks_started += 1  # its estimates normalise the frames from now: the keyed chain starts afresh
        last = verdict.hypothesis.last
        if last is not None:
            frame = self._previous  # this frame's main hypothesis: whether the station's telemetry fixes the scale
            self.scale_est, self.heading_est, self._est_t = last.scale, last.heading_deg, t
            self._heading_rate = self._log_scale_rate = 0.0
            self._scale_bounds = self._scale_range(ctx, frame is not None and frame.scale_known)
        self._mark_good(np.array([verdict.x, verdict.y]), t)
        if self._at_lead(fix, verdict):
            return replace(fix, status="ok")
        px, py = ctx.grid.crs_to_px(verdict.x, verdict.y)
        x, y, lat, lon = ctx.px_to_world(float(px), float(py))
        return replace(fix, status="ok", x=x, y=y, lat=lat, lon=lon, uncertainty_m=SIGMA_95 * sigma)

    def _challenged(self) -> bool:
        """Whether a young track still has to fend off rival hypotheses."""
        lock = self.engine_config.lock
        due = self._clock.now and self._clock.steps % max(1, lock.challenge_every) == 0
        return self._young() and self.bank is not None and due

    def _challenge(self, ctx: RegionContext, view: FrameView, hyps: list[Hypothesis], t: float,
                   result: StreamFix) -> StreamFix:
        """A young track against its rivals: the frame is also searched over the whole region (or, after an
        established track was lost, over `_search_bound`); when another hypothesis clearly beats the tracked one,
        the track moves there."""
        bank = self._bank(ctx)
        seen: list[Placement] = []
        bound = self._search_bound(ctx)  # after an established track was lost: only a rival there could take over
        fix, best, _ = localize_once(ctx, ctx.realtime, view.rgb, hyps, self.engine_config, bound, self._hfov,
                                     view.mask, seen, self._search_metric_due())
        matched = best if best is not None and fix.x is not None and fix.status != "no_match" else None
        if matched is not None:
            at_nadir(ctx, fix, view, matched.hypothesis.heading_deg, matched.hypothesis.scale * ctx.grid.gsd_m)
        weak = self._weak_counts(bound)
        sightings = sightings_of(ctx, view, seen, fix, matched, self.engine_config, weak)
        state = self.filter.state
        if result.accepted and state is not None:  # the track's own match is a sighting of the tracked place
            main = hyps[len(hyps) // 2]
            side = template_side(main, self.engine_config)
            score = weighed_score(max(result.fix.score, 1e-3), side, main.scale_known, self.engine_config)
            sightings.append(Sighting(float(state[0]), float(state[1]), score,
                                      self.heading_est or 0.0, self.scale_est or 1.0))
        bank.observe(sightings + probes(ctx, view, hyps, bank, sightings, self.engine_config, weak))
        verdict = bank.verdict()
        if state is None or verdict is None or not verdict.locked:
            return result
        if math.hypot(verdict.x - float(state[0]), verdict.y - float(state[1])) <= bank.gate_m(verdict.hypothesis):
            return result  # the tracked place leads
        return StreamFix("tracking", self._start_track(ctx, fix, verdict, t, self._found(bank, sightings, verdict)), True)

    def move_to(self, target: RegionContext, mapping: LocalMap) -> None:
        """Hand the track over to another region (`mapping`: this region's working CRS to the target's, near
        the track): the filter, the pose estimates and the last fix move into the target's CRS and pixels;
        what compares images or vectors of this region (the window, the bank, the previous frame) starts afresh."""
        source_gsd = self.context.grid.gsd_m if self.context is not None else target.grid.gsd_m
        factor = mapping.scale * source_gsd / target.grid.gsd_m  # target working px per source working px
        if self.filter.state is not None:
            self.filter.state = np.concatenate([mapping.point(self.filter.state[:2]),
                                                mapping.vector(self.filter.state[2:])])
            self.filter.cov = mapping.covariance(self.filter.cov)
        if self.heading_est is not None:
            self.heading_est = (self.heading_est + mapping.rotation_deg) % 360.0
        if self.scale_est is not None:
            self.scale_est *= factor
        self._scale_bounds = (self._scale_bounds[0] * factor, self._scale_bounds[1] * factor)
        heading, scale = self._frame_pose
        self._frame_pose = ((heading + mapping.rotation_deg) % 360.0, scale * factor)
        if self._last_good is not None:
            self._last_good = (mapping.point(self._last_good[0]), self._last_good[1])
        self._reckoning = self._anchor = None  # the odometry sums restart in the target's grid
        self._offset = mapping.vector(self._offset)
        self.region_id = target.region.id
        self.generation = target.generation
        self.context = target
        self.window.clear()
        self.bank = None
        self._pending = None
        self._previous, self._previous_t = None, None
        self._motion.clear()
        self._keyed.clear()
        state = self.filter.state
        where = (float(state[0]), float(state[1])) if state is not None else (None, None)
        self.convergence_deg = target.convergence_deg(*where)
