"""Database rows to records, the same for both backends (a row is anything indexed by column name)."""

from __future__ import annotations

import json
from typing import Any

from app.store.models import Bounds, Cell, Job, Region

CELL_COLUMNS = "id, cell_row, cell_col, x, y, lat, lon, norm"  # a cells row, in the order cell_from reads it


def region_from(row: Any) -> Region:
    """A `regions` row as a Region."""
    bounds = None
    if row["west"] is not None:
        bounds = Bounds(row["west"], row["south"], row["east"], row["north"])
    return Region(
        id=row["id"], name=row["name"], state=row["state"], error=row["error"], crs=row["crs"],
        bounds=bounds, gsd_m=row["gsd_m"], cell_size_m=row["cell_size_m"], stride_m=row["stride_m"],
        cells=row["cells"], generation=row["generation"], raster_path=row["raster_path"],
        params=json.loads(row["params"]), created_at=row["created_at"], updated_at=row["updated_at"],
        model_dir=row["model_dir"], model_version=row["model_version"],
        ground_elevation_m=row["ground_elevation_m"],
    )


def job_from(row: Any) -> Job:
    """A `jobs` row as a Job."""
    return Job(
        id=row["id"], kind=row["kind"], region_id=row["region_id"], state=row["state"],
        progress=row["progress"], message=row["message"], error=row["error"], attempts=row["attempts"],
        worker_id=row["worker_id"], heartbeat_at=row["heartbeat_at"], params=json.loads(row["params"]),
        created_at=row["created_at"], updated_at=row["updated_at"],
        result=json.loads(row["result"]) if row["result"] else None,
    )


def cell_from(row: Any) -> Cell:
    """A row that starts with CELL_COLUMNS as a Cell."""
    return Cell(row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7])
