"""Frames: decoding, and normalisation to the region's working GSD with north up."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from app.errors import BadImage, InvalidInput
from app.geo.attitude import Attitude, attitude_problem
from app.geo.camera import frame_gsd_m
from app.localize.cancel import checkpoint
from app.localize.config import DEFAULT, FrameConfig
from app.localize.imageinfo import check_budget, image_info

MAX_DECODE_PX = 25_000_000  # the server-wide defaults (VNPS_MAX_IMAGE_PIXELS, VNPS_REQUEST_MEMORY_MB)
MAX_DECODE_BYTES = 512 * 2**20

MAX_TILT_SIGMA_DEG = 30.0
MAX_TIME_USEC = 4_102_444_800_000_000  # 2100-01-01 UTC: a later capture time is a unit mistake


@dataclass(frozen=True)
class Telemetry:
    """What the ground station knows about a frame; every field is optional.

    altitude_m: camera height above ground; hfov_deg: horizontal field of view across the image
    width; heading_deg: bearing (clockwise from true north) that the top edge of the image faces;
    altitude_msl_m: altitude above mean sea level (passed through to the fix); time_usec: capture time,
    microseconds since the Unix epoch (UTC); roll_deg, pitch_deg: the camera's attitude away from nadir
    (conventions in app/geo/attitude.py; both absent: not known, estimated from the frame); tilt_sigma_deg:
    1-sigma of the camera's tilt: of the sent roll and pitch when they are sent, else of the unknown tilt
    (a stabilised camera about 1-2 degrees, one fixed to a multirotor 5-10); absent: the engine's defaults.
    """

    altitude_m: float | None = None
    heading_deg: float | None = None
    hfov_deg: float | None = None
    altitude_msl_m: float | None = None
    time_usec: int | None = None
    roll_deg: float | None = None
    pitch_deg: float | None = None
    tilt_sigma_deg: float | None = None

    @property
    def attitude(self) -> Attitude | None:
        """The camera attitude when the station sent one (a missing angle of the two counts as 0)."""
        if self.roll_deg is None and self.pitch_deg is None:
            return None
        return Attitude(float(self.roll_deg or 0.0), float(self.pitch_deg or 0.0))

    def validate(self, default_hfov_deg: float = 60.0) -> Telemetry:
        """Raise InvalidInput for out-of-range values (the attitude with this HFOV when the frame has none)."""
        if self.altitude_m is not None and not (0.5 <= self.altitude_m <= 20000):
            raise InvalidInput(f"altitude_m must be between 0.5 and 20000 m, got {self.altitude_m}")
        if self.hfov_deg is not None and not (1.0 <= self.hfov_deg <= 170.0):
            raise InvalidInput(f"hfov_deg must be between 1 and 170 degrees, got {self.hfov_deg}")
        if self.heading_deg is not None and not math.isfinite(self.heading_deg):
            raise InvalidInput("heading_deg must be a finite number")
        if self.altitude_msl_m is not None and not (-1000.0 <= self.altitude_msl_m <= 20000.0):
            raise InvalidInput(f"altitude_msl_m must be between -1000 and 20000 m, got {self.altitude_msl_m}")
        if self.time_usec is not None and not (0 <= self.time_usec <= MAX_TIME_USEC):
            raise InvalidInput(f"time_usec must be microseconds since 1970 (before 2100), got {self.time_usec}")
        if self.tilt_sigma_deg is not None and not (0.0 < self.tilt_sigma_deg <= MAX_TILT_SIGMA_DEG):
            raise InvalidInput(f"tilt_sigma_deg must be above 0 and at most {MAX_TILT_SIGMA_DEG:g} degrees, "
                               f"got {self.tilt_sigma_deg}")
        if self.attitude is not None:
            problem = attitude_problem(self.roll_deg, self.pitch_deg, self.hfov_deg or default_hfov_deg)
            if problem is not None:
                raise InvalidInput(problem)
        return self


@dataclass(frozen=True)
class Hypothesis:
    """A frame resampled to the map: north-up (if heading is right) at the working GSD."""

    image: np.ndarray  # square H x H x 3 uint8 RGB
    heading_deg: float
    scale: float  # working pixels per frame pixel
    heading_known: bool
    scale_known: bool


def decode_image(
    data: bytes, min_side_px: int = DEFAULT.frame.min_side_px, max_pixels: int | None = None,
    max_bytes: int | None = None, work_max_px: int = DEFAULT.frame.work_max_px,
) -> np.ndarray:
    """JPEG/PNG/TIFF bytes -> H x W x 3 uint8 RGB; raises BadImage when it does not decode or is too small.

    The header is read first: more than `max_pixels`, or more than `max_bytes` once decoded, is TooLarge
    before any pixel is decoded. A decoded image larger than `work_max_px` is shrunk to it (same aspect):
    no later stage works on more pixels than that.
    """
    if not data:
        raise BadImage("the image is empty")
    info = image_info(data)
    check_budget(info, max_pixels or MAX_DECODE_PX, max_bytes or MAX_DECODE_BYTES)
    buf = np.frombuffer(data, np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise BadImage("the image does not decode (JPEG, PNG or TIFF expected)")
    if img.dtype != np.uint8:
        img = cv2.normalize(img.astype(np.float32), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 2:  # gray + alpha
        img = cv2.cvtColor(np.ascontiguousarray(img[:, :, 0]), cv2.COLOR_GRAY2RGB)
    else:
        img = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2RGB)
    if min(img.shape[:2]) < min_side_px:
        raise BadImage(f"the image is {img.shape[1]} x {img.shape[0]} px; at least {min_side_px} px a side is needed")
    return shrink_to(img, work_max_px)


def shrink_to(img: np.ndarray, max_px: int) -> np.ndarray:
    """The image resized (area averaging, same aspect) to at most `max_px` pixels."""
    h, w = img.shape[:2]
    if h * w <= max_px:
        return img
    factor = math.sqrt(max_px / (h * w))
    size = (max(1, int(w * factor)), max(1, int(h * factor)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)


def antialiased(rgb: np.ndarray, scale: float, cfg: FrameConfig = DEFAULT.frame) -> np.ndarray:
    """The frame blurred against aliasing before it is shrunk by `scale` (as it is when not shrunk)."""
    if scale >= 1.0:
        return rgb
    sigma = cfg.antialias_sigma / scale
    return cv2.GaussianBlur(rgb, (0, 0), sigma) if sigma > cfg.antialias_min_sigma else rgb


def north_up(
    rgb: np.ndarray, heading_deg: float, scale: float, crop: int | None = None, cfg: FrameConfig = DEFAULT.frame,
    antialias: bool = True,
) -> np.ndarray:
    """Rotate by the heading (so north is up) and scale; returns the largest centred square inside.

    `crop` renders only the central `crop` x `crop` pixels of that square (cheaper, same centre); the square
    is never rendered larger than `cfg.max_side_px` (its centre then, too). `antialias=False`: `rgb` is
    already `antialiased` for this scale (the headings of one scale share the blur).
    """
    if not (math.isfinite(scale) and scale > 0 and math.isfinite(heading_deg)):
        raise InvalidInput(f"a frame hypothesis needs a positive scale and a finite heading, not {scale}, {heading_deg}")
    h, w = rgb.shape[:2]
    theta = math.radians(heading_deg)
    half = min(w, h) / 2.0 / (abs(math.cos(theta)) + abs(math.sin(theta)))
    side = max(cfg.min_side_px, int(2 * half * scale))
    crop = min(crop, cfg.max_side_px) if crop is not None else cfg.max_side_px
    if crop < side:
        side = crop if (side - crop) % 2 == 0 else crop + 1  # keep the same centre
    # rotate content clockwise by the heading about the frame centre, scale, centre in the output
    # pixel centres are integers: the frame's centre is ((w-1)/2, (h-1)/2), the output's (side-1)/2
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), -heading_deg, scale)
    m[0, 2] += (side - 1) / 2.0 - (w - 1) / 2.0
    m[1, 2] += (side - 1) / 2.0 - (h - 1) / 2.0
    if antialias:
        rgb = antialiased(rgb, scale, cfg)
    return cv2.warpAffine(rgb, m, (side, side), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def scale_limits(
    shape: tuple[int, ...], hfov_deg: float, gsd_m: float, altitude_range_m: tuple[float, float],
    cfg: FrameConfig = DEFAULT.frame,
) -> tuple[float, float]:
    """The scales (working px per frame px) a proposed hypothesis may take: the region's altitude range
    widened by `cfg.scale_margin`, within what the pixel budget allows (`cfg.min_side_px`..`cfg.max_side_px`)."""
    h, w = shape[:2]
    per_metre = frame_gsd_m(1.0, hfov_deg, w) / gsd_m
    lo_alt, hi_alt = altitude_range_m
    lo = max(lo_alt * cfg.scale_margin[0] * per_metre, cfg.min_side_px / 2 / min(h, w))
    hi = min(hi_alt * cfg.scale_margin[1] * per_metre, cfg.max_side_px / min(h, w))
    return min(lo, hi), hi


def clamp_scale(scale: float, limits: tuple[float, float]) -> float | None:
    """`scale` inside `limits`; None for a scale that is no scale at all (zero, negative, not finite)."""
    if not (math.isfinite(scale) and scale > 0):
        return None
    return float(min(max(scale, limits[0]), limits[1]))


def hypotheses(
    rgb: np.ndarray,
    telemetry: Telemetry,
    gsd_m: float,
    default_hfov_deg: float,
    altitude_range_m: tuple[float, float],
    headings: tuple[float, ...] | None = None,
    scales: tuple[float, ...] | None = None,
    cfg: FrameConfig = DEFAULT.frame,
    keep_px: int = 256,
) -> list[Hypothesis]:
    """The frame as it would look on the map, for each heading/scale the telemetry leaves open.

    Without a heading, `headings` (default `cfg.headings_deg`) are tried; without an altitude, `scales`
    (working px per frame px) when given, else `cfg.scale_steps` scales spanning the region's altitude range;
    proposed scales are clamped to `scale_limits`. Telemetry whose normalised frame would exceed
    `cfg.max_side_px` is refused (InvalidInput). When all hypotheses together would exceed
    `cfg.hypotheses_max_px`, each is rendered as a central crop (never smaller than `keep_px`).
    """
    hfov = telemetry.hfov_deg or default_hfov_deg
    short, width = min(rgb.shape[:2]), rgb.shape[1]
    limits = scale_limits(rgb.shape, hfov, gsd_m, altitude_range_m, cfg)
    if telemetry.altitude_m is not None:
        scale = frame_gsd_m(telemetry.altitude_m, hfov, width) / gsd_m
        if short * scale > cfg.max_side_px:
            raise InvalidInput(
                f"altitude_m {telemetry.altitude_m:g} with hfov_deg {hfov:g} makes this frame {short * scale:.0f} map "
                f"pixels across, over the limit of {cfg.max_side_px}: check the telemetry")
        scales_list = [scale]
    else:
        if scales is None:
            lo, hi = altitude_range_m
            alts = np.geomspace(lo, hi, cfg.scale_steps) if hi > lo else np.array([lo])
            scales = tuple(frame_gsd_m(float(a), hfov, width) / gsd_m for a in alts)
        scales_list = [c for c in (clamp_scale(s, limits) for s in scales) if c is not None]
    if headings is None:
        headings = cfg.headings_deg
    heads = [telemetry.heading_deg % 360.0] if telemetry.heading_deg is not None else [float(h) for h in headings]
    total = sum((short * s) ** 2 for s in scales_list) * len(heads)
    crop = None
    if total > cfg.hypotheses_max_px:
        crop = max(keep_px, int(math.sqrt(cfg.hypotheses_max_px / (len(scales_list) * len(heads)))))
    out = []
    for s in scales_list:
        if short * s < cfg.min_side_px / 2:
            raise InvalidInput(f"at this altitude the frame covers only {short * s:.1f} map pixels; too small to match")
        blurred = antialiased(rgb, s, cfg)  # once per scale: every heading shares it
        for hd in heads:
            checkpoint()
            out.append(Hypothesis(north_up(blurred, hd, s, crop=crop, cfg=cfg, antialias=False), hd, s,
                                  telemetry.heading_deg is not None, telemetry.altitude_m is not None))
    return out
