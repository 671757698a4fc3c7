"""Flights on disk: the format `vnps simulate` writes and `vnps eval` / the streaming client replay.

A flight is a directory::

    DIR/flight.json
    DIR/frames/000000.jpg, 000001.jpg, ...

``flight.json`` (format ``vnps-flight/1``)::

    {
      "format": "vnps-flight/1",
      "name": "R1",                       # free text
      "source": "simulated" | "recorded",
      "crs": "EPSG:26914",                # CRS of every truth x/y (any string rasterio.crs.CRS accepts)
      "map": "path/or/name of the map",   # informative
      "frames_from": "...",               # simulated: raster the frames were rendered from
      "camera": {"width_px": 256, "height_px": 192, "hfov_deg": 60.0, "fps": 1.0, ...},
      "route": {...},                     # informative: length, scaling applied, seed
      "frames": [
        {"seq": 0, "t": 0.0, "file": "frames/000000.jpg",
         "truth": {"x": ..., "y": ..., "lat": ..., "lon": ..., "altitude_m": ..., "heading_deg": ...,
                   "roll_deg": 3.1, "pitch_deg": -1.2,          # optional
                   "image_center": {"x": ..., "y": ...}},      # optional
         "telemetry": {"altitude_m": 101.2 | null, "heading_deg": 33.0 | null, "hfov_deg": 60.0 | null,
                       "roll_deg": 3.4 | null, "pitch_deg": -0.9 | null}}   # roll/pitch optional
      ]
    }

Conventions: ``t`` in seconds from the first frame; ``truth.x/y`` the camera's nadir (the ground point
vertically below the camera) in ``crs`` metres, ``lat/lon`` WGS84 (written for convenience; x/y win when
both are given); ``heading_deg`` is the bearing, clockwise from true north, that the TOP of the image
faces (``vnps simulate`` renders in the map's grid and adds the grid convergence); ``altitude_m`` is
height above ground; ``roll_deg`` / ``pitch_deg`` the camera's attitude away from nadir with the
conventions of app/geo/attitude.py (roll right side down positive, pitch nose up positive);
``truth.image_center`` the ground point under the image's principal point, ``{x, y}`` in ``crs`` (or
``{lat, lon}``), which a tilted camera puts away from the nadir.
Older files have none of the attitude fields: their truth is the image centre (their frames were
rendered with the image centre on the truth point), so a reader takes ``image_center`` = ``x/y`` when it
is absent (``Flight.image_center_xy``).
A recorded flight (real drone) puts its GNSS/RTK position in ``truth`` and what the autopilot would send
(barometric height, compass heading, the gimbal's roll and pitch) in ``telemetry``; any truth field but
x/y (or lat/lon) may be null or absent.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rasterio.crs import CRS
from rasterio.warp import transform as warp_transform

FORMAT = "vnps-flight/1"


@dataclass
class FlightFrame:
    """One frame of a flight: its JPEG file, ground truth and the telemetry sent with it."""

    seq: int
    t: float
    file: str
    truth: dict[str, Any]  # numbers (or null), and the optional {"x", "y"} of "image_center"
    telemetry: dict[str, float | None]

    @property
    def image_center(self) -> tuple[float, float] | None:
        """The truth's image centre (x, y in the flight CRS): its `image_center` when given, else x/y."""
        c = self.truth.get("image_center")
        if isinstance(c, dict) and c.get("x") is not None and c.get("y") is not None:
            return float(c["x"]), float(c["y"])
        if self.truth.get("x") is None or self.truth.get("y") is None:
            return None
        return float(self.truth["x"]), float(self.truth["y"])


@dataclass
class Flight:
    """A flight directory's contents (frames are read lazily)."""

    root: Path
    name: str
    crs: str
    camera: dict[str, Any]
    frames: list[FlightFrame]
    meta: dict[str, Any] = field(default_factory=dict)

    def jpeg(self, frame: FlightFrame) -> bytes:
        return (self.root / frame.file).read_bytes()

    def truth_xy(self) -> np.ndarray:
        """N x 2 truth positions in `crs`."""
        return np.array([[f.truth["x"], f.truth["y"]] for f in self.frames], float)

    def image_center_xy(self) -> np.ndarray:
        """N x 2 truth image centres in `crs` (the truth x/y where a frame has none: older files)."""
        return np.array([f.image_center or (np.nan, np.nan) for f in self.frames], float).reshape(-1, 2)

    def __iter__(self) -> Iterator[FlightFrame]:
        return iter(self.frames)


def to_lonlat(crs: str, xs: list[float], ys: list[float]) -> tuple[list[float], list[float]]:
    """Projected x/y in `crs` -> WGS84 lon/lat."""
    lon, lat = warp_transform(CRS.from_user_input(crs), CRS.from_epsg(4326), xs, ys)
    return list(lon), list(lat)


def from_lonlat(crs: str, lons: list[float], lats: list[float]) -> tuple[list[float], list[float]]:
    """WGS84 lon/lat -> projected x/y in `crs`."""
    x, y = warp_transform(CRS.from_epsg(4326), CRS.from_user_input(crs), lons, lats)
    return list(x), list(y)


class FlightWriter:
    """Writes a flight directory frame by frame; `close()` writes flight.json."""

    def __init__(self, root: Path, name: str, crs: str, camera: dict[str, Any], **meta: Any) -> None:
        self.root = root
        (root / "frames").mkdir(parents=True, exist_ok=True)
        self.name, self.crs, self.camera, self.meta = name, crs, camera, meta
        self.frames: list[FlightFrame] = []

    def add(self, jpeg: bytes, t: float, truth: dict[str, Any], telemetry: dict[str, float | None]) -> None:
        seq = len(self.frames)
        rel = f"frames/{seq:06d}.jpg"
        (self.root / rel).write_bytes(jpeg)
        self.frames.append(FlightFrame(seq, float(t), rel, dict(truth), dict(telemetry)))

    def close(self) -> Flight:
        xs = [f.truth["x"] for f in self.frames]
        ys = [f.truth["y"] for f in self.frames]
        if self.frames and all(v is not None for v in xs + ys):
            lons, lats = to_lonlat(self.crs, xs, ys)
            for f, lon, lat in zip(self.frames, lons, lats, strict=True):
                f.truth.setdefault("lat", lat)
                f.truth.setdefault("lon", lon)
        doc = {"format": FORMAT, "name": self.name, "crs": self.crs, "camera": self.camera, **self.meta,
               "frames": [f.__dict__ for f in self.frames]}
        (self.root / "flight.json").write_text(json.dumps(doc, indent=1))
        return read_flight(self.root)


def read_flight(root: Path) -> Flight:
    """Read `root/flight.json`; fills truth x/y (and image_center x/y) from lat/lon where only those are given."""
    doc = json.loads((root / "flight.json").read_text())
    if doc.get("format") != FORMAT:
        raise ValueError(f"{root}/flight.json is not a {FORMAT} file")
    frames = [FlightFrame(int(f["seq"]), float(f["t"]), f["file"], dict(f["truth"]), dict(f.get("telemetry") or {}))
              for f in doc["frames"]]
    missing = [f for f in frames if f.truth.get("x") is None and f.truth.get("lat") is not None]
    if missing:
        xs, ys = from_lonlat(doc["crs"], [f.truth["lon"] for f in missing], [f.truth["lat"] for f in missing])
        for f, x, y in zip(missing, xs, ys, strict=True):
            f.truth["x"], f.truth["y"] = x, y
    centres = [c for c in (f.truth.get("image_center") for f in frames)
               if isinstance(c, dict) and c.get("x") is None and c.get("lat") is not None]
    if centres:
        xs, ys = from_lonlat(doc["crs"], [c["lon"] for c in centres], [c["lat"] for c in centres])
        for c, x, y in zip(centres, xs, ys, strict=True):
            c["x"], c["y"] = x, y
    meta = {k: v for k, v in doc.items() if k not in ("format", "name", "crs", "camera", "frames")}
    return Flight(root, doc["name"], doc["crs"], doc.get("camera", {}), frames, meta)
