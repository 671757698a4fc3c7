"""Every knob of the localization engine, in typed frozen sections of one `EngineConfig`.

The defaults are the shipped behaviour (measured on cross-year NAIP and the Turku mosaic). An engine
gets its configuration once, at construction (`Engine(..., config=...)`); nothing changes it later.
`PRESETS` names the configurations the evaluation compares (the ablations of the streaming matcher).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from app.localize.correlate import Peak


def knob(default: Any, doc: str) -> Any:
    """A config field with its default and a one-line description (unit and meaning)."""
    return field(default=default, metadata={"doc": doc})


def section(cls: type, doc: str) -> Any:
    """A nested config section with its default values."""
    return field(default_factory=cls, metadata={"doc": doc})


@dataclass(frozen=True)
class OneShotConfig:
    """Knobs of the one-shot search (defaults measured on cross-year NAIP); a stream's relocalization uses it too."""

    k: int = knob(10, "neighbours retrieved per hypothesis")
    verify: int = knob(12, "candidate cells verified densely (all hypotheses together)")
    accept_score: float = knob(0.16, "orientation NCC at or above which a peak is a match")
    accept_psr: float = knob(6.0, "peak-to-sidelobe ratio at which a weaker peak is a match too")
    min_score: float = knob(0.04, "NCC never accepted below (low-texture imagery gives low but sharp peaks)")
    weak_factor: float = knob(1.5, "a best score below accept_score times this is weak (try the whole map)")
    global_fallback: bool = knob(True, "small maps: also try a whole-map correlation when retrieval is weak")
    global_max_hypotheses: int = knob(4, "hypotheses correlated over the whole map in that fallback")
    global_hits_per_hypothesis: int = knob(3, "retrieved hits per fallback hypothesis that pick the hypotheses")
    ambiguous_ratio: float = knob(0.94, "a distinct second place this close to the best (score ratio) is ambiguous")
    claim_min_confidence: float = knob(0.65, "a one-shot fix less confident than this is `ambiguous`: its position is "
                                             "given, not vouched for (under 5 % wrong locks above it on NAIP "
                                             "one-shots: scripts/calibrate_claim.py)")
    regions_agree_m: float = knob(50.0, "two regions' fixes closer than this (or than either's uncertainty_m) are one "
                                        "place; farther apart and both claimed, the search across regions gives none")
    refine: bool = knob(True, "polish heading and scale of the best placement")
    keypoints: bool = knob(True, "without heading or altitude, let map keypoints propose them")
    keypoint_radius_px: float = knob(6.0, "search radius around a keypoint guess, working px")
    keypoint_rival_share: float = knob(0.5, "a keypoint guess whose runner-up similarity (among the other matches) "
                                            "has more than this share of its inliers is repeated structure: no guess")
    keypoint_min_inliers: int = knob(20, "the metric fit seeded from a keypoint guess needs this many inliers to "
                                         "place the frame against the dense registration's choice (about where "
                                         "inliers / (inliers + 10) reaches claim_min_confidence)")
    keypoint_polish_sigmas: float = knob(2.5, "the metric fit seeded from a keypoint guess polishes within this many "
                                              "sigmas of its residuals (real frames scatter more than rendered ones)")
    ambiguous_confidence: float = knob(0.4, "the confidence of a fix made `ambiguous` because its evidence conflicts "
                                            "is at most this (below the claim threshold and a stream's "
                                            "lock_confidence)")
    keypoint_agree_factor: float = knob(3.0, "a confident dense fix and a keypoint fix farther apart than this "
                                             "many times the larger uncertainty_m disagree: `ambiguous`")
    verify_strides: int = knob(1, "verification radius: half a cell plus this many strides")

    def accepts(self, peak: Peak) -> bool:
        """Whether a correlation peak counts as a match."""
        return peak.score >= self.accept_score or (peak.psr >= self.accept_psr and peak.score >= self.min_score)


@dataclass(frozen=True)
class FixConfig:
    """How a placement becomes a Fix: rivals, confidence and the uncertainty radius."""

    rival_min_px: float = knob(4.0, "placements at least this far (working px) from the best are rivals")
    rival_side_divisor: float = knob(4.0, "... or the template side over this, when larger")
    uncertainty_scale: float = knob(0.6, "uncertainty radius in GSDs per px of peak spread (confident fixes inside)")
    uncertainty_base_px: float = knob(0.5, "peak spread of a peak of zero width, working px")
    uncertainty_per_width: float = knob(0.5, "peak spread per px of the peak's half width")
    uncertainty_lead_knee: float = knob(0.3, "a lead over rivals (relative score) below this widens the radius")
    uncertainty_lead_gain: float = knob(4.0, "... by this factor per unit of lead missing")
    score_mid: float = knob(0.22, "NCC at which the height term of the confidence is 0.5")
    score_width: float = knob(0.04, "logistic width of that term, NCC")
    psr_mid: float = knob(8.0, "peak-to-sidelobe ratio at which the sharpness term is 0.5")
    psr_width: float = knob(1.0, "logistic width of that term")
    lead_mid: float = knob(0.12, "relative lead over rivals at which the lead term is 0.5")
    lead_width: float = knob(0.04, "logistic width of that term")


@dataclass(frozen=True)
class StreamConfig:
    """Switches and thresholds of the streaming matcher (each part can be turned off for ablations)."""

    sparse: bool = knob(True, "search around the prediction instead of the whole map")
    sliding_window: bool = knob(True, "vote over the last W frames (off: W = 1)")
    refine: bool = knob(True, "polish heading/scale of tracked frames...")
    refine_every_told: int = knob(6, "... but only every n-th tracked frame when the station sends heading and "
                                     "altitude (the told pose is near; the rest take it as told)")
    use_filter: bool = knob(True, "Kalman filter with outlier gating (off: raw measurements)")
    lock_confidence: float = knob(0.5, "two consecutive consistent relocalizations this confident lock")
    lock_alone_confidence: float = knob(0.9, "a first relocalization this confident locks alone")
    lost_after: int = knob(6, "consecutive rejected frames before the track is lost")
    coast_radius_m: float = knob(30.0, "... unless the station sends heading and altitude and the coasting track's "
                                       "95 % radius is still within this: it keeps tracking on odometry (its "
                                       "uncertainty growing)...")
    coast_max_misses: int = knob(30, "... for at most this many consecutive rejected frames")
    register_every_s: float = knob(0.2, "a tracked frame whose filter is tight (the station sends heading and "
                                         "altitude, the last frame matched, the 95 % radius within `coast_radius_m`) "
                                         "is registered against the map only this often (capture time) and on "
                                         "evidence steps; the frames between coast on odometry")
    independent_after_s: float = knob(1.0, "tracked position measurements closer in time than this share their errors "
                                           "(the same ground in view): each weighs its share of one")
    established_fixes: int = knob(10, "a track lost before this many accepted fixes may have been a wrong lock")
    window_every_tracking: int = knob(4, "while tracking, the window takes every n-th frame")
    min_radius_m: float = knob(15.0, "smallest tracking search radius, metres")
    search_sigmas: float = knob(3.0, "tracking search radius in filter position sigmas")
    track_heading_steps_deg: tuple[float, ...] = knob((-10.0, -5.0, 0.0, 5.0, 10.0),
                                                      "headings tried around the track's when none is sent, deg")
    track_scale_steps: tuple[float, ...] = knob((0.94, 1.0, 1.06), "scale factors tried when no altitude is sent")
    scale_margin: tuple[float, float] = knob((0.5, 2.0), "factors by which tracked altitudes may leave the region's range")
    max_speed_mps: float = knob(120.0, "faster than any drone served: the track is wrong, m/s")
    max_turn_rate_dps: float = knob(60.0, "clamp of the predicted turn rate, deg/s")
    max_zoom_rate: float = knob(0.5, "clamp of the predicted rate of log scale (altitude) change, 1/s")
    max_climb_mps: float = knob(15.0, "fastest climb or descent served, m/s: without altitude telemetry it also "
                                      "clamps that rate, to this over the tracked altitude")
    measurement_uncertainty_divisor: float = knob(1.5, "filter measurement sigma: the fix's uncertainty over this")
    measurement_sigma_min_px: float = knob(0.3, "smallest measurement sigma, working px")
    measurement_confidence_floor: float = knob(0.1, "confidence below this widens the measurement sigma no further")
    miss_confidence_decay: float = knob(0.5, "reported confidence factor per consecutive rejected frame")
    reported_sigmas: float = knob(2.4477, "reported uncertainty in filter position sigmas (2.4477: the 95 % radius "
                                          "of a 2-D Gaussian)")
    reported_min_px: float = knob(0.5, "smallest reported uncertainty, working px")
    reported_velocity_sigma_mps: float = knob(10.0, "fixes report the filter velocity once its 1-sigma is below this, m/s")
    reach_sigmas: float = knob(3.0, "relocalization reach: fix uncertainties added to the flying distance")
    reach_slack_m: float = knob(50.0, "... plus this many metres")
    reach_drift_share: float = knob(0.1, "with the station's heading and altitude, a relocalization must also lie "
                                         "within this share of the distance flown on odometry since the last fix "
                                         "(plus full speed over the time without a measured step, the two fixes' "
                                         "radii and the slack) of where the odometry carried that fix")
    vote_min_frames: int = knob(2, "window frames a vote needs to bound the relocalization")
    vote_min_share: float = knob(0.3, "share of all votes the winning cluster needs for that")
    consistent_strides: int = knob(3, "two relocalizations agree within this many grid strides...")
    consistent_min_m: float = knob(30.0, "... or this many metres, whichever is larger")
    track_max_points: int = knob(20_000, "a session keeps its latest this many track points (older ones drop)")
    handover_margin_m: float = knob(100.0, "a roaming track looks for another region once its frame's footprint comes "
                                           "this close to its region's edge; it moves to one with this much more room")
    handover_check_every: int = knob(5, "frames between two looks for such a region while none has been found")


@dataclass(frozen=True)
class LockConfig:
    """Locking a track: several place hypotheses carried by odometry until one clearly beats the others."""

    enabled: bool = knob(True, "lock through the hypothesis bank (off: a lone confident fix, or two consistent, lock)")
    window_frames: int = knob(10, "frames of evidence a hypothesis is judged on")
    min_support: int = knob(6, "frames of that window in which a match must land on the hypothesis before it locks")
    min_ratio: float = knob(3.0, "its evidence must exceed the best distinct rival's by this factor")
    rival_floor: float = knob(0.16, "a rival's evidence counts as at least this much (one weak match)")
    gate_m: float = knob(30.0, "a match lands on a hypothesis within this many metres of its odometry prediction...")
    gate_strides: float = knob(0.3, "... or this many grid strides, whichever is larger")
    gate_growth: float = knob(0.1, "... widened by this share of the distance flown on odometry since its last match")
    max_hypotheses: int = knob(16, "hypotheses kept (the least supported are dropped)")
    probe_top: int = knob(4, "the best this many hypotheses are also searched for where odometry puts them, when "
                             "the frame's retrieval did not land on them")
    observe_every_s: float = knob(0.5, "evidence steps are frames at least this much capture time apart (closer "
                                        "ones repeat the evidence): a relocalization searches and the bank judges "
                                        "only on steps, and a young track's challenges and fixes count in steps")
    challenge_fixes: int = knob(10, "a track with fewer accepted fixes (on evidence steps) is still challenged by "
                                    "rival hypotheses")
    challenge_every: int = knob(2, "... on every n-th evidence step (each challenge is a whole-region search, or "
                                   "one over the reach of an established track lost before)")
    young_max_misses: int = knob(1, "such a young track unlocks (back to initializing) after this many consecutive "
                                    "evidence steps without a matched frame (0: never; it is lost as any track)")
    bounded_min_score: float = knob(0.12, "a lost track whose search is bounded to where it can be (the dead-reckoned "
                                          "reach, `stream.reach_drift_share`) also counts placements this strong "
                                          "(orientation NCC) as sightings, below the one-shot's acceptance: the bound "
                                          "leaves few look-alikes, and the bank still needs its support and ratio")
    bounded_weak_reach_m: float = knob(300.0, "... while that reach is within this many metres (blind time widens it "
                                              "by full speed: a wide disc holds look-alikes again)")


@dataclass(frozen=True)
class WindowConfig:
    """The sliding-window vote over candidate cells (Algorithm 1)."""

    w_min: int = knob(3, "window length in steady flight, frames")
    w_max: int = knob(10, "window length after a turn or an altitude change, frames")
    tau: float = knob(0.35, "similarity at or above which a frame-cell pair votes")
    magnitude_power: float = knob(0.25, "weight of the magnitude ratio in the weighted cosine")
    turn_deg: float = knob(25.0, "a heading change this large widens the window, deg")
    altitude_change: float = knob(0.15, "so does a relative scale change this large (log)")
    weighted: bool = knob(True, "False: plain cosine (ablation)")
    vote_floor: float = knob(1e-3, "vote weight of a pair exactly at tau")
    smoothing_bins: int = knob(1, "vote map smoothing and cluster radius, bins")
    nearest_k: int = knob(256, "regions too large to hold their cells: each frame votes over its k nearest cells "
                                "(sqlite-vec answers at most 4096)")


@dataclass(frozen=True)
class RegisterConfig:
    """Dense registration: template sizes, coarse-to-fine matching, heading/scale refinement."""

    max_template_px: int = knob(256, "templates are centre crops at most this large, working px")
    evidence_side_px: int = knob(64, "without an altitude a match's evidence is its score x its template's side "
                                     "over this: matches at different scales compare by it")
    refine_template_px: int = knob(128, "heading and scale are polished on a central crop this large")
    coarse_above_px: int = knob(160, "larger templates are matched coarse-to-fine")
    coarse_template_px: int = knob(80, "template side at the coarse level")
    coarse_min_template_px: int = knob(8, "smallest coarse template side")
    coarse_radius_px: int = knob(64, "... over search radii larger than this (tracking windows are matched directly)")
    fine_radius_factor: float = knob(2.0, "fine search radius in coarse-level pixels")
    refine_radius_px: float = knob(3.0, "search radius of each refinement trial, working px")
    refine_heading_step_deg: float = knob(4.0, "first heading step of the refinement, deg")
    refine_heading_step_known_deg: float = knob(2.0, "... when the station sent the heading")
    refine_scale_step: float = knob(0.04, "first relative scale step of the refinement")
    refine_scale_step_known: float = knob(0.02, "... when the station sent the altitude")
    refine_rounds: int = knob(2, "refinement rounds, each halving the steps")
    final_radius_px: float = knob(2.0, "search radius of the refined full template, working px")
    max_window_px: int = knob(8_000_000, "largest map window one placement correlates over, px")
    keep_ratio: float = knob(0.98, "the refined placement replaces the start only when scoring this share of it")


@dataclass(frozen=True)
class CorrelateConfig:
    """The orientation field and the analysis of correlation peaks."""

    smooth_sigma: float = knob(1.0, "Gaussian blur before the gradients, px")
    soft_eps: float = knob(100.0, "gradient energy below which orientation is damped (suppresses noise)")
    exclusion_min_px: int = knob(4, "second-peak exclusion radius at least this, px")
    exclusion_divisor: int = knob(4, "... else the template's smaller side divided by this")
    psr_exclusion_px: int = knob(3, "half side of the box around the peak left out of the sidelobe, px")
    psr_min_samples: int = knob(16, "fewer sidelobe samples give a PSR of 0")
    width_max_px: int = knob(64, "peak half widths are measured up to this, px")


@dataclass(frozen=True)
class FrameConfig:
    """Hypotheses of a frame on the map."""

    headings_deg: tuple[float, ...] = knob(tuple(float(h) for h in range(0, 360, 30)),
                                           "headings tried without a heading from the station, deg")
    scale_steps: int = knob(4, "scales spanning the region's altitude range without an altitude")
    min_side_px: int = knob(16, "smallest frame side and normalised square, px")
    antialias_sigma: float = knob(0.5, "pre-blur sigma per unit of shrink factor, px")
    antialias_min_sigma: float = knob(0.6, "shrinks needing less blur than this are not blurred, px")
    work_max_px: int = knob(4_000_000, "decoded frames larger than this are shrunk to it before any other stage, px")
    max_side_px: int = knob(4096, "largest normalised square side; telemetry asking for more is refused, px")
    hypotheses_max_px: int = knob(32_000_000, "all hypotheses of a frame together (beyond: central crops), px")
    scale_margin: tuple[float, float] = knob((0.5, 2.0),
                                             "factors by which proposed scales may leave the region's altitude range")


@dataclass(frozen=True)
class OdometryConfig:
    """Frame-to-frame phase correlation."""

    dft_sides: tuple[int, ...] = knob((128, 96, 64, 48, 32, 16), "comparison sizes (even, unpadded DFTs), largest first")
    min_side_px: int = knob(16, "frames smaller than this give no step")
    min_response: float = knob(0.15, "phase-correlation response at or below which a step is not trusted (most "
                                     "such steps of the simulated Turku flights were off by a third of the frame)")
    untold_min_response: float = knob(0.15, "the same for a frame without the station's heading and altitude: its "
                                            "step is measured in the track's own heading and scale, moves the "
                                            "hypotheses as measured and feeds the filter only past the outlier test")
    sigma_px: float = knob(1.0, "1-sigma error of one step at least, working px")
    max_accel_mps2: float = knob(2.0, "a step whose velocity departs from the median of the last three measured by "
                                      "more than this acceleration over the frame interval (plus 3 sigma of the "
                                      "steps) is an outlier, e.g. a moving car the correlation followed, m/s^2")
    dead_reckon_s: float = knob(4.0, "an outlier or unmeasured step is dead-reckoned on the latest step that passed "
                                     "while that one is at most this old, seconds")
    sigma_share: float = knob(0.015, "1-sigma error of one step per axis as a share of the compared square's side "
                                     "(measured 0.026 on a NAIP cross-year flight and 0.027 on a Turku one; the "
                                     "honest 0.025 let wrong NAIP tracks without telemetry survive: 4.9 -> 9 % of "
                                     "frames misleading)")
    keyframes: bool = knob(True, "steps measured from the frame that started the chain while the frames overlap "
                                 "it, instead of frame to frame (their errors no longer add up)")
    key_max_share: float = knob(0.3, "a new keyframe starts when the motion from the last passes this share of the "
                                     "frame's side")
    key_residual_px: float = knob(3.0, "a keyed measurement farther than this from the chained prediction is not "
                                       "used (the frame step is, and a new chain starts), working px")


@dataclass(frozen=True)
class KeypointConfig:
    """SIFT keypoints proposing heading and scale when the station sends neither."""

    max_map_px: int = knob(16_000_000, "larger maps get no keypoint index (too slow to build), px")
    map_features: int = knob(40_000, "SIFT features of the map")
    frame_features: int = knob(1500, "SIFT features of a frame")
    frame_max_px: int = knob(1_500_000, "frames are shrunk to at most this before their keypoints are found, px")
    ratio: float = knob(0.8, "Lowe's ratio test")
    min_inliers: int = knob(12, "fewer agreeing keypoints give no guess")
    rival_min_inliers: int = knob(4, "a runner-up similarity (repeated structure) counts from this many inliers")
    ransac_px: float = knob(4.0, "RANSAC reprojection threshold, map px")
    ransac_iterations: int = knob(4000, "RANSAC iterations")
    ransac_confidence: float = knob(0.999, "RANSAC confidence")
    flann_trees: int = knob(4, "FLANN k-d trees")
    flann_checks: int = knob(64, "FLANN leaf checks per query")


@dataclass(frozen=True)
class FeatureConfig:
    """Local features of the map (extracted at ingestion) and of frames."""

    max_map_gsd_ratio: float = knob(4.0, "registration pixels are at most this many times finer than working ones")
    max_map_px: int = knob(200_000_000, "registration rasters larger than this are coarsened, px")
    tile_px: int = knob(1024, "map features are extracted tile by tile, px")
    tile_overlap_px: int = knob(32, "tiles overlap by this much so no keypoint is cut, px")
    features_per_mpx: int = knob(4000, "SIFT features kept per million map pixels")
    contrast_threshold: float = knob(0.03, "SIFT contrast threshold (lower finds more in low-texture imagery)")
    bucket_px: int = knob(256, "bucket side of the keypoint index, registration px")
    frame_features: int = knob(2000, "SIFT features of a frame")
    frame_max_side_px: int = knob(1024, "frames larger than this are described at this size, px")


@dataclass(frozen=True)
class MetricConfig:
    """Metric registration: frame keypoints against the map's, around a coarse placement."""

    enabled: bool = knob(True, "run the keypoint registration (off: dense orientation registration only)")
    gate_min_px: float = knob(12.0, "a frame keypoint may match map keypoints this close to its predicted place, "
                                    "registration px (at least)")
    gate_frame_fraction: float = knob(0.08, "... or this share of the frame's map footprint, when larger")
    gate_sigmas: float = knob(3.0, "... or this many predicted position sigmas, when larger")
    gate_max_frame_fraction: float = knob(0.3, "a coarse placement less certain than this share of the footprint "
                                               "is not tight enough for guided matching")
    max_pairs: int = knob(300_000, "candidate pairs compared at most (beyond: the gate is too wide to guide)")
    window_margin: float = knob(0.25, "map keypoints are taken from the footprint grown by this share")
    ratio: float = knob(0.85, "Lowe's ratio test among the gated candidates")
    ransac_px: float = knob(3.0, "robust fit threshold, registration px (at least)")
    ransac_frame_px: float = knob(2.0, "... or this many frame px, when larger")
    polish_px: float = knob(1.0, "the least-squares polish keeps matches this close to the fit, registration px")
    polish_frame_px: float = knob(0.8, "... or this many frame px, when larger")
    polish_sigmas: float = knob(0.0, "... or this many sigmas of the robust fit's inlier residuals, when larger "
                                     "(never beyond the robust threshold; 0: off)")
    unique_matches: bool = knob(False, "keep one frame keypoint per map keypoint (the closest descriptor)")
    ransac_iterations: int = knob(2000, "robust fit iterations")
    ransac_confidence: float = knob(0.999, "robust fit confidence")
    min_inliers: int = knob(12, "fewer inliers: no metric fit")
    min_inlier_ratio: float = knob(0.3, "inliers over gated matches below this: no metric fit")
    min_spread: float = knob(0.05, "inliers must cover this share of the frame (convex hull area)")
    max_residual_px: float = knob(2.0, "inlier RMS residual above this (registration px, at least): no metric fit")
    max_residual_frame_px: float = knob(1.2, "... or above this many frame px, when larger")
    homography_min_inliers: int = knob(30, "a homography needs this many inliers (else a similarity)")
    homography_gain: float = knob(1.3, "... and this many times the similarity's inliers (a homography fits noise "
                                       "too: it must explain clearly more)")
    max_scale_change: float = knob(1.3, "fit scale may differ from the coarse placement's by this factor at most")
    max_heading_change_deg: float = knob(25.0, "fit heading may differ from the coarse placement's by this much")
    uncertainty_floor_px: float = knob(0.35, "the 95 % radius is at least this many frame pixels")
    covariance_inflation: float = knob(8.4, "the fit's least-squares sigma times this is its real error (the "
                                            "residuals are correlated): scripts/calibrate_metric.py, same-date NAIP")
    pose_min_spread: float = knob(0.25, "a fit spread over less of the frame corrects the position more than the "
                                        "heading and scale the track remembers")
    pose_min_ratio: float = knob(0.4, "... nor one whose inliers are a smaller share of the gated matches")
    weak_max_turn_deg: float = knob(5.0, "... unless its heading is within this much of the hypothesis's")
    weak_max_zoom: float = knob(1.06, "... and its scale within this factor")
    trusted_inliers: int = knob(15, "a fit with this many inliers re-anchors a filter whose gate refuses it")
    lost_retry_every: int = knob(4, "after failed fits, try only every n-th tracked frame")
    failures_before_backoff: int = knob(3, "consecutive failed fits before that back-off")
    unproven_after: int = knob(12, "a stream whose keypoints have not fitted once in this many tries (cross-date "
                                   "imagery, where only the dense registration holds)...")
    unproven_retry_every: int = knob(16, "... tries them only every n-th tracked frame at first ...")
    unproven_retry_max_every: int = knob(128, "... the interval doubling with each failed try, up to this many frames")


@dataclass(frozen=True)
class AttitudeConfig:
    """The camera's tilt: rectification, estimation from the metric fit, and its share of the uncertainty."""

    rectify: bool = knob(True, "undo a known or estimated tilt before matching (off: frames are taken as nadir)")
    estimate: bool = knob(True, "estimate the tilt from the metric fit (the camera pose)")
    fuse_telemetry: bool = knob(True, "... also when the station sends its attitude: both are weighted by their "
                                      "variances")
    telemetry_sigma_deg: float = knob(0.7, "1-sigma error of a station's roll and pitch (a gimbal's IMU)")
    assumed_sigma_deg: float = knob(2.0, "1-sigma tilt of a frame whose attitude is neither sent nor estimated (a "
                                          "stabilised camera; raise it for one fixed to the airframe)")
    estimate_min_inliers: int = knob(25, "fewer fit inliers: the tilt is not estimated from the frame")
    estimate_min_spread: float = knob(0.3, "... nor from inliers covering less of the frame than this")
    estimate_max_sigma_deg: float = knob(1.5, "an estimated tilt less certain than this (1-sigma) is not used")
    estimate_max_rms_px: float = knob(1.5, "... nor one whose reprojection RMS exceeds this (frame px)")
    pose_covariance_inflation: float = knob(3.0, "the pose's least-squares sigmas times this are its real errors")
    tilt_tau_s: float = knob(4.0, "a stream's estimated tilt relaxes towards level (and its sigma towards the assumed "
                                  "one) with this time constant, seconds")
    max_tilt_deg: float = knob(45.0, "an estimated tilt beyond this is refused as implausible")
    lens_prior_sigma: float = knob(0.05, "1-sigma of the lens's radial distortion k1 before a stream has measured it")
    lens_max_abs: float = knob(0.3, "an estimated |k1| beyond this is refused as implausible")
    lens_min_sigma: float = knob(0.002, "a stream's k1 estimate never gets surer than this (a zoom may change it)")
    refine_iterations: int = knob(8, "Gauss-Newton iterations of the pose (with the lens)")


@dataclass(frozen=True)
class KalmanConfig:
    """The constant-velocity filter of a track."""

    accel_sigma: float = knob(6.0, "unmodelled acceleration, m/s^2")
    gate_sigma: float = knob(4.0, "innovations beyond this many sigma are outliers")
    initial_velocity_sigma_mps: float = knob(15.0, "velocity sigma of a fresh track, m/s")
    seeded_velocity_sigma_mps: float = knob(5.0, "velocity sigma after seeding it from two fixes, m/s")


@dataclass(frozen=True)
class ContextConfig:
    """The cache of loaded regions."""

    cache_size: int = knob(4, "region contexts kept loaded")
    global_field_max_px: int = knob(8_000_000, "regions up to this size keep a whole-map orientation field "
                                               "(8 bytes per pixel: 64 MB at the default), px")
    raster_cache_mb: float = knob(32.0, "decoded blocks of a region's working raster kept per region, MB "
                                        "(the raster itself is read by window, never whole)")
    cell_arrays_max_mb: float = knob(64.0, "regions whose cell arrays (centre, vector, norms: 536 bytes a cell) fit "
                                           "in this keep them in memory; larger ones vote over their nearest "
                                           "cells from the store, MB")
    load_attempts: int = knob(3, "loads retried when a publish swaps a region's files meanwhile")


@dataclass(frozen=True)
class EngineConfig:
    """The whole engine: one-shot search, streaming, and the parts both use."""

    oneshot: OneShotConfig = section(OneShotConfig, "one-shot search (and a stream's relocalization)")
    fix: FixConfig = section(FixConfig, "confidence and uncertainty of fixes")
    stream: StreamConfig = section(StreamConfig, "streaming sessions")
    lock: LockConfig = section(LockConfig, "locking a track on one of several hypotheses")
    window: WindowConfig = section(WindowConfig, "the sliding-window vote")
    register: RegisterConfig = section(RegisterConfig, "dense registration")
    correlate: CorrelateConfig = section(CorrelateConfig, "orientation field and peaks")
    frame: FrameConfig = section(FrameConfig, "frame hypotheses")
    odometry: OdometryConfig = section(OdometryConfig, "visual odometry")
    keypoints: KeypointConfig = section(KeypointConfig, "keypoint pose guesses")
    features: FeatureConfig = section(FeatureConfig, "local features of maps and frames")
    metric: MetricConfig = section(MetricConfig, "metric (keypoint) registration")
    attitude: AttitudeConfig = section(AttitudeConfig, "camera tilt")
    tracker: KalmanConfig = section(KalmanConfig, "the track's Kalman filter")
    context: ContextConfig = section(ContextConfig, "loaded regions")


DEFAULT = EngineConfig()


def _stream(**switches: Any) -> EngineConfig:
    return replace(DEFAULT, stream=replace(DEFAULT.stream, **switches))


PRESETS: dict[str, EngineConfig] = {
    "ours": DEFAULT,
    "ours -sparse": _stream(sparse=False),
    "ours -window": _stream(sliding_window=False),
    "ours -refine": _stream(refine=False),
    "ours -filter": _stream(use_filter=False),
    "ours -metric": replace(DEFAULT, metric=replace(DEFAULT.metric, enabled=False)),  # dense registration only
    "ours -attitude": replace(DEFAULT, attitude=replace(DEFAULT.attitude, rectify=False, estimate=False)),  # as nadir
    "ours -lock": replace(DEFAULT, lock=replace(DEFAULT.lock, enabled=False)),  # a lone confident fix may lock
}


def config_rows(config: EngineConfig) -> list[tuple[str, str, str, str]]:
    """(dotted path, type, value repr, description) of every leaf field of `config`, in declaration order."""
    rows: list[tuple[str, str, str, str]] = []

    def walk(obj: Any, prefix: str) -> None:
        for f in fields(obj):
            value = getattr(obj, f.name)
            if is_dataclass(value):
                walk(value, f"{prefix}{f.name}.")
            else:
                rows.append((f"{prefix}{f.name}", str(f.type), repr(value), str(f.metadata.get("doc", ""))))

    walk(config, "")
    return rows


def config_markdown(config: EngineConfig) -> str:
    """`config_rows` as a Markdown table (field, type, default, description)."""
    lines = ["| field | type | default | description |", "| --- | --- | --- | --- |"]
    for path, kind, value, doc in config_rows(config):
        cells = [f"`{path}`", f"`{kind}`", f"`{value}`", doc]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"
