"""SIFT + RANSAC registration of each frame against the whole map (no tracking, no telemetry needed)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from affine import Affine

from app.baselines.common import frame_scale, gray, px_to_xy

DEFAULTS = {"map_features": 20000, "ratio": 0.8, "min_inliers": 8, "ransac_px": 4.0, "min_frame_px": 160}


class SiftRegistration:
    """SIFT keypoints of the map once; per frame: ratio-test matches, RANSAC similarity, centre -> map."""

    def __init__(self, map_rgb: np.ndarray, transform: Affine, conf: dict[str, Any] | None = None) -> None:
        self.conf = {**DEFAULTS, **(conf or {})}
        self.transform = transform
        self.gsd = abs(transform.a)
        self.sift = cv2.SIFT.create(nfeatures=int(self.conf["map_features"]))
        self.map_kp, self.map_desc = self.sift.detectAndCompute(gray(map_rgb), None)
        self.frame_sift = cv2.SIFT.create(nfeatures=2000)
        self.matcher = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
        self.map_pts = np.array([k.pt for k in self.map_kp], np.float32)
        self.model_bytes = int(self.map_desc.nbytes + self.map_pts.nbytes) if self.map_desc is not None else 0

    def start(self, x: float | None, y: float | None, heading_deg: float | None) -> None:
        """Registration is global: it ignores the start."""

    def step(self, rgb: np.ndarray, telemetry: dict[str, Any], t: float) -> tuple[float, float] | None:
        if self.map_desc is None or len(self.map_kp) < 10:
            return None
        scale = frame_scale(rgb, telemetry, self.gsd, self.conf)
        # bring the frame near the map's GSD (SIFT copes with the rest), but keep enough pixels
        s = max(scale, self.conf["min_frame_px"] / min(rgb.shape[:2]))
        s = min(s, 1.0) if scale < 1.0 else 1.0
        img = cv2.resize(gray(rgb), None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s != 1.0 else gray(rgb)
        kp, desc = self.frame_sift.detectAndCompute(img, None)
        if desc is None or len(kp) < self.conf["min_inliers"]:
            return None
        pairs = self.matcher.knnMatch(desc, self.map_desc, k=2)
        good = [m for m, *n in pairs if n and m.distance < self.conf["ratio"] * n[0].distance]
        if len(good) < self.conf["min_inliers"]:
            return None
        src = np.array([kp[m.queryIdx].pt for m in good], np.float32)
        dst = self.map_pts[[m.trainIdx for m in good]]
        m, inliers = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC,
                                                 ransacReprojThreshold=self.conf["ransac_px"])
        if m is None or inliers is None or int(inliers.sum()) < self.conf["min_inliers"]:
            return None
        found_scale = float(np.hypot(m[0, 0], m[1, 0]))
        if not (0.25 * scale / s < found_scale < 4.0 * scale / s):  # implausible altitude: reject
            return None
        cx, cy = img.shape[1] / 2.0, img.shape[0] / 2.0
        px, py = m @ np.array([cx, cy, 1.0])
        return px_to_xy(self.transform, float(px), float(py))
