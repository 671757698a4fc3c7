"""The localizability predictor: its cues on small crafted images, its error model, and a crafted map whose
textured, flat and repeated-pattern thirds must rank as they localize."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from affine import Affine
from support import ingest, naip_rgb, write_geotiff

from app.config import Settings
from app.localize.localizability import (
    MODEL,
    QUANTILE,
    CellCues,
    far_distance,
    look_alike,
    texture_cues,
)
from app.runtime.encoder import Encoders
from app.store import Stores

ZONE_PX = 192  # each third of the crafted map: 3 x 3 cells of 64 px at 1 m/px
CELL_PX = 64


def naip_hwc(window: tuple[int, int, int, int]) -> np.ndarray:
    """A real NAIP window as H x W x 3."""
    return np.ascontiguousarray(naip_rgb(window).transpose(1, 2, 0))


def test_texture_cues_of_flat_striped_and_natural_crops() -> None:
    flat = np.full((64, 64, 3), 120, np.uint8)
    stripes = np.zeros((64, 64, 3), np.uint8)
    stripes[:, ::8] = 255
    stripes[:, 1::8] = 255
    assert texture_cues(flat) == (0.0, 0.0)
    s_edges, s_iso = texture_cues(stripes)
    assert s_edges > 0.2 and s_iso < 0.01  # every edge runs north-south: a fix slides along them
    n_edges, n_iso = texture_cues(naip_hwc((300, 250, 64, 64)))
    assert 0.0 < n_edges < s_edges and n_iso > 0.2
    big_edges, big_iso = texture_cues(np.repeat(np.repeat(naip_hwc((300, 250, 64, 64)), 4, 0), 4, 1))
    assert big_iso > 0.2 and big_edges < n_edges  # reduced to 128 px; edges counted per working pixel


def test_look_alike_sees_a_repeated_pattern_and_not_a_unique_one() -> None:
    tile = naip_hwc((300, 250, CELL_PX, CELL_PX))
    repeated = np.tile(tile, (3, 3, 1))
    assert look_alike(repeated, CELL_PX, CELL_PX, CELL_PX) > 0.9  # past REPEAT_TO: no unique lock
    unique = naip_hwc((300, 250, 3 * CELL_PX, 3 * CELL_PX))
    assert look_alike(unique, CELL_PX, CELL_PX, CELL_PX) < 0.5
    assert look_alike(unique[:CELL_PX, :CELL_PX], 0, 0, CELL_PX) == 0.0  # no room for another placement


def test_far_distance_skips_overlapping_cells_and_averages_the_nearest_others() -> None:
    rows = np.array([5, 5, 6, 9, 0, 5, 20, 1, 12])
    cols = np.array([5, 6, 5, 9, 0, 12, 20, 5, 5])
    dist = np.array([0.0, 0.05, 0.06, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    # (1, 5) lies exactly 4 strides away: still overlapping, skipped
    assert far_distance(rows, cols, dist, 5, 5, 4.0) == pytest.approx((0.2 + 0.3 + 0.4 + 0.5 + 0.7) / 5)
    assert far_distance(rows[:4], cols[:4], dist[:4], 5, 5, 4.0) == pytest.approx((0.2 + 4 * 0.2) / 5)
    assert far_distance(rows[:0], cols[:0], dist[:0], 5, 5, 4.0) == 2.0


def test_the_error_model_is_the_locks_own_when_sure_and_grows_as_p_falls() -> None:
    cues = CellCues(d_far=0.5, look_alike=0.15, edges=0.02, isotropy=0.25)
    lock = MODEL.predicted_error_m(cues, 0.99, gsd_m=5.0)
    assert lock == pytest.approx(MODEL.lock_error_px * 5.0 / 0.5)
    assert MODEL.predicted_error_m(cues, QUANTILE, 5.0) == pytest.approx(lock)
    errors = [MODEL.predicted_error_m(cues, p, 5.0) for p in (0.9, 0.7, 0.5, 0.1, 0.0)]
    assert errors == sorted(errors) and errors[-1] == pytest.approx(MODEL.wrong_lock_m * QUANTILE)
    repeated = CellCues(d_far=0.01, look_alike=0.9, edges=0.02, isotropy=0.25)
    assert MODEL.p_unique(repeated) == 0.0 < MODEL.p_unique(cues)


def crafted_map(path: Path) -> Path:
    """Three 192 m thirds, west to east: real NAIP texture, flat grey, one 64 m NAIP patch repeated."""
    textured = naip_hwc((200, 150, ZONE_PX, ZONE_PX))
    flat = np.full((ZONE_PX, ZONE_PX, 3), 118, np.uint8)
    repeated = np.tile(naip_hwc((420, 300, CELL_PX, CELL_PX)), (ZONE_PX // CELL_PX, ZONE_PX // CELL_PX, 1))
    rgb = np.concatenate([textured, flat, repeated], axis=1)
    return write_geotiff(path, rgb.transpose(2, 0, 1), "EPSG:32614", Affine(1.0, 0, 487400.0, 0, -1.0, 5208000.0))


def test_textured_cells_rank_above_flat_and_repeated_ones(tmp_path: Path, stores: Stores, settings: Settings,
                                                          encoders: Encoders) -> None:
    region, job = ingest(stores, settings, encoders, crafted_map(tmp_path / "crafted.tif"), "crafted",
                         gsd_m=1.0, cell_size_m=CELL_PX, stride_m=16, altitude_m_min=60, altitude_m_max=80)
    assert job.state == "succeeded", job.error
    loc = stores.regions.localizability(region.id)
    assert loc.reference.altitude_m == 70.0 and loc.reference.hfov_deg == settings.default_hfov_deg
    assert len(loc.cells) == region.cells
    zones: dict[str, list[tuple[float, float]]] = {"textured": [], "flat": [], "repeated": []}
    for s in loc.cells:
        x0 = s.cell.col * 16
        zone = x0 // ZONE_PX
        if x0 + CELL_PX <= (zone + 1) * ZONE_PX:  # the cell lies inside one third
            zones[("textured", "flat", "repeated")[zone]].append((s.p_unique, s.predicted_error_m))
    p = {k: float(np.median([v[0] for v in vs])) for k, vs in zones.items()}
    err = {k: float(np.median([v[1] for v in vs])) for k, vs in zones.items()}
    assert all(len(vs) >= 9 for vs in zones.values())
    assert p["textured"] > p["flat"] + 0.2 and p["textured"] > p["repeated"] + 0.2, p
    assert err["textured"] < err["flat"] and err["textured"] < err["repeated"], err
    assert all(0.0 <= s.p_unique <= 1.0 and s.predicted_error_m > 0 for s in loc.cells)
