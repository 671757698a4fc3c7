"""The evaluation scenarios: maps prepared in a cache dir (never in the repo) and the flights over them."""

from __future__ import annotations

from pathlib import Path
from typing import cast

import numpy as np
import rasterio
from rasterio.windows import Window

from app.config import REPO_DIR
from app.eval.evaluate import Scenario
from app.sim.simulate import SimConfig, simulate

NAIP_MAP = "m_4709963_se_14_1_20120731.tif"
NAIP_FRAMES = "m_4709963_se_14_1_20200831.tif"
BUNDLED_NAIP = REPO_DIR / "data" / "naip"


def crop_tif(src: Path, out: Path, col: int, row: int, width: int, height: int) -> Path:
    """A window of a GeoTIFF (first three bands) written as a new GeoTIFF."""
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    with rasterio.open(src) as ds:
        win = Window(col, row, width, height)
        data = ds.read([1, 2, 3], window=win)
        profile = {"driver": "GTiff", "width": width, "height": height, "count": 3, "dtype": "uint8",
                   "crs": ds.crs, "transform": ds.window_transform(win), "compress": "deflate"}
    with rasterio.open(out, "w", **profile) as dst:
        dst.write(data)
    return out


def quick_scenario(cache: Path) -> Scenario:
    """A 2 x 2 km crop of the bundled NAIP (map 2012, frames 2020) and a 400 m R1 flight."""
    m = crop_tif(BUNDLED_NAIP / NAIP_MAP, cache / "quick" / "map_2012.tif", 250, 150, 400, 400)
    f = crop_tif(BUNDLED_NAIP / NAIP_FRAMES, cache / "quick" / "frames_2020.tif", 250, 150, 400, 400)
    flight_dir = cache / "quick" / "flight_R1"
    if not (flight_dir / "flight.json").exists():
        simulate(m, f, flight_dir, SimConfig(route="R1", length_factor=0.5, seed=1), progress=False)
    return Scenario(
        "naip-quick", m, (346.0, 693.0), [flight_dir], telemetry=(True,), methods=("ours", "ncc", "vo"),
        notes="Quick mode: a 2 x 2 km crop of the bundled NAIP 5 m/px quarter-quad; the map is the 2012 "
              "image, the frames are rendered from the 2020 image (real appearance change). Route R1 at half "
              "length (400 m), altitudes scaled x5.77 (paper 60-120 m -> 346-693 m) so the footprint spans "
              "80+ map pixels.",
    )


def synthetic_geotiff(png: Path, out: Path, gsd_m: float, origin: tuple[float, float] = (500000.0, 5500000.0),
                      epsg: int = 32633) -> Path:
    """A plain image georeferenced synthetically: north up, UTM, `gsd_m` metres per pixel."""
    import cv2

    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    # cast: imread gives None for an unreadable file, which cv2.cvtColor rejects with cv2.error
    img = cv2.cvtColor(cast(np.ndarray, cv2.imread(str(png), cv2.IMREAD_COLOR)), cv2.COLOR_BGR2RGB)
    t = rasterio.transform.from_origin(origin[0], origin[1], gsd_m, gsd_m)
    with rasterio.open(out, "w", driver="GTiff", width=img.shape[1], height=img.shape[0], count=3,
                       dtype="uint8", crs=f"EPSG:{epsg}", transform=t, compress="deflate") as dst:
        dst.write(np.ascontiguousarray(img.transpose(2, 0, 1)))
    return out

