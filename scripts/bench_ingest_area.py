"""Ingestion time per km2 at a given GSD: a real map resampled to that GSD, ingested with the default grid.

A crop of the map (`--km` on a side) is resampled to `--gsd` m/px into a temporary GeoTIFF and ingested in
this process (`open_services(...).ingest_here`, one job, `--threads` onnxruntime threads); prints the grid the
layout rule chose, cells, seconds, cells/s and seconds per km2 (the whole job: working raster, map features,
encoding, PCA, IVF and the store). It is not a test.

Usage: nice -n 10 python scripts/bench_ingest_area.py [--map data/naip/m_4709963_se_14_1_20120731.tif]
       [--gsd 0.5] [--km 1.5] [--threads 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import rasterio
from rasterio.enums import Resampling
from rasterio.transform import from_origin
from rasterio.warp import reproject

from app.config import REPO_DIR, Settings
from app.services import open_services


def resampled_crop(source: Path, gsd: float, side_m: float, out: Path) -> float:
    """Write the top-left `side_m` square of `source` at `gsd` m/px to `out`; its area in km2."""
    with rasterio.open(source) as src:
        side_m = min(side_m, src.width * src.res[0], src.height * src.res[1])
        n = int(side_m / gsd)
        dst = np.zeros((3, n, n), np.uint8)
        transform = from_origin(src.bounds.left, src.bounds.top, gsd, gsd)
        for band in range(3):
            reproject(rasterio.band(src, band + 1), dst[band], dst_transform=transform, dst_crs=src.crs,
                      resampling=Resampling.bilinear)
        with rasterio.open(out, "w", driver="GTiff", width=n, height=n, count=3, dtype="uint8", crs=src.crs,
                           transform=transform, tiled=True, compress="deflate") as ds:
            ds.write(dst)
    return (n * gsd / 1000.0) ** 2


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--map", type=Path, default=REPO_DIR / "data" / "naip" / "m_4709963_se_14_1_20120731.tif")
    parser.add_argument("--gsd", type=float, default=0.5)
    parser.add_argument("--km", type=float, default=1.5, help="side of the square crop, km")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        crop = Path(tmp) / f"crop_{args.gsd:g}m.tif"
        area = resampled_crop(args.map, args.gsd, args.km * 1000.0, crop)
        settings = Settings(data_dir=Path(tmp) / "data", auth=False, ort_threads=args.threads)
        with open_services(settings, ort_threads=args.threads) as services:
            t0, cpu0 = time.perf_counter(), time.process_time()
            region, job = services.ingest_here(crop, crop.stem, {})
            elapsed, cpu = time.perf_counter() - t0, time.process_time() - cpu0
        if job.state != "succeeded":
            raise SystemExit(f"ingestion failed: {job.error}")
    print(f"{args.map.name} resampled to {args.gsd:g} m/px, {area:.2f} km2: grid gsd {region.gsd_m:g} m, cell"
          f" {region.cell_size_m:.1f} m, stride {region.stride_m:.1f} m; {region.cells} cells"
          f" ({region.cells / area:.0f} per km2) in {elapsed:.1f} s = {region.cells / elapsed:.0f} cells/s,"
          f" {elapsed / area:.1f} s per km2 ({args.threads} threads, one job); CPU {cpu:.1f} s ="
          f" {cpu / area:.1f} CPU s per km2, load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
