"""Frames: decoding to RGB, north-up normalisation, hypotheses, telemetry checks (real NAIP imagery)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from app.errors import BadImage, InvalidInput
from app.geo.camera import frame_gsd_m
from app.localize.frame import Telemetry, antialiased, decode_image, hypotheses, north_up
from app.sim.render import render_view

from .imagery import FRAME_ALTITUDES, HFOV_DEG, Raster, ecc_offset, gray, ncc

GSD_M = 5.0
REALISTIC_RATIO = 0.4  # a 256 px, 60 degree frame at ~440 m sees 0.4 map px per frame px


@pytest.fixture(scope="module")
def crop(map_2012: Raster) -> np.ndarray:
    """A 64 x 48 px RGB crop of the 2012 map (fields, a road, a farmstead)."""
    return np.ascontiguousarray(map_2012.rgb[300:348, 400:464])


def _encode(ext: str, image: np.ndarray) -> bytes:
    """The image (OpenCV channel order) as file bytes of the format `ext`."""
    ok, buf = cv2.imencode(ext, image)
    assert ok
    return buf.tobytes()


def _bgr(rgb: np.ndarray) -> np.ndarray:
    """RGB -> BGR, the order cv2.imencode expects."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)


@pytest.mark.parametrize("ext", [".png", ".tif"])
def test_lossless_formats_decode_to_the_same_rgb(crop: np.ndarray, ext: str) -> None:
    out = decode_image(_encode(ext, _bgr(crop)))
    assert out.dtype == np.uint8 and out.shape == crop.shape
    np.testing.assert_array_equal(out, crop)  # channel order is RGB, not OpenCV's BGR


def test_jpeg_decodes_to_rgb_close_to_the_original(crop: np.ndarray) -> None:
    out = decode_image(cv2.imencode(".jpg", _bgr(crop), [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes())
    assert out.shape == crop.shape and out.dtype == np.uint8
    diff = np.abs(out.astype(int) - crop.astype(int)).mean(axis=(0, 1))
    assert diff.max() < 4.0, diff  # per channel: a swapped R/B would differ by tens of levels


def test_sixteen_bit_png_is_stretched_to_uint8(crop: np.ndarray) -> None:
    wide = _bgr(crop).astype(np.uint16) * 16  # 12-bit data in a 16-bit file
    out = decode_image(_encode(".png", wide))
    lo, hi = crop.min(), crop.max()
    expected = (crop.astype(np.float64) - lo) / (hi - lo) * 255.0  # one min/max over all bands
    assert out.dtype == np.uint8 and out.shape == crop.shape
    assert np.abs(out - expected).max() <= 1.0


def test_gray_png_becomes_three_equal_bands(crop: np.ndarray) -> None:
    g = cv2.cvtColor(crop, cv2.COLOR_RGB2GRAY)
    out = decode_image(_encode(".png", g))
    assert out.shape == (*g.shape, 3)
    for band in range(3):
        np.testing.assert_array_equal(out[:, :, band], g)


def test_rgba_png_drops_alpha(crop: np.ndarray) -> None:
    alpha = np.full(crop.shape[:2], 7, np.uint8)
    bgra = np.dstack([_bgr(crop), alpha])
    np.testing.assert_array_equal(decode_image(_encode(".png", bgra)), crop)


@pytest.mark.parametrize("data", [b"", b"not an image at all" * 10, b"\x89PNG\r\n\x1a\n" + b"\x00" * 64],
                         ids=["empty", "garbage", "png-magic-only"])
def test_undecodable_bytes_raise_bad_image(data: bytes) -> None:
    with pytest.raises(BadImage):
        decode_image(data)


def test_too_small_images_raise_bad_image(crop: np.ndarray) -> None:
    with pytest.raises(BadImage, match="at least 16 px"):
        decode_image(_encode(".png", _bgr(crop[:15, :40])))
    assert decode_image(_encode(".png", _bgr(crop[:16, :16]))).shape == (16, 16, 3)


def _round_trip(raster: Raster, centre: tuple[float, float], heading: float, ratio: float) -> tuple[float, float]:
    """(NCC once aligned, centre offset in map px) of north_up(render_view(...)) against the map crop."""
    view = render_view(raster.rgb, centre, heading_deg=heading, gsd_ratio=ratio, out_size=256)
    normalised = gray(north_up(view, heading, ratio))
    side = normalised.shape[0]
    m = 3  # the outermost pixels of the square interpolate the frame's border
    reference = cv2.getRectSubPix(gray(raster.rgb), (side, side), centre)  # map pixels centred on `centre`
    d = ecc_offset(reference, normalised)  # normalised(p + d) ~ reference(p)
    aligned = cv2.getRectSubPix(gray(raster.rgb), (side, side), (centre[0] - d[0], centre[1] - d[1]))
    return ncc(normalised[m:-m, m:-m], aligned[m:-m, m:-m]), float(np.hypot(*d))


@pytest.mark.parametrize("heading", [0.0, 37.0, 90.0, 215.0])
@pytest.mark.parametrize("centre", [(467.0, 361.0), (300.3, 200.7)])
def test_north_up_undoes_the_render(map_2012: Raster, centre: tuple[float, float], heading: float) -> None:
    score, offset = _round_trip(map_2012, centre, heading, REALISTIC_RATIO)
    print(f"heading {heading:5.1f}: NCC {score:.3f}, centre offset {offset:.2f} px")
    assert score > 0.9  # rotation direction and scale are right
    assert offset < 1.0


@pytest.mark.parametrize("heading", [37.0, 90.0, 180.0, 215.0])
def test_north_up_keeps_the_frame_centre_at_unit_scale(map_2012: Raster, heading: float) -> None:
    _, offset = _round_trip(map_2012, (467.0, 361.0), heading, 1.0)
    assert offset < 0.25


@pytest.mark.parametrize("scale", [0.3, 0.6, 1.0, 1.5])
def test_a_prefiltered_frame_renders_as_the_frame_does(map_2012: Raster, scale: float) -> None:
    frame = render_view(map_2012.rgb, (467.0, 361.0), 30.0, REALISTIC_RATIO, 256)
    blurred = antialiased(frame, scale)
    assert (blurred is frame) == (scale >= 1.0)  # only a shrink is blurred
    for heading, crop in ((0.0, None), (37.0, 64)):
        shared = north_up(blurred, heading, scale, crop=crop, antialias=False)
        assert np.array_equal(shared, north_up(frame, heading, scale, crop=crop))


def test_full_telemetry_gives_one_hypothesis_at_the_telemetry_scale(map_2012: Raster) -> None:
    frame = render_view(map_2012.rgb, (467.0, 361.0), 30.0, REALISTIC_RATIO, 256)
    hyps = hypotheses(frame, Telemetry(430.0, 390.0, HFOV_DEG), GSD_M, HFOV_DEG, FRAME_ALTITUDES)
    assert len(hyps) == 1
    (h,) = hyps
    assert h.heading_known and h.scale_known
    assert h.heading_deg == pytest.approx(30.0)  # 390 wraps to 30
    assert h.scale == pytest.approx(frame_gsd_m(430.0, HFOV_DEG, 256) / GSD_M)
    side = int(256 * h.scale / (math.cos(math.radians(30)) + math.sin(math.radians(30))))
    assert h.image.shape == (side, side, 3)  # the largest north-up square inside the rotated frame


def test_no_telemetry_gives_twelve_headings_times_four_scales(map_2012: Raster) -> None:
    frame = render_view(map_2012.rgb, (467.0, 361.0), 0.0, REALISTIC_RATIO, 256)
    hyps = hypotheses(frame, Telemetry(), GSD_M, HFOV_DEG, FRAME_ALTITUDES)
    assert len(hyps) == 12 * 4
    assert sorted({h.heading_deg for h in hyps}) == [float(a) for a in range(0, 360, 30)]
    scales = sorted({h.scale for h in hyps})
    assert len(scales) == 4
    lo, hi = (frame_gsd_m(a, HFOV_DEG, 256) / GSD_M for a in FRAME_ALTITUDES)
    assert scales[0] == pytest.approx(lo) and scales[-1] == pytest.approx(hi)
    assert not any(h.heading_known or h.scale_known for h in hyps)
    assert len(hypotheses(frame, Telemetry(heading_deg=10.0), GSD_M, HFOV_DEG, FRAME_ALTITUDES)) == 4
    assert len(hypotheses(frame, Telemetry(altitude_m=400.0), GSD_M, HFOV_DEG, FRAME_ALTITUDES)) == 12


def test_a_frame_too_small_on_the_map_is_rejected(map_2012: Raster) -> None:
    frame = render_view(map_2012.rgb, (467.0, 361.0), 0.0, 0.05, 256)
    with pytest.raises(InvalidInput, match="too small"):
        hypotheses(frame, Telemetry(altitude_m=2.0), GSD_M, HFOV_DEG, FRAME_ALTITUDES)


@pytest.mark.parametrize("telemetry", [
    Telemetry(altitude_m=0.1), Telemetry(altitude_m=25000.0), Telemetry(altitude_m=-50.0),
    Telemetry(altitude_m=math.nan), Telemetry(hfov_deg=0.5), Telemetry(hfov_deg=175.0),
    Telemetry(heading_deg=math.inf), Telemetry(heading_deg=math.nan),
], ids=repr)
def test_telemetry_out_of_range_is_invalid(telemetry: Telemetry) -> None:
    with pytest.raises(InvalidInput):
        telemetry.validate()


def test_telemetry_in_range_validates_to_itself() -> None:
    for t in (Telemetry(), Telemetry(0.5, -720.0, 1.0), Telemetry(20000.0, 359.9, 170.0)):
        assert t.validate() is t
