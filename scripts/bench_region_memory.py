"""API memory with a 1e9-pixel region loaded vs the sample region: RSS and PSS of `vnps serve`.

Builds, in one data directory (--work, default a temporary one):
- the sample region: the bundled 2012 NAIP map through `vnps ingest` (the real pipeline);
- a large region of at least --pixels working pixels: the sample's working raster, cropped to whole grid
  strides, repeated by translation (T x U copies), written block by block with the ingestion's own
  `write_rgba_blocks` and converted to a COG as ingestion does (DEFLATE, 512 px tiles, overviews). Its
  cells are the sample's stored vectors at every copy's grid positions, with a little noise so that the
  copies differ, IVF-indexed and written through the store as `write_generation` does; its map features
  are the sample's, repeated likewise. Nothing is encoded again (at 42-81 cells/s the 1.7e6 cells would
  take days on two cores).
Then, for each region in turn, it starts `vnps serve --no-worker` on 127.0.0.1 (a fresh process), reads
its RSS and PSS (/proc/PID/status, /proc/PID/smaps_rollup) once ready, posts --frames one-shots
(frames rendered from the 2020 image at random places, each given a prior on one copy of the map, and
--blind frames without any), and reads them again. It prints both, their difference, and the
extrapolation to 1e10 pixels from what the engine holds per region that grows with its size.

Usage: nice -n 10 python scripts/bench_region_memory.py [--pixels 1e9] [--frames 12] [--blind 2] [--work DIR]
(the 1e9-pixel build takes about half an hour on two shared cores and 7 GB of disk while it runs)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import httpx
import numpy as np
import rasterio
import rasterio.shutil
from rasterio.transform import array_bounds
from rasterio.warp import transform_bounds
from rasterio.windows import Window

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from app.config import Settings  # noqa: E402
from app.datafiles import features_path  # noqa: E402
from app.geo.blocks import write_rgba_blocks  # noqa: E402
from app.geo.grid import WGS84, to_wgs84  # noqa: E402
from app.localize.context import CELL_BYTES  # noqa: E402
from app.localize.features import MapFeatures, load_levels, save_levels  # noqa: E402
from app.services import open_services  # noqa: E402
from app.sim.flight import Camera, load_rgb, render_frame  # noqa: E402
from app.sim.route import Pose  # noqa: E402
from app.store.ivf import assign, list_count, train_centroids  # noqa: E402
from app.store.models import Bounds, Cell, Region  # noqa: E402

NAIP = REPO / "data" / "naip"
MAP = NAIP / "m_4709963_se_14_1_20120731.tif"
FRAMES_FROM = NAIP / "m_4709963_se_14_1_20200831.tif"
ALTITUDES = (380.0, 480.0)
WRITE_BATCH = 20_000
MARGIN_M = 450.0


def ingest_sample(data: Path) -> str:
    """The bundled map through `vnps ingest`; returns the region id."""
    env = os.environ | {"VNPS_DATA_DIR": str(data), "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-m", "app.cli", "ingest", str(MAP), "--name", "sample",
                           "--altitude-m-min", str(ALTITUDES[0]), "--altitude-m-max", str(ALTITUDES[1])],
                          cwd=REPO, env=env, capture_output=True, text=True, check=True)
    return str(json.loads(done.stdout.strip().splitlines()[-1])["region"])


class Tiling:
    """The large raster as copies of the sample's working raster cropped to whole strides."""

    def __init__(self, sample_tif: Path, stride_px: int, pixels: float) -> None:
        with rasterio.open(sample_tif) as ds:
            rgba = ds.read()
            self.transform, self.crs = ds.transform, ds.crs
        h, w = rgba.shape[1:]
        self.tile_w, self.tile_h = (w // stride_px) * stride_px, (h // stride_px) * stride_px
        self.tile = np.ascontiguousarray(rgba[:, : self.tile_h, : self.tile_w])
        self.stride_px = stride_px
        side = math.sqrt(pixels)
        self.copies_x = max(1, math.ceil(side / self.tile_w))
        self.copies_y = max(1, math.ceil(pixels / (self.copies_x * self.tile_w) / self.tile_h))
        self.width, self.height = self.copies_x * self.tile_w, self.copies_y * self.tile_h

    def block(self, window: Window) -> tuple[np.ndarray, np.ndarray]:
        """The window of the large raster (3 x h x w RGB, h x w valid)."""
        xs = (np.arange(window.col_off, window.col_off + window.width) % self.tile_w).astype(np.intp)
        ys = (np.arange(window.row_off, window.row_off + window.height) % self.tile_h).astype(np.intp)
        part = self.tile[:, ys[:, None], xs[None, :]]
        return part[:3], part[3] > 0

    def offset_m(self, i: int, j: int) -> tuple[float, float]:
        """Working-CRS shift of copy (i east, j south)."""
        return i * self.tile_w * self.transform.a, j * self.tile_h * self.transform.e


def write_cog(tiling: Tiling, out: Path) -> None:
    """The large working raster as ingestion writes one: tiled blocks, then a DEFLATE COG with overviews."""
    staging = out.with_name(out.name + ".blocks")
    try:
        write_rgba_blocks(staging, tiling.block, tiling.crs, tiling.transform, tiling.width, tiling.height)
        with rasterio.open(staging) as staged:
            rasterio.shutil.copy(staged, out, driver="COG", compress="DEFLATE", overviews="AUTO")
    finally:
        staging.unlink(missing_ok=True)


def write_features(tiling: Tiling, sample_tif: Path, out: Path) -> int:
    """The sample's map features repeated on every copy; returns their count."""
    (level,) = load_levels(features_path(sample_tif))[:1]
    pts = np.asarray(level.points)
    keep = (pts[:, 0] < tiling.tile_w) & (pts[:, 1] < tiling.tile_h)
    pts, desc = pts[keep], np.asarray(level.descriptors)[keep]
    shifts = np.array([(i * tiling.tile_w, j * tiling.tile_h) for j in range(tiling.copies_y)
                       for i in range(tiling.copies_x)], np.float32)
    points = (pts[None, :, :] + shifts[:, None, :]).reshape(-1, 2)
    descriptors = np.tile(desc, (len(shifts), 1))
    save_levels([MapFeatures(points, descriptors, tiling.transform, tiling.width, tiling.height, level.bucket_px)],
                out)
    return len(points)


def build_large(settings: Settings, sample_id: str, pixels: float) -> tuple[str, Tiling]:
    """The large region, published in the same store as the sample; returns its id and tiling."""
    with open_services(settings) as services:
        regions = services.stores.regions
        sample = regions.get_region(sample_id)
        sample_tif = Path(str(sample.raster_path))
        gsd = float(sample.gsd_m or 0)
        stride_px = round(float(sample.stride_m or 0) / gsd)
        cell_px = round(float(sample.cell_size_m or 0) / gsd)
        tiling = Tiling(sample_tif, stride_px, pixels)
        region = regions.create_region("large", {"altitude_m_min": ALTITUDES[0], "altitude_m_max": ALTITUDES[1]})
        out = settings.files.raster(region.id, 1)
        out.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        write_cog(tiling, out)
        n_features = write_features(tiling, sample_tif, features_path(out))
        print(f"large raster {tiling.width} x {tiling.height} = {tiling.width * tiling.height:.3e} px "
              f"({tiling.copies_x} x {tiling.copies_y} copies of {tiling.tile_w} x {tiling.tile_h}), COG "
              f"{out.stat().st_size / 1e9:.2f} GB, {n_features} map features, {time.perf_counter() - t0:.0f} s",
              flush=True)
        cells = [c for c in regions.cells(sample_id)
                 if c.col * stride_px + cell_px <= tiling.tile_w and c.row * stride_px + cell_px <= tiling.tile_h]
        vectors = regions.cell_vectors(sample_id, [c.id for c in cells])
        rng = np.random.default_rng(0)
        copies = [(i, j) for j in range(tiling.copies_y) for i in range(tiling.copies_x)]
        scale = float(np.sqrt(np.mean(vectors**2)))
        stored = np.concatenate([vectors + rng.normal(0, 0.05 * scale, vectors.shape).astype(np.float32)
                                 for _ in copies])
        n_lists = list_count(len(stored))
        centroids = train_centroids(stored, n_lists) if n_lists else None
        lists = assign(stored, centroids) if centroids is not None else None
        w, s, e, n = transform_bounds(tiling.crs, WGS84, *array_bounds(tiling.height, tiling.width, tiling.transform))
        layout = dict(crs=tiling.crs.to_string(), bounds=Bounds(w, s, e, n), gsd_m=gsd,
                      cell_size_m=float(sample.cell_size_m or 0), stride_m=float(sample.stride_m or 0))
        regions.set_region_layout(region.id, **layout)
        regions.clear_generation(region.id, 1)
        if centroids is not None:
            regions.save_ivf(region.id, 1, centroids)
        per_tile_rows, per_tile_cols = tiling.tile_h // stride_px, tiling.tile_w // stride_px
        batch: list[Cell] = []
        start = 0
        for i, j in copies:
            dx, dy = tiling.offset_m(i, j)
            xs = np.array([c.x + dx for c in cells])
            ys = np.array([c.y + dy for c in cells])
            lons, lats = to_wgs84(tiling.crs, xs, ys)
            batch += [Cell(0, c.row + j * per_tile_rows, c.col + i * per_tile_cols, float(x), float(y), float(la),
                           float(lo), c.norm) for c, x, y, la, lo in zip(cells, xs, ys, lats, lons, strict=True)]
            if len(batch) >= WRITE_BATCH or (i, j) == copies[-1]:
                end = start + len(batch)
                regions.write_cells(region.id, 1, batch, stored[start:end],
                                    None if lists is None else lists[start:end])
                start, batch = end, []
        regions.save_pca(region.id, 1, regions.load_pca(sample_id))
        published = regions.publish_generation(region.id, 1, str(out), layout, None, sample.model_version,
                                               {"altitude_m_min": ALTITUDES[0], "altitude_m_max": ALTITUDES[1]})
        print(f"large region: {published.cells} cells ({n_lists} IVF lists), built in "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
        return region.id, tiling


def region_of(settings: Settings, region_id: str) -> Region:
    """A region row, read through the service's stores."""
    with open_services(settings) as services:
        return services.stores.regions.get_region(region_id)


def memory_mb(pid: int) -> tuple[float, float]:
    """(RSS, PSS) of a process, MB."""
    rss = pss = math.nan
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss = int(line.split()[1]) / 1024
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
        if line.startswith("Pss:"):
            pss = int(line.split()[1]) / 1024
    return rss, pss


def frames(count: int, tiling: Tiling, seed: int) -> list[tuple[dict[str, str], bytes, tuple[float, float]]]:
    """(form fields, JPEG, truth x/y) of frames from the 2020 image at random places of a region's copies."""
    image, transform = load_rgb(FRAMES_FROM)
    rng = np.random.default_rng(seed)
    t = tiling.transform
    tile_w_m, tile_h_m = tiling.tile_w * t.a, tiling.tile_h * -t.e
    out = []
    for _ in range(count):
        x = float(rng.uniform(t.c + MARGIN_M, t.c + tile_w_m - MARGIN_M))
        y = float(rng.uniform(t.f - tile_h_m + MARGIN_M, t.f - MARGIN_M))
        pose = Pose(0.0, x, y, float(rng.uniform(*ALTITUDES)), float(rng.uniform(0, 360)))
        rgb = render_frame(image, transform, pose, Camera(), rng)
        jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()
        i, j = int(rng.integers(tiling.copies_x)), int(rng.integers(tiling.copies_y))
        dx, dy = tiling.offset_m(i, j)
        lon, lat = to_wgs84(tiling.crs, [x + dx], [y + dy])
        form = {"altitude_m": f"{pose.altitude_m:.1f}", "heading_deg": f"{pose.heading_deg:.1f}", "hfov_deg": "60",
                "prior_lat": f"{float(lat[0]):.7f}", "prior_lon": f"{float(lon[0]):.7f}", "prior_radius_m": "300"}
        out.append((form, jpeg, (x + dx, y + dy)))
    return out


@dataclass
class Measured:
    """Memory of one server (RSS, PSS in MB) at three moments, and what its one-shots answered."""

    idle: tuple[float, float]
    first: tuple[float, float]
    loaded: tuple[float, float]
    statuses: list[str]
    errors: list[float]
    ms: list[float]


def measure(data: Path, region_id: str, port: int, shots: list[tuple[dict[str, str], bytes, tuple[float, float]]],
            blind: int) -> Measured:
    """Start `vnps serve`, read its memory when ready, after the first one-shot and after all of them."""
    env = os.environ | {"VNPS_DATA_DIR": str(data), "VNPS_AUTH": "false", "PYTHONPATH": str(REPO)}
    base = f"http://127.0.0.1:{port}"
    with (data / f"server-{port}.log").open("wb") as log:
        server = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--no-worker", "--host", "127.0.0.1",
                                   "--port", str(port)], cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while not _ready(base):
            if time.monotonic() > deadline or server.poll() is not None:
                raise SystemExit("the server did not become ready (see its log in the data directory)")
            time.sleep(0.5)
        idle = memory_mb(server.pid)
        errors: list[float] = []
        statuses: list[str] = []
        ms: list[float] = []
        first: tuple[float, float] | None = None
        with httpx.Client(base_url=base, timeout=600) as client:
            for k, (form, jpeg, truth) in enumerate(shots):
                fields = {"region_id": region_id, **form}
                if k >= len(shots) - blind:  # the whole-region search: no prior
                    fields = {key: v for key, v in fields.items() if not key.startswith("prior")}
                r = client.post("/v1/localize", data=fields, files={"image": ("f.jpg", jpeg, "image/jpeg")})
                r.raise_for_status()
                fix = r.json()
                statuses.append(fix["status"])
                ms.append(float(fix["timing_ms"]["total"]))
                if fix["x"] is not None:
                    errors.append(math.hypot(fix["x"] - truth[0], fix["y"] - truth[1]))
                if first is None:
                    first = memory_mb(server.pid)
        loaded = memory_mb(server.pid)
    finally:
        server.terminate()
        server.wait(30)
    return Measured(idle, first or loaded, loaded, statuses, errors, ms)


def _ready(base: str) -> bool:
    try:
        return httpx.get(f"{base}/readyz", timeout=5).status_code == 200
    except httpx.HTTPError:
        return False


def _line(name: str, m: Measured) -> str:
    errs = np.array(m.errors, float)
    return (f"{name}: RSS / PSS idle {m.idle[0]:.0f} / {m.idle[1]:.0f} MB, after 1 one-shot {m.first[0]:.0f} / "
            f"{m.first[1]:.0f} MB, after {len(m.statuses)} {m.loaded[0]:.0f} / {m.loaded[1]:.0f} MB; "
            f"{m.statuses.count('ok')} ok, {int(np.sum(errs < 25.0))} within 25 m of the copy they were shot on, "
            f"p50 {float(np.median(m.ms)):.0f} ms")


def growth_per_pixel(tiling: Tiling, cells: int, n_lists: int) -> dict[str, float]:
    """Bytes the API holds per region that grow with its size, at this size (the rest is fixed)."""
    bucket = 256
    return {
        "feature bucket index (8 B per 256 x 256 px bucket)": 8.0 * math.ceil(tiling.width / bucket)
        * math.ceil(tiling.height / bucket),
        "IVF centroids (512 B per list, lists ~ sqrt(cells))": 512.0 * n_lists,
        "COG tile index (16 B per 512 x 512 px tile, overviews a third more)": 16.0 * 4 / 3
        * math.ceil(tiling.width / 512) * math.ceil(tiling.height / 512),
        "cell arrays (none above cell_arrays_max_mb)": 0.0 if cells * CELL_BYTES > 64 * 2**20 else cells * CELL_BYTES,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pixels", type=float, default=1e9)
    parser.add_argument("--frames", type=int, default=12, help="one-shots per region (the last --blind without prior)")
    parser.add_argument("--blind", type=int, default=2)
    parser.add_argument("--port", type=int, default=8797)
    parser.add_argument("--work", type=Path, default=None,
                        help="data directory, kept (and measured again without rebuilding on a second run); "
                             "default: a temporary one, removed")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="vnps-memory-") as tmp:
        data = args.work or Path(tmp)
        data.mkdir(parents=True, exist_ok=True)
        settings = Settings(data_dir=data)
        built = data / "bench-regions.json"  # a --work directory built before is measured again as it is
        if built.exists():
            ids = json.loads(built.read_text())
            sample_id, large_id = ids["sample"], ids["large"]
            sample_tif = Path(str(region_of(settings, sample_id).raster_path))
            stride_px = round(float(ids["stride_m"]) / float(ids["gsd_m"]))
            tiling = Tiling(sample_tif, stride_px, float(ids["pixels"]))
        else:
            sample_id = ingest_sample(data)
            large_id, tiling = build_large(settings, sample_id, args.pixels)
            region = region_of(settings, sample_id)
            built.write_text(json.dumps({"sample": sample_id, "large": large_id, "pixels": args.pixels,
                                         "stride_m": region.stride_m, "gsd_m": region.gsd_m}))
        sample_region = region_of(settings, sample_id)
        large_cells = region_of(settings, large_id).cells
        single = Tiling(Path(str(sample_region.raster_path)), tiling.stride_px, 1.0)
        sample = measure(data, sample_id, args.port, frames(args.frames, single, 1), args.blind)
        large = measure(data, large_id, args.port + 1, frames(args.frames, tiling, 2), args.blind)
    px = tiling.width * tiling.height
    print(_line(f"sample region ({single.tile.shape[2]} x {single.tile.shape[1]} px cropped to whole strides, "
                f"{sample_region.cells} cells)", sample))
    print(_line(f"large region ({px:.3e} px, {large_cells} cells)", large))
    diff_rss = large.loaded[0] - sample.loaded[0]
    diff_pss = large.loaded[1] - sample.loaded[1]
    print(f"difference after the one-shots: RSS {diff_rss:+.0f} MB, PSS {diff_pss:+.0f} MB (goal: within 100 MB)")
    growing = growth_per_pixel(tiling, large_cells, list_count(large_cells))
    for what, nbytes in growing.items():
        print(f"  grows with the region: {what}: {nbytes / 2**20:.2f} MB at {px:.2e} px")
    total = sum(growing.values()) / 2**20
    scale = 1e10 / px
    # lists ~ sqrt(cells): the centroids grow as the square root, the bucket index linearly
    linear = growing["feature bucket index (8 B per 256 x 256 px bucket)"] + growing[
        "COG tile index (16 B per 512 x 512 px tile, overviews a third more)"]
    extra = (linear * (scale - 1)
             + growing["IVF centroids (512 B per list, lists ~ sqrt(cells))"] * (math.sqrt(scale) - 1)) / 2**20
    print(f"extrapolation to 1e10 px: the same fixed caches (raster blocks, sqlite, encoders) plus {total:.1f} -> "
          f"{total + extra:.1f} MB of size-proportional state: RSS about {large.loaded[0] + extra:.0f} MB, "
          f"{diff_rss + extra:+.0f} MB over the sample region")
    return 0


if __name__ == "__main__":
    sys.exit(main())
