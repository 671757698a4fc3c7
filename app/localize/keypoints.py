"""Heading and scale hypotheses without telemetry, from SIFT keypoints matched against the map.

Dense registration needs the frame's heading and scale; when the station sends neither, keypoints
(rotation- and scale-invariant) propose them: a robust similarity fit between the frame's keypoints
and the map's gives heading, scale and a position, which dense registration then verifies. This works
where the map and the frame look alike (same source, high resolution); across years or sensors it
mostly finds nothing, and the engine falls back to its hypothesis grid.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import cv2
import numpy as np

from app.localize.config import DEFAULT, KeypointConfig


@dataclass(frozen=True)
class PoseGuess:
    """A frame-to-map similarity: heading (deg), scale (map px per frame px), frame centre on the map."""

    heading_deg: float
    scale: float
    cx: float
    cy: float
    inliers: int
    rival_inliers: int = 0  # inliers of the best other similarity, among the matches the first leaves out


class MapKeypoints:
    """SIFT keypoints of a working raster, built once, matched with FLANN."""

    def __init__(self, rgb: np.ndarray, cfg: KeypointConfig = DEFAULT.keypoints) -> None:
        self.cfg = cfg
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        self._sift = cv2.SIFT.create(nfeatures=cfg.map_features)
        keypoints, descriptors = self._sift.detectAndCompute(gray, None)
        self.points = np.array([k.pt for k in keypoints], np.float32).reshape(-1, 2)
        self.descriptors = descriptors if descriptors is not None else np.zeros((0, 128), np.float32)
        self._matcher = cv2.FlannBasedMatcher({"algorithm": 1, "trees": cfg.flann_trees}, {"checks": cfg.flann_checks})
        if len(self.descriptors):
            self._matcher.add([self.descriptors])
            self._matcher.train()
        self._lock = threading.Lock()

    def guess(self, frame_rgb: np.ndarray) -> PoseGuess | None:
        """The best similarity between the frame and the map, or None when too few keypoints agree."""
        cfg = self.cfg
        if len(self.descriptors) < cfg.min_inliers:
            return None
        h0, w0 = frame_rgb.shape[:2]
        shrink = min(1.0, math.sqrt(cfg.frame_max_px / (h0 * w0)))  # SIFT's pyramid is many times the frame
        small = frame_rgb if shrink == 1.0 else cv2.resize(
            frame_rgb, (max(1, round(w0 * shrink)), max(1, round(h0 * shrink))), interpolation=cv2.INTER_AREA)
        gray = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
        sift = cv2.SIFT.create(nfeatures=cfg.frame_features)
        keypoints, descriptors = sift.detectAndCompute(gray, None)
        if descriptors is None or len(keypoints) < cfg.min_inliers:
            return None
        with self._lock:
            pairs = self._matcher.knnMatch(descriptors, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < cfg.ratio * p[1].distance]
        if len(good) < cfg.min_inliers:
            return None
        src = np.array([keypoints[m.queryIdx].pt for m in good], np.float32)
        dst = self.points[[m.trainIdx for m in good]]
        best = self._similarity(src, dst, cfg.min_inliers)
        if best is None:
            return None
        m, inliers = best
        # a second similarity among the matches the first leaves out: repeated structure shows as a strong one
        rest, rival_min = ~inliers, cfg.rival_min_inliers
        rival = self._similarity(src[rest], dst[rest], rival_min) if int(rest.sum()) >= rival_min else None
        scale = math.hypot(m[0, 0], m[1, 0]) * (small.shape[1] / w0)  # map px per pixel of the frame as given
        heading = math.degrees(math.atan2(m[1, 0], m[0, 0])) % 360.0
        h, w = gray.shape
        cx, cy = m @ np.array([(w - 1) / 2.0, (h - 1) / 2.0, 1.0])
        return PoseGuess(heading, scale, float(cx) + 0.5, float(cy) + 0.5, int(inliers.sum()),
                         int(rival[1].sum()) if rival is not None else 0)

    def _similarity(self, src: np.ndarray, dst: np.ndarray, min_inliers: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The RANSAC similarity of matched points and its inlier mask, or None under `min_inliers`."""
        cfg = self.cfg
        m, inliers = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=cfg.ransac_px,
                                                 maxIters=cfg.ransac_iterations, confidence=cfg.ransac_confidence)
        if m is None or inliers is None or int(inliers.sum()) < min_inliers:
            return None
        return m, inliers.ravel().astype(bool)
