"""Where working rasters are read from: the data directory, or an object-storage prefix (`VNPS_RASTER_URL`).

The location of a generation's working raster is derived from the service's settings and the region's id
and generation only, never from anything a client submitted. With an object-storage prefix, ingestion
and adaptation copy the finished COG there before they publish, and the engine and the tiles read it
through GDAL's `/vsis3/` (windows by HTTP range requests); the local copy and the map features stay in
the data directory.
"""

from __future__ import annotations

from pathlib import Path

import rasterio.shutil
from rasterio.errors import RasterioIOError

from app.config import Settings
from app.store.models import Region


def gdal_prefix(raster_url: str) -> str:
    """The GDAL virtual path of an s3:// prefix (`s3://b/p` -> `/vsis3/b/p`)."""
    return "/vsis3/" + raster_url.removeprefix("s3://").rstrip("/")


class RasterStore:
    """Working-raster locations under one prefix (`root`: a GDAL virtual path) or the data directory."""

    def __init__(self, root: str | None) -> None:
        self.root = root.rstrip("/") if root else None

    @classmethod
    def of(cls, settings: Settings) -> RasterStore:
        """The store the settings name (`VNPS_RASTER_URL`)."""
        return cls(gdal_prefix(settings.raster_url) if settings.raster_url else None)

    def remote(self, region_id: str, generation: int) -> str | None:
        """Where a generation's raster lives in object storage; None without a prefix."""
        if self.root is None:
            return None
        return f"{self.root}/{region_id}/g{generation}.tif"

    def location(self, region: Region) -> str:
        """Where the engine reads a published region's working raster."""
        return self.remote(region.id, region.generation) or str(region.raster_path)

    def upload(self, local: Path, region_id: str, generation: int) -> None:
        """Copy a finished working raster to object storage (nothing without a prefix)."""
        target = self.remote(region_id, generation)
        if target is not None:
            rasterio.shutil.copyfiles(str(local), target)

    def remove(self, region_id: str, generations: range) -> None:
        """Remove the object-storage copies of these generations, where they exist."""
        for generation in generations:
            target = self.remote(region_id, generation)
            if target is None:
                return
            try:
                if rasterio.shutil.exists(target):
                    rasterio.shutil.delete(target)
            except RasterioIOError:
                continue
