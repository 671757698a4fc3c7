"""NCC template matching (OpenCV TM_CCOEFF_NORMED) given heading and scale: global at start, then a window."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from affine import Affine

from app.baselines.common import frame_scale, gray, north_up_square, px_to_xy, xy_to_px

DEFAULTS = {"window_m": 150.0, "min_score": 0.2, "headings_without_telemetry": 12, "track_heading_steps": (-20, 0, 20)}


class NCCTracker:
    """Gray normalised cross-correlation of the north-up, map-scaled frame against the map."""

    def __init__(self, map_rgb: np.ndarray, transform: Affine, conf: dict[str, Any] | None = None) -> None:
        self.conf = {**DEFAULTS, **(conf or {})}
        self.map = gray(map_rgb)
        self.transform = transform
        self.gsd = abs(transform.a)
        self.last: tuple[float, float] | None = None
        self.heading: float | None = None
        self.model_bytes = int(self.map.nbytes)

    def start(self, x: float | None, y: float | None, heading_deg: float | None) -> None:
        """NCC starts global: it ignores the known start position (only keeps the heading)."""
        self.heading = heading_deg

    def _match(self, rgb: np.ndarray, heading: float, scale: float,
               box: tuple[int, int, int, int]) -> tuple[float, float, float]:
        tpl = gray(north_up_square(rgb, heading, scale))
        x0, y0, x1, y1 = box
        area = self.map[y0:y1, x0:x1]
        th, tw = tpl.shape
        if area.shape[0] < th or area.shape[1] < tw:
            return -1.0, 0.0, 0.0
        res = cv2.matchTemplate(area, tpl, cv2.TM_CCOEFF_NORMED)
        _, score, _, (mx, my) = cv2.minMaxLoc(res)
        return float(score), x0 + mx + tw / 2.0, y0 + my + th / 2.0

    def step(self, rgb: np.ndarray, telemetry: dict[str, Any], t: float) -> tuple[float, float] | None:
        scale = frame_scale(rgb, telemetry, self.gsd, self.conf)
        h, w = self.map.shape
        tel_heading = telemetry.get("heading_deg")
        if self.last is None:
            box = (0, 0, w, h)
            n = int(self.conf["headings_without_telemetry"])
            heads = [tel_heading] if tel_heading is not None else [i * 360.0 / n for i in range(n)]
        else:
            px, py = xy_to_px(self.transform, *self.last)
            side = north_up_square(rgb, 0.0, scale).shape[0]
            r = self.conf["window_m"] / self.gsd + side / 2
            box = (max(0, int(px - r)), max(0, int(py - r)), min(w, int(px + r) + 1), min(h, int(py + r) + 1))
            base = tel_heading if tel_heading is not None else (self.heading or 0.0)
            heads = [base] if tel_heading is not None else [base + d for d in self.conf["track_heading_steps"]]
        best = max((self._match(rgb, hd, scale, box) + (hd,) for hd in heads), key=lambda r: r[0])
        score, px, py, hd = best
        if score < self.conf["min_score"]:
            return self.last
        self.heading = hd % 360
        self.last = px_to_xy(self.transform, px, py)
        return self.last
