"""Report plots drawn with OpenCV (no matplotlib): trajectories on the map, error along the route, error CDF."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from affine import Affine

from app.eval.metrics import cdf

PALETTE = [(0, 0, 230), (230, 120, 0), (0, 160, 255), (200, 0, 200), (0, 200, 200), (120, 60, 0),
           (90, 90, 90), (255, 0, 120), (0, 100, 0), (160, 160, 0)]  # BGR
TRUTH = (0, 200, 0)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _legend(img: np.ndarray, names: list[str], colors: list[tuple[int, int, int]], x: int, y: int) -> None:
    for i, (n, c) in enumerate(zip(names, colors, strict=True)):
        yy = y + 18 * i
        cv2.rectangle(img, (x - 4, yy - 13), (x + 14 + 8 * len(n), yy + 5), (255, 255, 255), -1)
        cv2.line(img, (x, yy - 4), (x + 12, yy - 4), c, 3)
        cv2.putText(img, n, (x + 16, yy), FONT, 0.42, (0, 0, 0), 1, cv2.LINE_AA)


def trajectory_png(path: Path, map_rgb: np.ndarray, transform: Affine, truth: np.ndarray,
                   tracks: dict[str, np.ndarray], size: int = 720) -> None:
    """Figure-8-like overlay: ground truth (green) and each method's fixes on the map, cropped to the route."""
    inv = ~transform
    px = np.array([inv @ tuple(p) for p in truth])
    lo = np.maximum(px.min(0) - 60, 0).astype(int)
    hi = np.minimum(px.max(0) + 60, [map_rgb.shape[1], map_rgb.shape[0]]).astype(int)
    crop = cv2.cvtColor(map_rgb[lo[1]:hi[1], lo[0]:hi[0]], cv2.COLOR_RGB2BGR)
    f = size / max(crop.shape[:2])
    img = cv2.resize(crop, None, fx=f, fy=f, interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR)
    pale = (0.55 * cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) + 0.45 * 255).astype(np.uint8)  # pale gray: lines read,
    img = cv2.cvtColor(pale // 8 * 8, cv2.COLOR_GRAY2BGR)  # and the PNG stays small

    def to_img(xy: np.ndarray) -> np.ndarray:
        p = np.array([inv @ tuple(q) if np.isfinite(q).all() else (np.nan, np.nan) for q in xy])
        return (p - lo) * f

    t = to_img(truth)
    cv2.polylines(img, [t.astype(np.int32)], False, TRUTH, 3, cv2.LINE_AA)
    names, colors = ["truth"], [TRUTH]
    for i, (name, xy) in enumerate(tracks.items()):
        c = PALETTE[i % len(PALETTE)]
        p = to_img(xy)
        ok = np.isfinite(p).all(1)
        for a, b in zip(range(len(p)), range(1, len(p)), strict=False):
            if ok[a] and ok[b] and np.hypot(*(p[b] - p[a])) < size / 3:
                cv2.line(img, tuple(p[a].astype(int)), tuple(p[b].astype(int)), c, 1, cv2.LINE_AA)
        for q in p[ok]:
            if -50 < q[0] < img.shape[1] + 50 and -50 < q[1] < img.shape[0] + 50:
                cv2.circle(img, tuple(q.astype(int)), 2, c, -1, cv2.LINE_AA)
        names.append(name)
        colors.append(c)
    cv2.circle(img, tuple(t[0].astype(int)), 6, TRUTH, 2)
    _legend(img, names, colors, 10, 20)
    scale_m = 10 ** math.floor(math.log10(max(img.shape[1] / f * abs(transform.a) / 4, 1)))
    bar = int(scale_m / abs(transform.a) * f)
    y = img.shape[0] - 15
    cv2.line(img, (10, y), (10 + bar, y), (0, 0, 0), 3)
    cv2.putText(img, f"{scale_m:g} m", (14, y - 6), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])


def _axes(img: np.ndarray, box: tuple[int, int, int, int], xmax: float, ymax: float, xlabel: str,
          ylabel: str, title: str, yfmt: str = "{:g}") -> None:
    x0, y0, x1, y1 = box
    cv2.rectangle(img, (x0, y0), (x1, y1), (0, 0, 0), 1)
    for k in range(6):
        xv, yv = xmax * k / 5, ymax * k / 5
        xx = int(x0 + (x1 - x0) * k / 5)
        yy = int(y1 - (y1 - y0) * k / 5)
        cv2.line(img, (xx, y1), (xx, y1 + 4), (0, 0, 0), 1)
        cv2.putText(img, f"{xv:.0f}", (xx - 10, y1 + 18), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.line(img, (x0 - 4, yy), (x0, yy), (0, 0, 0), 1)
        cv2.line(img, (x0, yy), (x1, yy), (225, 225, 225), 1)
        cv2.putText(img, yfmt.format(yv), (x0 - 44, yy + 4), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, ((x0 + x1) // 2 - 40, y1 + 36), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, ylabel, (5, y0 - 8), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (x0 + 60, y0 - 8), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)


def error_along_route_png(path: Path, errors: dict[str, np.ndarray], title: str, ymax: float = 50.0) -> None:
    """Error per frame for each method (clipped at ymax; gaps where there is no fix)."""
    w, h = 900, 420
    img = np.full((h, w, 3), 255, np.uint8)
    box = (60, 30, w - 20, h - 50)
    n = max((len(e) for e in errors.values()), default=1)
    _axes(img, box, n, ymax, "frame", "error (m)", title)
    x0, y0, x1, y1 = box
    for i, (_name, e) in enumerate(errors.items()):
        c = PALETTE[i % len(PALETTE)]
        pts = [(int(x0 + (x1 - x0) * k / max(n - 1, 1)), int(y1 - (y1 - y0) * min(v, ymax) / ymax))
               if math.isfinite(v) else None for k, v in enumerate(e)]
        for a, b in zip(pts, pts[1:], strict=False):
            if a is not None and b is not None:
                cv2.line(img, a, b, c, 1, cv2.LINE_AA)
    _legend(img, list(errors), [PALETTE[i % len(PALETTE)] for i in range(len(errors))], x1 - 170, y0 + 20)
    cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])


def cdf_png(path: Path, errors: dict[str, np.ndarray], title: str, xmax: float = 50.0) -> None:
    """Share of all frames with error <= x (frames without a fix never count)."""
    w, h = 700, 420
    img = np.full((h, w, 3), 255, np.uint8)
    box = (60, 30, w - 20, h - 50)
    _axes(img, box, xmax, 1.0, "error (m)", "share of frames", title, "{:.1f}")
    x0, y0, x1, y1 = box
    grid = np.linspace(0, xmax, 200)
    for i, (_, e) in enumerate(errors.items()):
        c = PALETTE[i % len(PALETTE)]
        s = cdf(np.asarray(e, float), grid)
        pts = np.stack([x0 + (x1 - x0) * grid / xmax, y1 - (y1 - y0) * s], 1).astype(np.int32)
        cv2.polylines(img, [pts], False, c, 2, cv2.LINE_AA)
    _legend(img, list(errors), [PALETTE[i % len(PALETTE)] for i in range(len(errors))], x1 - 170, y1 - 18 * len(errors) - 10)
    cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
