"""Opening submitted map files safely: GeoTIFF/COG only, and nothing a file says can make GDAL read another
file or reach the network.

A submitted file (an upload, or a `source` inside VNPS_IMPORT_DIR) must be a local regular file that
starts with a TIFF signature, is opened by GDAL's GTiff driver alone, and consists of that one file: no VRT,
no `/vsi...` or URL paths, no subdataset syntax, no sidecar georeferencing (.tfw, .prj, .aux.xml) or masks
(.msk), no external overviews. GDAL runs with the options in `SAFE_GDAL` while such a file is open.
Storage locations the operator configures (the data directory) are not affected: this is about what a
submitted file can reference.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import rasterio
from rasterio.errors import RasterioIOError

from app.errors import BadRaster

# GDAL configuration while a submitted file is open (each option is documented in GDAL's config options)
SAFE_GDAL: dict[str, str] = {
    "GDAL_DISABLE_READDIR_ON_OPEN": "EMPTY_DIR",  # no directory listing: sidecar files are never found
    "GDAL_PAM_ENABLED": "NO",  # no .aux.xml read or written beside the file
    "GDAL_GEOREF_SOURCES": "INTERNAL",  # georeferencing only from the TIFF itself (no .tfw/.prj/.tab)
    "GDAL_VRT_ENABLE_PYTHON": "NO",  # should a VRT ever be opened: no Python pixel functions
    "GDAL_VRT_ENABLE_RAWRASTERBAND": "NO",  # ... and no raw bands naming other files
    "CPL_VSIL_CURL_ALLOWED_EXTENSIONS": ".vnps-no-remote-access",  # /vsicurl/ refuses every real name
    "GDAL_HTTP_MAX_RETRY": "0",
    "GDAL_HTTP_TIMEOUT": "1",
    "GDAL_HTTP_CONNECTTIMEOUT": "1",
}

TIFF_SIGNATURES = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")  # classic and BigTIFF, both byte orders
ALLOWED_DRIVERS = ("GTiff",)  # COGs are GeoTIFFs (GDAL reads them with GTiff)
REMOTE_PREFIXES = ("/vsi", "http:", "https:", "ftp:", "s3:", "gs:", "az:", "file:", "zip:", "tar:")


def _refuse(why: str) -> BadRaster:
    return BadRaster(f"{why}; a GeoTIFF (or COG) file is needed")


def check_submitted_file(path: Path) -> Path:
    """The absolute path of a submitted map file that may be opened; BadRaster otherwise.

    Checks, before GDAL sees the file: a plain local path (no `/vsi...`, URL or `DRIVER:` subdataset
    syntax), a regular file, and a TIFF signature in its first bytes (so a VRT, a JPEG2000 or any other
    format GDAL could open is never handed to it).
    """
    text = str(path)
    if "\x00" in text:
        raise _refuse("the path is not a file name")
    lowered = text.lower()
    if lowered.startswith(REMOTE_PREFIXES) or "/vsi" in lowered or "://" in lowered:
        raise _refuse("remote and virtual file systems are not accepted")
    absolute = Path(os.path.abspath(text))
    try:
        info = os.stat(absolute)
    except (OSError, ValueError) as exc:
        raise _refuse("the file cannot be read") from exc
    if not stat.S_ISREG(info.st_mode):
        raise _refuse("not a regular file")
    try:
        with open(absolute, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise _refuse("the file cannot be read") from exc
    if head not in TIFF_SIGNATURES:
        raise BadRaster("not a readable raster: only GeoTIFF (and COG) files are accepted, and this file is not a TIFF")
    return absolute


@contextmanager
def open_submitted(path: Path) -> Iterator[rasterio.DatasetReader]:
    """Open a submitted GeoTIFF with `SAFE_GDAL` in force; refuses anything but one self-contained TIFF."""
    absolute = check_submitted_file(path)
    with rasterio.Env(**SAFE_GDAL):
        try:
            ds = rasterio.open(str(absolute), driver=ALLOWED_DRIVERS[0])
        except RasterioIOError as exc:
            raise BadRaster(f"not a readable raster: {scrub(str(exc), absolute)}") from exc
        try:
            if ds.driver not in ALLOWED_DRIVERS:
                raise _refuse(f"the file was read as {ds.driver}")
            others = [f for f in ds.files if os.path.abspath(f) != str(absolute)]
            if others:
                raise _refuse("the file refers to other files (sidecar georeferencing, masks or overviews)")
            if ds.subdatasets:
                raise _refuse("the file holds subdatasets")
            yield ds
        finally:
            ds.close()


def scrub(message: str, path: Path) -> str:
    """`message` with the server-side path of a file replaced by its bare name."""
    return message.replace(str(path), path.name).replace(str(path.parent) + os.sep, "")
