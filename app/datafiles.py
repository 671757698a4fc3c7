"""Where everything of the service lives on disk under its data directory, and how region files go away.

```
DATA_DIR/vnps.db                          the database (SQLite + sqlite-vec)
DATA_DIR/uploads/                         uploaded GeoTIFFs until their ingestion job ends
DATA_DIR/rasters/REGION/gGENERATION.tif   working rasters (one per published or pending generation)
DATA_DIR/rasters/REGION/gGENERATION.features.npz   that generation's map features (keypoints)
DATA_DIR/models/REGION/JOB/               encoder pairs written by adaptation jobs
DATA_DIR/scratch/JOB/                     a running job's resumable state (checkpoints, partial vectors)
```
"""

from __future__ import annotations

import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class DataFiles:
    """The on-disk layout of one data directory."""

    root: Path

    @property
    def db(self) -> Path:
        return self.root / "vnps.db"

    @property
    def uploads(self) -> Path:
        return self.root / "uploads"

    @property
    def rasters(self) -> Path:
        return self.root / "rasters"

    @property
    def models(self) -> Path:
        """Adapted encoder pairs, one folder per region and adaptation job."""
        return self.root / "models"

    def region_rasters(self, region_id: str) -> Path:
        return self.rasters / region_id

    def raster(self, region_id: str, generation: int) -> Path:
        """Where a generation's working raster lives."""
        return self.region_rasters(region_id) / f"g{generation}.tif"

    def region_models(self, region_id: str) -> Path:
        return self.models / region_id

    def model(self, region_id: str, job_id: str) -> Path:
        """Where an adaptation job writes its encoder pair."""
        return self.region_models(region_id) / job_id

    def scratch(self, job_id: str) -> Path:
        """Checkpoints and partial cell vectors of a running job."""
        return self.root / "scratch" / job_id

    def is_upload(self, path: Path) -> bool:
        """Whether `path` is one of the service's own uploaded files (never an operator's import)."""
        return path.resolve().is_relative_to(self.uploads.resolve())

    def remove_job(self, job_id: str) -> None:
        """Remove a job's scratch."""
        shutil.rmtree(self.scratch(job_id), ignore_errors=True)

    def remove_region(self, region_id: str, job_ids: Iterable[str] = (), uploads: Iterable[Path] = ()) -> None:
        """Remove everything a deleted region had on disk: working rasters, adapted encoders, the scratch
        of `job_ids` and the uploaded sources in `uploads` (only files inside the uploads folder)."""
        shutil.rmtree(self.region_rasters(region_id), ignore_errors=True)
        shutil.rmtree(self.region_models(region_id), ignore_errors=True)
        for job_id in job_ids:
            self.remove_job(job_id)
        for path in uploads:
            if self.is_upload(path):
                path.unlink(missing_ok=True)


def features_path(raster_path: Path) -> Path:
    """Where a generation's map features live: beside its working raster."""
    return raster_path.with_name(raster_path.stem + ".features.npz")
