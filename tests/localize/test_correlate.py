"""Dense registration: sub-pixel peaks, heading/scale refinement, cross-date matching, peak covariance."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from app.localize.context import RegionContext
from app.localize.correlate import Peak, match, orientation_field
from app.localize.frame import Hypothesis, north_up
from app.localize.register import Placement, evidence, place, refine, template_of
from app.sim.render import render_view

from .imagery import Raster


@pytest.fixture(scope="module")
def field_2012(map_2012: Raster) -> np.ndarray:
    """Orientation field of the whole 2012 map."""
    return orientation_field(map_2012.rgb)


def _shifted_crop(rgb: np.ndarray, x0: int, y0: int, side: int, tx: float, ty: float) -> np.ndarray:
    """The crop at (x0, y0) with its content moved by (tx, ty) px (cv2.warpAffine, margins trimmed)."""
    pad = 8
    big = rgb[y0 - pad : y0 + side + pad, x0 - pad : x0 + side + pad]
    m = np.float32([[1, 0, tx], [0, 1, ty]])
    moved = cv2.warpAffine(big, m, big.shape[1::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return moved[pad:-pad, pad:-pad]


@pytest.mark.parametrize("shift", [(3.3, -2.6), (-1.7, 0.45)])
@pytest.mark.parametrize("origin", [(400, 300), (200, 150), (600, 500)])
def test_match_recovers_a_sub_pixel_shift(map_2012: Raster, field_2012: np.ndarray,
                                          origin: tuple[int, int], shift: tuple[float, float]) -> None:
    (x0, y0), (tx, ty) = origin, shift
    peak = match(field_2012, orientation_field(_shifted_crop(map_2012.rgb, x0, y0, 96, tx, ty)))
    assert peak is not None
    # content moved by +t sits where the map's content is at -t: the template's corner lands at x0 - tx
    err = math.hypot(peak.x - (x0 - tx), peak.y - (y0 - ty))
    print(f"shift {shift} at {origin}: error {err:.3f} px, score {peak.score:.3f}")
    assert err < 0.25
    assert peak.score > 0.8 and peak.second < peak.score


def test_template_larger_than_field_gives_no_peak(field_2012: np.ndarray) -> None:
    assert match(field_2012[:50, :50], field_2012[:60, :60]) is None


@pytest.mark.parametrize(("centre", "heading", "ratio"), [
    ((467.0, 361.0), 30.0, 0.4), ((300.0, 250.0), 120.0, 0.4), ((650.0, 420.0), 250.0, 0.45),
])
def test_refine_recovers_heading_and_scale(map_2012: Raster, ctx: RegionContext,
                                           centre: tuple[float, float], heading: float, ratio: float) -> None:
    frame = render_view(map_2012.rgb, centre, heading, ratio, 256)
    start_heading, start_scale = heading - 3.0, ratio * 1.03  # telemetry 3 degrees and 3 % off
    hyp = Hypothesis(north_up(frame, start_heading, start_scale), start_heading, start_scale, True, True)
    start = place(ctx, hyp, template_of(hyp), centre[0], centre[1], 10.0)
    assert start is not None
    best = refine(ctx, frame, start)
    d_heading = (best.hypothesis.heading_deg - heading + 180.0) % 360.0 - 180.0
    d_scale = best.hypothesis.scale / ratio - 1.0
    print(f"heading error {d_heading:+.2f} deg, scale error {d_scale * 100:+.2f} %, "
          f"score {start.peak.score:.3f} -> {best.peak.score:.3f}")
    assert abs(d_heading) < 1.0
    assert abs(d_scale) < 0.015
    assert best.peak.score > start.peak.score
    # placement is in pixel-corner coordinates: the render's centre pixel index + 0.5
    assert math.hypot(best.cx - centre[0] - 0.5, best.cy - centre[1] - 0.5) < 1.5


def test_cross_date_template_lands_within_a_pixel(map_2012: Raster, map_2020: Raster,
                                                  field_2012: np.ndarray) -> None:
    side, radius = 128, 16
    # the 2020 tile's origin is 1 m west and 1 m north of 2012's: its pixel (0, 0) is 2012's (-0.2, -0.2)
    ox, oy = map_2012.world_to_px(map_2020.transform.c, map_2020.transform.f)
    rng = np.random.default_rng(0)
    h, w = field_2012.shape[:2]
    errors = []
    for _ in range(20):
        x0 = int(rng.integers(radius + 2, w - side - radius - 2))
        y0 = int(rng.integers(radius + 2, h - side - radius - 2))
        template = orientation_field(map_2020.rgb[y0 : y0 + side, x0 : x0 + side])
        peak = match(field_2012[y0 - radius : y0 + side + radius, x0 - radius : x0 + side + radius], template)
        assert peak is not None
        errors.append(math.hypot(peak.x - radius - ox, peak.y - radius - oy))
    share = float(np.mean(np.array(errors) < 1.0))
    print(f"cross-date (2020 template on the 2012 map): {share:.0%} within 1 px, "
          f"median {np.median(errors):.2f} px, max {max(errors):.2f} px")
    assert share >= 0.8


def _road(angle_deg: float, seed: int, side: int = 160) -> np.ndarray:
    """A straight bright road, 6 px wide, through the centre at `angle_deg` (image x right, y down)."""
    yy, xx = np.mgrid[0:side, 0:side].astype(np.float32)
    a = math.radians(angle_deg)
    across = (xx - side / 2) * math.sin(a) - (yy - side / 2) * math.cos(a)
    img = np.where(np.abs(across) < 3, 210.0, 50.0) + np.random.default_rng(seed).normal(0, 4, (side, side))
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("angle", [30.0, 120.0, 0.0])
def test_covariance_on_a_straight_road_is_elongated_along_it(angle: float) -> None:
    # field and template from independent noise draws (two dates of the same road)
    field, template = orientation_field(_road(angle, 1)), orientation_field(_road(angle, 2))[40:120, 40:120]
    peak = match(field, template)
    assert peak is not None
    evals, evecs = np.linalg.eigh(peak.covariance_px(1.0))
    along = np.array([math.cos(math.radians(angle)), math.sin(math.radians(angle))])
    misalignment = math.degrees(math.acos(min(1.0, abs(float(evecs[:, 1] @ along)))))
    # the peak may slide along the road, never across it
    offset = np.array([peak.x - 40.0, peak.y - 40.0])
    across = abs(float(offset @ np.array([-along[1], along[0]])))
    print(f"road at {angle:5.1f} deg: major axis {misalignment:.1f} deg off, "
          f"axis ratio {evals[1] / evals[0]:.1f}, peak {offset.round(1)} px from the truth ({across:.2f} across)")
    assert misalignment < 5.0
    assert evals[1] > 2.0 * evals[0]
    assert across < 1.0


@pytest.mark.parametrize("radius", [10.0, 200.0])  # matched directly, and coarse-to-fine
def test_a_placement_searched_off_the_map_is_none(map_2012: Raster, ctx: RegionContext, radius: float) -> None:
    """A hypothesis predicted beyond the map's edge (a bank's probe, say) finds nothing instead of failing."""
    frame = render_view(map_2012.rgb, (300.0, 300.0), 0.0, 1.0, 256)
    hyp = Hypothesis(north_up(frame, 0.0, 1.0), 0.0, 1.0, True, True)
    far = (ctx.grid.width + 2000.0, -3000.0)
    assert place(ctx, hyp, template_of(hyp), far[0], far[1], radius) is None


def _noise_field(rng: np.random.Generator, side: int) -> np.ndarray:
    """The orientation field of smooth random texture (no two draws match)."""
    gray = cv2.GaussianBlur(rng.normal(128, 40, (side, side)).astype(np.float32), (0, 0), 2.0)
    return orientation_field(gray.clip(0, 255).astype(np.uint8))


def _chance(score: float, side: int, scale_known: bool) -> Placement:
    hyp = Hypothesis(np.zeros((side, side, 3), np.uint8), 0.0, 1.0, heading_known=False, scale_known=scale_known)
    return Placement(0.0, 0.0, Peak(0.0, 0.0, score, 0.0, 1.0), hyp, side)


def test_evidence_levels_the_chance_score_of_templates_of_every_size() -> None:
    """With nothing to match, a small template's best score is higher (it falls as one over the side): weighed by
    the side, chance matches of every size score alike, so the smallest scale no longer wins on look-alikes."""
    rng = np.random.default_rng(0)
    search = _noise_field(rng, 400)
    chance = {side: float(np.mean([match(search, _noise_field(rng, side)).score for _ in range(8)]))  # type: ignore[union-attr]
              for side in (32, 128)}
    assert chance[32] > 3.0 * chance[128]
    weighed = {side: evidence(_chance(score, side, scale_known=False)) for side, score in chance.items()}
    assert weighed[32] == pytest.approx(weighed[128], rel=0.2)
    assert evidence(_chance(0.3, 32, scale_known=True)) == 0.3  # one scale (the station's altitude): the score
