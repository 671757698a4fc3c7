"""Smooth simulated flight routes: position, heading and altitude over time, from a seed."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RouteSpec:
    """A route inside a box (working-CRS metres), flown at `speed_mps`, sampled at `fps`."""

    x_range: tuple[float, float]
    y_range: tuple[float, float]
    length_m: float
    speed_mps: float = 12.0
    fps: float = 2.0
    altitude_m: tuple[float, float] = (60.0, 120.0)
    turn_deg: float = 90.0  # largest heading change between legs
    seed: int = 0


@dataclass(frozen=True)
class Pose:
    t: float
    x: float
    y: float
    altitude_m: float
    heading_deg: float  # direction of travel, clockwise from north


def make_route(spec: RouteSpec) -> list[Pose]:
    """Legs of random length and turn, smoothed by a moving average, kept inside the box."""
    rng = np.random.default_rng(spec.seed)
    (x0, x1), (y0, y1) = spec.x_range, spec.y_range
    step = spec.speed_mps / spec.fps
    n = max(2, int(spec.length_m / step))
    pos = np.array([rng.uniform(x0 + 0.3 * (x1 - x0), x1 - 0.3 * (x1 - x0)),
                    rng.uniform(y0 + 0.3 * (y1 - y0), y1 - 0.3 * (y1 - y0))])
    heading = rng.uniform(0, 360)
    target = heading
    leg_left = 0.0
    points = []
    for _ in range(n + 8):
        if leg_left <= 0:
            target = heading + rng.uniform(-spec.turn_deg, spec.turn_deg)
            leg_left = rng.uniform(0.1, 0.3) * spec.length_m
        heading += float(np.clip((target - heading), -15.0, 15.0))  # rate-limited turn
        nxt = pos + step * np.array([math.sin(math.radians(heading)), math.cos(math.radians(heading))])
        if not (x0 <= nxt[0] <= x1 and y0 <= nxt[1] <= y1):  # turn back towards the centre
            centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
            target = math.degrees(math.atan2(*(centre - pos)))
            heading += float(np.clip(((target - heading + 180) % 360) - 180, -30.0, 30.0))
            nxt = pos + step * np.array([math.sin(math.radians(heading)), math.cos(math.radians(heading))])
        pos = nxt
        leg_left -= step
        points.append(pos.copy())
    pts = np.array(points)
    kernel = np.ones(5) / 5
    smooth = np.stack([np.convolve(pts[:, i], kernel, mode="valid") for i in range(2)], 1)[:n]
    a_lo, a_hi = spec.altitude_m
    phase = rng.uniform(0, 2 * math.pi)
    poses = []
    for i, (x, y) in enumerate(smooth):
        j = min(i + 1, len(smooth) - 1)
        k = max(j - 1, 0)
        dx, dy = smooth[j] - smooth[k]
        hd = math.degrees(math.atan2(dx, dy)) % 360 if (dx or dy) else 0.0
        alt = a_lo + (a_hi - a_lo) * (0.5 + 0.5 * math.sin(phase + i * 2 * math.pi / max(n, 1)))
        poses.append(Pose(i / spec.fps, float(x), float(y), float(alt), float(hd)))
    return poses


# --- the paper's routes (Mamba-VNPS sec. 5.2), scaled to the map ---------------------------------

PAPER_ROUTES: dict[str, dict[str, float]] = {
    # length, largest turn between legs, seed: R1 short with large turns, R2 mixed, R3 long and sharp
    "R1": {"length_m": 800.0, "turn_deg": 120.0, "seed": 11},
    "R2": {"length_m": 1200.0, "turn_deg": 70.0, "seed": 22},
    "R3": {"length_m": 6800.0, "turn_deg": 150.0, "seed": 33},
}
PAPER_ALTITUDE_M = (60.0, 120.0)
MIN_FOOTPRINT_PX = 80.0  # map pixels the lowest frame must span for matching to have something to match


@dataclass(frozen=True)
class RouteScaling:
    """How a paper route was fitted to a map (reported next to the results)."""

    name: str
    length_m: float
    altitude_m: tuple[float, float]
    altitude_factor: float  # paper altitudes x this (1: unchanged)
    folded: bool  # the route is longer than the map's diagonal: it loops inside the box


def scale_paper_route(name: str, map_gsd_m: float, box_w_m: float, box_h_m: float,
                      hfov_deg: float = 60.0, length_factor: float = 1.0,
                      altitude_m: tuple[float, float] | None = None) -> RouteScaling:
    """Paper route `name` fitted to a map: altitudes raised so the footprint spans enough map pixels.

    `altitude_m` replaces the paper's 60-120 m before that (the factor is 1 when the map is fine enough).
    """
    from app.geo.camera import footprint_m

    base = PAPER_ROUTES[name]
    lo, hi = altitude_m or PAPER_ALTITUDE_M
    factor = max(1.0, MIN_FOOTPRINT_PX * map_gsd_m / footprint_m(lo, hfov_deg))
    length = base["length_m"] * length_factor
    return RouteScaling(name, length, (lo * factor, hi * factor), factor,
                        folded=length > 1.2 * math.hypot(box_w_m, box_h_m))


def paper_route(name: str, x_range: tuple[float, float], y_range: tuple[float, float], map_gsd_m: float,
                speed_mps: float = 10.0, fps: float = 1.0, hfov_deg: float = 60.0,
                length_factor: float = 1.0, altitude_m: tuple[float, float] | None = None,
                ) -> tuple[list[Pose], RouteScaling]:
    """Poses of paper route R1/R2/R3 inside the box, with the scaling that was applied (`altitude_m`:
    the altitude range to scale instead of the paper's 60-120 m)."""
    if name not in PAPER_ROUTES:
        raise ValueError(f"unknown route {name!r}; expected one of {sorted(PAPER_ROUTES)}")
    scaling = scale_paper_route(name, map_gsd_m, x_range[1] - x_range[0], y_range[1] - y_range[0], hfov_deg,
                                length_factor, altitude_m)
    base = PAPER_ROUTES[name]
    spec = RouteSpec(x_range, y_range, scaling.length_m, speed_mps=speed_mps, fps=fps,
                     altitude_m=scaling.altitude_m, turn_deg=base["turn_deg"], seed=int(base["seed"]))
    poses = make_route(spec)
    if name == "R3":  # altitude changes: a stepped profile between the bounds instead of one slow sine
        lo, hi = scaling.altitude_m
        levels = [lo, hi, 0.5 * (lo + hi), hi, lo]
        n = len(poses)
        out = []
        for i, p in enumerate(poses):
            f = i / max(n - 1, 1) * (len(levels) - 1)
            k = min(int(f), len(levels) - 2)
            w = min(1.0, (f - k) * 4.0)  # climb in the first quarter of each segment, then hold
            out.append(Pose(p.t, p.x, p.y, levels[k] + (levels[k + 1] - levels[k]) * w, p.heading_deg))
        poses = out
    return poses, scaling


def route_length_m(poses: list[Pose]) -> float:
    """Flown ground distance."""
    return float(sum(math.hypot(b.x - a.x, b.y - a.y) for a, b in zip(poses, poses[1:], strict=False)))


@dataclass(frozen=True)
class CircuitSpec:
    """A closed circle around `centre` (working-CRS metres), `length_m` round, flown at `speed_mps`, sampled at
    `fps`; the altitude swings once per lap between `altitude_m` from the angle `phase_rad`."""

    centre: tuple[float, float]
    length_m: float
    speed_mps: float = 30.0
    fps: float = 10.0
    altitude_m: tuple[float, float] = (60.0, 120.0)
    phase_rad: float = 0.0


def make_circuit(spec: CircuitSpec) -> list[Pose]:
    """One clockwise lap at constant speed and turn rate; the pose after the last is the first again, so a
    stream can fly it round and round without a jump in position, heading or speed."""
    n = max(3, round(spec.length_m * spec.fps / spec.speed_mps))
    radius = spec.length_m / (2 * math.pi)
    a_lo, a_hi = spec.altitude_m
    poses = []
    for i in range(n):
        angle = 2 * math.pi * i / n  # clockwise from north, seen from the centre
        x = spec.centre[0] + radius * math.sin(angle)
        y = spec.centre[1] + radius * math.cos(angle)
        alt = a_lo + (a_hi - a_lo) * (0.5 + 0.5 * math.sin(spec.phase_rad + angle))
        poses.append(Pose(i / spec.fps, x, y, alt, (math.degrees(angle) + 90.0) % 360.0))
    return poses
