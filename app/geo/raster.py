"""Opening operator GeoTIFFs and turning them into the region's working raster (an RGB COG)."""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
import rasterio.shutil
from rasterio.crs import CRS
from rasterio.enums import ColorInterp, MaskFlags, Resampling
from rasterio.errors import NotGeoreferencedWarning, RasterioIOError
from rasterio.transform import Affine, array_bounds
from rasterio.vrt import WarpedVRT
from rasterio.warp import calculate_default_transform, transform_bounds
from rasterio.windows import Window

from app.errors import BadRaster, TooLarge
from app.geo.blocks import Stretch, band_stretch, sampled_stretch, write_rgba_blocks
from app.geo.grid import WGS84, utm_crs
from app.geo.sources import open_submitted, scrub
from app.store.models import Bounds


@dataclass(frozen=True)
class SourceInfo:
    """What ingestion needs to know about an uploaded raster before warping it."""

    crs: CRS
    working_crs: CRS
    native_gsd_m: float
    width: int
    height: int
    count: int


@dataclass(frozen=True)
class WorkingRaster:
    """A working raster on disk: north-up RGB + alpha in a metric CRS."""

    path: Path
    crs: CRS
    transform: Affine
    width: int
    height: int
    bounds_wgs84: Bounds
    valid_fraction: float


def _is_metric(crs: CRS) -> bool:
    """Projected in metres that are ground metres: Mercator's "metres" grow with latitude (x1.47 at 47 deg)."""
    if not (crs.is_projected and crs.linear_units_factor[1] == 1.0):
        return False
    wkt = crs.to_wkt().lower()
    return "mercator" not in wkt.replace("transverse_mercator", "").replace("transverse mercator", "")


def inspect_source(path: Path) -> SourceInfo:
    """Validate an operator raster and pick its working CRS; raises BadRaster with the reason.

    Only a self-contained GeoTIFF (or COG) is accepted (`app.geo.sources`).
    """
    try:
        with warnings.catch_warnings():
            # the georeferencing is checked below and refused with a reason; GDAL's warning says less
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            with open_submitted(path) as ds:
                if ds.width == 0 or ds.height == 0 or ds.count == 0:
                    raise BadRaster("the raster is empty (no pixels or no bands)")
                if ds.crs is None:
                    raise BadRaster("the raster has no CRS; a georeferenced GeoTIFF is needed")
                if ds.transform == Affine.identity() and not ds.gcps[0]:
                    raise BadRaster("the raster has no geotransform; a georeferenced GeoTIFF is needed")
                crs = ds.crs
                if _is_metric(crs):
                    working = crs
                else:
                    w, s, e, n = transform_bounds(crs, WGS84, *ds.bounds)
                    working = utm_crs((w + e) / 2.0, (s + n) / 2.0)
                dst_transform, _, _ = calculate_default_transform(crs, working, ds.width, ds.height, *ds.bounds)
                info = SourceInfo(crs, working, abs(dst_transform.a), ds.width, ds.height, ds.count)
                _check_last_block(ds, path)
    except RasterioIOError as exc:
        raise BadRaster(f"not a readable raster: {scrub(str(exc), path)}") from exc
    return info


def _check_last_block(ds: rasterio.DatasetReader, path: Path) -> None:
    """Read the last pixel of the last band: a truncated file fails here (cheaply, before any job)."""
    try:
        ds.read(ds.count, window=Window(ds.width - 1, ds.height - 1, 1, 1))
    except RasterioIOError as exc:
        raise BadRaster(f"the raster could not be read (corrupt or truncated?): {scrub(str(exc), path)}") from exc


def working_size(path: Path, info: SourceInfo, gsd_m: float, max_pixels: int) -> tuple[Affine, int, int]:
    """Transform, width and height of the working raster at `gsd_m`; TooLarge past `max_pixels`."""
    with open_submitted(path) as ds:
        transform, width, height = calculate_default_transform(
            ds.crs, info.working_crs, ds.width, ds.height, *ds.bounds, resolution=gsd_m
        )
    if width * height > max_pixels:
        raise TooLarge(
            f"the working raster would be {width} x {height} px at {gsd_m:g} m/px, over the limit of "
            f"{max_pixels} px; give a coarser gsd_m or raise VNPS_MAX_RASTER_PIXELS"
        )
    return transform, width, height


def _has_internal_mask(ds: rasterio.DatasetReader) -> bool:
    """A per-dataset mask that is neither nodata nor alpha: the warp drops it unless it adds an alpha band."""
    flags = ds.mask_flag_enums[0]
    return MaskFlags.per_dataset in flags and MaskFlags.alpha not in flags and MaskFlags.nodata not in flags


def _rgb_bands(ds: rasterio.DatasetReader) -> list[int]:
    """1-based band indexes to read as R, G, B."""
    interp = list(ds.colorinterp)
    colour = [ColorInterp.red, ColorInterp.green, ColorInterp.blue]
    if all(c in interp for c in colour):
        return [interp.index(c) + 1 for c in colour]
    data = [i + 1 for i, c in enumerate(interp) if c != ColorInterp.alpha] or [1]
    return data[:3] if len(data) >= 3 else [data[0]] * 3


def _to_uint8(data: np.ndarray, valid: np.ndarray, stretch: Stretch | None = None) -> np.ndarray:
    """Stretch each band to 0..255 unless it is already uint8: by `stretch` (lo, hi per band) when given,
    else by the 2-98 percentiles of the valid pixels of `data`."""
    if data.dtype == np.uint8:
        return data
    stretch = stretch if stretch is not None else band_stretch(data, valid)
    out = np.zeros(data.shape, np.uint8)
    for i, band in enumerate(data):
        if stretch[i] is None:
            continue
        lo, hi = stretch[i]  # type: ignore[misc]
        scale = 255.0 / max(float(hi - lo), 1e-9)
        out[i] = np.clip((np.nan_to_num(band, nan=lo) - lo) * scale, 0, 255).astype(np.uint8)
    return out


def build_working_raster(src: Path, out: Path, gsd_m: float, max_pixels: int) -> WorkingRaster:
    """Warp `src` to its working CRS at `gsd_m` into an RGBA Cloud-Optimized GeoTIFF at `out`.

    The warp runs block by block (memory bounded by `BLOCK_PX`, not by the raster); the file appears at
    `out` only when complete (written beside it, then renamed). I/O errors (a full disk) raise OSError.
    """
    info = inspect_source(src)
    transform, width, height = working_size(src, info, gsd_m, max_pixels)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = out.with_name(out.name + ".blocks")
    tmp = out.with_name(out.name + ".partial")
    try:
        with open_submitted(src) as ds:
            nodata_is_nan = ds.nodata is not None and math.isnan(ds.nodata)
            downsampling = gsd_m > info.native_gsd_m * 1.01
            with WarpedVRT(
                ds, crs=info.working_crs, transform=transform, width=width, height=height,
                resampling=Resampling.average if downsampling else Resampling.bilinear,
                add_alpha=_has_internal_mask(ds),
            ) as vrt:
                bands = _rgb_bands(ds)
                floats = nodata_is_nan or np.dtype(vrt.dtypes[bands[0] - 1]).kind == "f"
                stretch = None if vrt.dtypes[bands[0] - 1] == "uint8" else sampled_stretch(vrt, bands, floats)

                def block(window: Window) -> tuple[np.ndarray, np.ndarray]:
                    data = vrt.read(bands, window=window)
                    valid = vrt.dataset_mask(window=window) > 0
                    if floats:
                        valid &= np.isfinite(data).all(axis=0)
                    rgb = _to_uint8(data, valid, stretch)
                    rgb[:, ~valid] = 0
                    return rgb, valid

                valid_fraction = write_rgba_blocks(staging, block, info.working_crs, transform, width, height)
        if valid_fraction == 0.0:
            raise BadRaster("the raster holds no valid pixels (all nodata)")
        with rasterio.open(staging) as staged:
            rasterio.shutil.copy(staged, tmp, driver="COG", compress="DEFLATE", overviews="AUTO")
        os.replace(tmp, out)
    except RasterioIOError as exc:
        raise BadRaster(f"the raster could not be read (corrupt or truncated?): {scrub(str(exc), src)}") from exc
    finally:
        staging.unlink(missing_ok=True)
        tmp.unlink(missing_ok=True)
    w, s, e, n = transform_bounds(info.working_crs, WGS84, *array_bounds(height, width, transform))
    return WorkingRaster(out, info.working_crs, transform, width, height, Bounds(w, s, e, n), valid_fraction)


def read_onto_grid(
    src: Path, crs: CRS, transform: Affine, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Another map of the same area resampled onto a working raster's pixel grid, converted like an
    ingestion (RGB bands, uint8 stretch, nodata and masks): (H x W x 3 uint8, H x W bool valid)."""
    inspect_source(src)  # the same checks and messages as an upload
    try:
        with open_submitted(src) as ds:
            # without a nodata value only an alpha band marks the grid's pixels outside this map
            with WarpedVRT(ds, crs=crs, transform=transform, width=width, height=height,
                           resampling=Resampling.bilinear, add_alpha=ds.nodata is None) as vrt:
                data = vrt.read(_rgb_bands(ds))
                valid = vrt.dataset_mask() > 0
    except RasterioIOError as exc:
        raise BadRaster(f"{src.name} could not be read (corrupt or truncated?): {scrub(str(exc), src)}") from exc
    if data.dtype.kind == "f":
        valid &= np.isfinite(data).all(axis=0)
    if not valid.any():
        raise BadRaster(f"{src.name} does not overlap the region's map")
    rgb = _to_uint8(data, valid)
    rgb[:, ~valid] = 0
    return np.ascontiguousarray(rgb.transpose(1, 2, 0)), valid


def read_working_raster(path: Path) -> tuple[np.ndarray, np.ndarray, Affine, CRS]:
    """The whole working raster as (H x W x 3 uint8 RGB, H x W bool valid, transform, crs)."""
    with rasterio.open(path) as ds:
        rgba = ds.read()
        return np.ascontiguousarray(rgba[:3].transpose(1, 2, 0)), rgba[3] > 0, ds.transform, ds.crs


def raster_georeferencing(path: Path) -> tuple[Affine, CRS]:
    """The transform and CRS of a raster on disk (no pixels read)."""
    with rasterio.open(path) as ds:
        return ds.transform, ds.crs
