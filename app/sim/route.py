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
