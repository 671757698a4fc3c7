"""Frame-to-frame visual odometry, dead reckoning from a known start (map-less: it drifts)."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
from affine import Affine

from app.baselines.common import frame_scale, gray

DEFAULTS = {"features": 1500, "min_inliers": 10}


class VisualOdometry:
    """ORB matches between consecutive frames -> similarity -> camera displacement in metres."""

    def __init__(self, map_rgb: np.ndarray, transform: Affine, conf: dict[str, Any] | None = None) -> None:
        self.conf = {**DEFAULTS, **(conf or {})}
        self.gsd = abs(transform.a)  # only for the altitude-free scale fallback
        self.orb = cv2.ORB.create(nfeatures=int(self.conf["features"]))
        self.bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
        self.pos: np.ndarray | None = None
        self.heading = 0.0
        self.prev: tuple[Any, Any, float] | None = None
        self.model_bytes = 0

    def start(self, x: float | None, y: float | None, heading_deg: float | None) -> None:
        """The known start (odometry needs it)."""
        self.pos = np.array([x, y], float) if x is not None and y is not None else None
        self.heading = float(heading_deg or 0.0)

    def step(self, rgb: np.ndarray, telemetry: dict[str, Any], t: float) -> tuple[float, float] | None:
        if self.pos is None:
            return None
        g = gray(rgb)
        kp, desc = self.orb.detectAndCompute(g, None)
        frame_gsd = frame_scale(rgb, telemetry, 1.0, self.conf)  # metres per frame pixel
        prev, self.prev = self.prev, (kp, desc, frame_gsd)
        tel_heading = telemetry.get("heading_deg")
        if prev is None or desc is None or prev[1] is None:
            if tel_heading is not None:
                self.heading = float(tel_heading)
            return float(self.pos[0]), float(self.pos[1])
        matches = self.bf.match(desc, prev[1])
        if len(matches) >= self.conf["min_inliers"]:
            src = np.array([kp[m.queryIdx].pt for m in matches], np.float32)
            dst = np.array([prev[0][m.trainIdx].pt for m in matches], np.float32)
            m, inl = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=3.0)
            if m is not None and inl is not None and int(inl.sum()) >= self.conf["min_inliers"]:
                c = np.array([g.shape[1] / 2.0, g.shape[0] / 2.0, 1.0])
                du, dv = (m @ c) - c[:2]  # where this frame's centre lies in the previous frame
                h = math.radians(self.heading)
                right, up = np.array([math.cos(h), -math.sin(h)]), np.array([math.sin(h), math.cos(h)])
                self.pos = self.pos + prev[2] * (du * right - dv * up)
                self.heading = (self.heading + math.degrees(math.atan2(m[1, 0], m[0, 0]))) % 360
        if tel_heading is not None:
            self.heading = float(tel_heading)
        return float(self.pos[0]), float(self.pos[1])
