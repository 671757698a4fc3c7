"""`vnps simulate`: fly a paper route over a map and write the flight to disk (see recording.py)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import rasterio
from rasterio.crs import CRS
from tqdm import tqdm

from app.geo.attitude import tilt_deg
from app.geo.camera import footprint_m
from app.geo.grid import FastWgs84
from app.sim.attitude import GIMBAL
from app.sim.flight import Camera, Occluders, TelemetryNoise, load_rgb, render_flight
from app.sim.recording import Flight, FlightWriter
from app.sim.route import paper_route, route_length_m


@dataclass(frozen=True)
class SimConfig:
    """What to fly: the route, its pace, the camera, the noise and the occluders."""

    route: str = "R1"
    speed_mps: float = 10.0
    camera: Camera = field(default_factory=lambda: Camera(attitude=GIMBAL))  # the pinhole camera, ~1.5 deg tilt
    noise: TelemetryNoise = field(default_factory=TelemetryNoise)
    occluders: Occluders | None = field(default_factory=Occluders)
    photometric: float = 0.4
    length_factor: float = 1.0  # shorten (quick mode) or lengthen the paper route
    seed: int = 0
    box: tuple[float, float, float, float] | None = None  # (xmin, ymin, xmax, ymax) in the map CRS
    altitude_m: tuple[float, float] | None = None  # the range to scale instead of the paper's 60-120 m
    name: str | None = None  # the flight's name (default: the route's)


def flight_box(map_path: Path, frames_path: Path, max_alt_m: float, hfov_deg: float) -> tuple[float, float, float, float]:
    """The area both rasters cover, shrunk so the widest footprint stays inside."""
    with rasterio.open(map_path) as a, rasterio.open(frames_path) as b:
        if a.crs != b.crs:
            raise ValueError(f"map CRS {a.crs} differs from frames CRS {b.crs}; reproject one of them first")
        left, bt = max(a.bounds.left, b.bounds.left), max(a.bounds.bottom, b.bounds.bottom)
        r, t = min(a.bounds.right, b.bounds.right), min(a.bounds.top, b.bounds.top)
    margin = 0.6 * footprint_m(max_alt_m, hfov_deg)
    if r - left <= 2 * margin or t - bt <= 2 * margin:
        margin = 0.25 * min(r - left, t - bt)
    return left + margin, bt + margin, r - margin, t - margin


def simulate(map_path: Path, frames_path: Path, out: Path, config: SimConfig, progress: bool = True) -> Flight:
    """Render `config.route` from `frames_path` (another date when there is one) and write `out`."""
    with rasterio.open(map_path) as ds:
        gsd = abs(ds.transform.a)
        crs = ds.crs.to_string()
    cam = config.camera
    box = config.box
    if box is None:
        _, scaling_probe = paper_route(config.route, (0, 1e4), (0, 1e4), gsd, hfov_deg=cam.hfov_deg,
                                       length_factor=0.01, altitude_m=config.altitude_m)
        box = flight_box(map_path, frames_path, scaling_probe.altitude_m[1], cam.hfov_deg)
    poses, scaling = paper_route(config.route, (box[0], box[2]), (box[1], box[3]), gsd, config.speed_mps,
                                 cam.fps, cam.hfov_deg, config.length_factor, config.altitude_m)
    image, transform = load_rgb(frames_path)
    writer = FlightWriter(
        out, config.name or config.route, crs, {**asdict(cam), "width_px": cam.size[0], "height_px": cam.size[1]},
        source="simulated", map=str(map_path), frames_from=str(frames_path),
        route={**asdict(scaling), "flown_m": round(route_length_m(poses), 1), "frames": len(poses),
               "speed_mps": config.speed_mps, "box": list(box), "seed": config.seed},
        telemetry_noise=asdict(config.noise),
    )
    frames = render_flight(image, transform, poses, cam, seed=config.seed, photometric=config.photometric,
                           noise=config.noise, occluders=config.occluders)
    # frames are rendered in the map's grid; the flight file's headings are from true north (see recording.py)
    to_true = FastWgs84(CRS.from_user_input(crs), (box[0], box[2]), (box[1], box[3]))
    for f in tqdm(frames, total=len(poses), desc=f"simulate {config.route}", disable=not progress, unit="frame"):
        p = f.pose
        convergence = to_true.convergence_deg(p.x, p.y)
        told = None if f.heading_deg is None else (f.heading_deg + convergence) % 360.0
        truth: dict[str, object] = {"x": p.x, "y": p.y, "altitude_m": p.altitude_m,
                                    "heading_deg": (p.heading_deg + convergence) % 360.0}
        if f.attitude is not None and f.image_center is not None:  # else: the truth is the image centre
            truth |= {"roll_deg": round(f.attitude.roll_deg, 4), "pitch_deg": round(f.attitude.pitch_deg, 4),
                      "image_center": {"x": f.image_center[0], "y": f.image_center[1]}}
        telemetry = {"altitude_m": f.altitude_m, "heading_deg": told, "hfov_deg": cam.hfov_deg}
        if f.roll_deg is not None or f.pitch_deg is not None:
            telemetry |= {"roll_deg": _rounded(f.roll_deg), "pitch_deg": _rounded(f.pitch_deg)}
        writer.add(f.jpeg, p.t, truth, telemetry)
    return writer.close()


def _rounded(v: float | None) -> float | None:
    return None if v is None else round(v, 4)


def describe_scaling(flight: Flight) -> str:
    """One line on how the paper route was fitted to this map (and how tilted the camera was)."""
    r = flight.meta.get("route", {})
    if not r:
        return "recorded flight"
    lo, hi = r.get("altitude_m", (math.nan, math.nan))
    text = f"{r.get('name')}: {r.get('flown_m', 0):.0f} m flown, {r.get('frames')} frames, altitude {lo:.0f}-{hi:.0f} m"
    factor = r.get("altitude_factor", 1.0)
    if factor > 1.0:
        text += (f" ({lo / factor:.0f}-{hi / factor:.0f} m x {factor:.2f} so the footprint spans 80+ map px)")
    if r.get("folded"):
        text += ", folded (loops inside the map)"
    tilts = [tilt_deg(float(f.truth["roll_deg"] or 0.0), float(f.truth["pitch_deg"] or 0.0)) for f in flight.frames
             if f.truth.get("roll_deg") is not None or f.truth.get("pitch_deg") is not None]
    if tilts:
        text += f", camera tilt median {float(np.median(tilts)):.1f} deg, max {max(tilts):.1f} deg"
    return text
