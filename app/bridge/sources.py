"""Where frames come from: a recorded flight (`vnps-flight/1`), a directory of images, a video file, or a live
video stream or device (OpenCV `VideoCapture`: RTSP, HTTP, V4L2).

Each source yields `SourceFrame`s from a blocking iterator (the runner reads it in a thread) and says how
it is paced (`Pacing`): a flight by its frames' `t` (every frame; `--rate` replaces the pace), images at
`--rate`, a video file by its timestamps (at most `--rate` frames a second are kept), a live stream as
frames arrive (the newest, at most `--rate` a second).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from app.bridge.clock import now_usec
from app.bridge.metadata import image_telemetry
from app.errors import VNPSError
from app.sim.recording import read_flight

log = logging.getLogger("vnps.bridge")

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")
JPEG_QUALITY = 90
LIVE_PREFIXES = ("rtsp://", "rtsps://", "rtmp://", "http://", "https://", "udp://", "tcp://", "/dev/video")
LIVE_STALL_S = 10.0  # a live source without a new frame this long has stopped


class BadSource(VNPSError):
    """The SOURCE argument names nothing the bridge can read (exit status 2)."""


class SourceFailed(Exception):
    """A source that looked right cannot be read (exit status 1)."""


class Pacing(Enum):
    FLIGHT = "flight"  # by each frame's t; --rate: uniformly at that rate
    IMAGES = "images"  # at --rate
    VIDEO = "video"  # by the video's timestamps, keeping at most --rate frames a second
    LIVE = "live"  # as frames arrive, the newest at most --rate a second


@dataclass
class SourceFrame:
    """One frame: its index, time on the source's clock, encoded image and what the source knows of it."""

    seq: int
    t: float
    image: bytes
    telemetry: dict[str, float] = field(default_factory=dict)  # altitude_m, heading_deg, hfov_deg
    captured_usec: int | None = None  # a live frame's capture time (this computer's clock)


class FrameSource(Protocol):
    name: str
    pacing: Pacing
    hfov_deg: float | None

    def frames(self) -> Iterator[SourceFrame]: ...

    def close(self) -> None: ...


def _jpeg(bgr: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise SourceFailed("JPEG encoding of a video frame failed")
    return bytes(buf.tobytes())


class FlightSource:
    """A `vnps-flight/1` directory: its frames, their `t` and their telemetry."""

    pacing = Pacing.FLIGHT

    def __init__(self, root: Path) -> None:
        try:
            self.flight = read_flight(root)
        except (ValueError, KeyError, TypeError, json.JSONDecodeError) as exc:
            raise BadSource(f"{root}/flight.json is not a readable vnps-flight/1 file: {exc}") from exc
        if not self.flight.frames:
            raise BadSource(f"the flight {root} has no frames")
        self.name = f"flight {self.flight.name} ({len(self.flight.frames)} frames)"
        hfov = self.flight.camera.get("hfov_deg")
        self.hfov_deg = float(hfov) if isinstance(hfov, int | float) else None

    def frames(self) -> Iterator[SourceFrame]:
        for f in self.flight:
            tel = {k: float(v) for k, v in f.telemetry.items()
                   if k in ("altitude_m", "heading_deg", "hfov_deg", "roll_deg", "pitch_deg")
                   and isinstance(v, int | float)}
            try:
                image = self.flight.jpeg(f)
            except OSError as exc:
                raise SourceFailed(f"cannot read {f.file} of the flight: {exc}") from exc
            yield SourceFrame(f.seq, f.t, image, tel)

    def close(self) -> None:
        pass


class ImageDirSource:
    """The images of a directory in name order, with the heights and headings of their XMP metadata."""

    pacing = Pacing.IMAGES
    hfov_deg: float | None = None

    def __init__(self, root: Path) -> None:
        self.files = sorted(p for p in root.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise BadSource(f"{root} holds no images ({', '.join(IMAGE_SUFFIXES)}) and no flight.json")
        self.name = f"{len(self.files)} images in {root}"

    def frames(self) -> Iterator[SourceFrame]:
        for seq, path in enumerate(self.files):
            try:
                data = path.read_bytes()
            except OSError as exc:
                raise SourceFailed(f"cannot read {path}: {exc}") from exc
            yield SourceFrame(seq, float(seq), data, image_telemetry(data))

    def close(self) -> None:
        pass


class VideoFileSource:
    """A video file through OpenCV: frames with their timestamps, at most one every `interval_s` of video
    (the others are skipped without being decoded)."""

    pacing = Pacing.VIDEO
    hfov_deg: float | None = None

    def __init__(self, path: Path, interval_s: float | None = None) -> None:
        self.capture = cv2.VideoCapture(str(path))
        if not self.capture.isOpened():
            raise SourceFailed(f"OpenCV cannot open the video {path}")
        fps = self.capture.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if np.isfinite(fps) and 0 < fps < 1000 else 25.0
        self.interval_s = interval_s or 0.0
        self.name = f"video {path.name} ({self.fps:g} fps)"

    def frames(self) -> Iterator[SourceFrame]:
        index, next_t = 0, 0.0
        while self.capture.grab():
            t = index / self.fps
            index += 1
            if t + 1e-9 < next_t:
                continue
            ok, bgr = self.capture.retrieve()
            if not ok or bgr is None:
                return
            next_t = t + self.interval_s
            yield SourceFrame(index - 1, t, _jpeg(bgr))

    def close(self) -> None:
        self.capture.release()


class LiveSource:
    """A video stream or device: a thread keeps reading so the newest frame is always the one sent."""

    pacing = Pacing.LIVE
    hfov_deg: float | None = None

    def __init__(self, spec: str) -> None:
        self.spec = spec
        self.capture = cv2.VideoCapture(int(spec) if spec.isdigit() else spec)  # "0": the first camera
        if not self.capture.isOpened():
            raise SourceFailed(f"OpenCV cannot open the video stream {spec}")
        self.name = f"stream {spec}"
        self._latest: tuple[int, np.ndarray, int] | None = None  # (count, BGR, capture time)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._ended = False
        self._thread = threading.Thread(target=self._read, daemon=True, name="bridge-video")
        self._thread.start()

    def _read(self) -> None:
        count = 0
        while not self._stop.is_set():
            ok, bgr = self.capture.read()
            if not ok or bgr is None:
                break
            count += 1
            with self._cond:
                self._latest = (count, bgr, now_usec())
                self._cond.notify_all()
        with self._cond:
            self._ended = True
            self._cond.notify_all()

    def frames(self) -> Iterator[SourceFrame]:
        seen, t0 = 0, time.monotonic()
        while True:
            with self._cond:
                deadline = time.monotonic() + LIVE_STALL_S
                while (self._latest is None or self._latest[0] == seen) and not self._ended:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise SourceFailed(f"the video stream {self.spec} sent no frame for {LIVE_STALL_S:g} s")
                    self._cond.wait(left)
                if self._latest is None or self._latest[0] == seen:
                    raise SourceFailed(f"the video stream {self.spec} ended")
                count, bgr, captured = self._latest
            seen = count
            yield SourceFrame(count - 1, time.monotonic() - t0, _jpeg(bgr), captured_usec=captured)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.capture.release()


def open_source(spec: str, video_interval_s: float | None = None) -> FrameSource:
    """The source a SOURCE argument names (BadSource when it names none; SourceFailed when it cannot be read).

    `video_interval_s`: a video file keeps at most one frame per this much video time."""
    path = Path(spec)
    if (spec.startswith(LIVE_PREFIXES) or spec.isdigit()) and not path.is_file():
        return LiveSource(spec)
    if path.is_dir():
        return FlightSource(path) if (path / "flight.json").is_file() else ImageDirSource(path)
    if path.is_file():
        return VideoFileSource(path, video_interval_s)
    raise BadSource(f"SOURCE {spec!r} is neither a flight or image directory, a video file, nor a stream URL "
                    "or device")
