"""The localizability map of a region: GeoJSON of its cells, a tile layer, and route assessment."""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict
from typing import Any

import numpy as np
from fastapi import APIRouter, Query, Request, Response

from app.api.deps import OperatorDep, ServicesDep, StationDep, TileKeyDep
from app.api.localizability_schemas import AssessRequest, MeasureRequest
from app.api.openapi import AUTHED, BODY, errors
from app.api.schemas import JobPublic, RegionCreated, RegionPublic
from app.api.tiles import CACHE_CONTROL, PNG_RESPONSES, etag_of, matches_etag, renderer
from app.errors import InvalidInput, NotFound, TooLarge
from app.geo.tiles import tile_bounds_wgs84, tile_overlaps, valid_tile, zoom_range
from app.localize.context import region_grid
from app.localize.localizability_grid import ScoreGrid, colour_scale
from app.localize.route_assessment import assess_route
from app.services import Services
from app.store.models import Bounds, LocalizabilityMap, Region
from workers.localizability import altitude_range

router = APIRouter(prefix="/v1/regions", tags=["localizability"])

MAX_FEATURES = 20_000  # cells one GeoJSON answer may carry (give a bbox for more)
MAX_GRID_CELLS = 250_000  # cells a tile or an assessment may read
COLOUR_BY = "predicted_error_m"


def parse_bbox(bbox: str | None) -> Bounds | None:
    """`w,s,e,n` in WGS84 degrees: four finite numbers, w < e, s < n, inside -180..180 / -90..90."""
    if bbox is None:
        return None
    parts = bbox.split(",")
    if len(parts) != 4 or len(bbox) > 200:
        raise InvalidInput("bbox must be four numbers: west,south,east,north (WGS84 degrees)")
    try:
        w, s, e, n = (float(p) for p in parts)
    except ValueError as exc:
        raise InvalidInput("bbox must be four numbers: west,south,east,north (WGS84 degrees)") from exc
    if not all(math.isfinite(v) for v in (w, s, e, n)):
        raise InvalidInput("bbox values must be finite")
    if not (-180 <= w < e <= 180 and -90 <= s < n <= 90):
        raise InvalidInput("bbox needs -180 <= west < east <= 180 and -90 <= south < north <= 90")
    return Bounds(w, s, e, n)


def reference_properties(region: Region, loc: LocalizabilityMap) -> dict[str, Any]:
    """What the predictions are for, and how the tile layer colours them."""
    return {
        "region_id": region.id, "generation": loc.generation,
        "reference_altitude_m": loc.reference.altitude_m, "hfov_deg": loc.reference.hfov_deg,
        "model": loc.reference.model, "gsd_m": region.gsd_m, "cell_size_m": region.cell_size_m,
        "stride_m": region.stride_m, "colour_by": COLOUR_BY, "colour_scale": colour_scale(),
    }


@router.get("/{region_id}/localizability", dependencies=[StationDep], responses=errors(*AUTHED, 404, 409, 413, 422))
def get_localizability(
    region_id: str, services: ServicesDep,
    bbox: str | None = Query(None, max_length=200, examples=["-99.1,47.1,-99.0,47.2"],
                             description="west,south,east,north (WGS84 degrees): only the cells centred inside"),
) -> dict[str, Any]:
    """GeoJSON FeatureCollection: one Point per cell centre with row, col, predicted_error_m (95 % radius at
    the reference altitude and HFOV of the collection's properties) and p_unique."""
    box = parse_bbox(bbox)
    region = services.stores.regions.get_region(region_id)
    loc = services.stores.regions.localizability(region_id, box, MAX_FEATURES)
    if len(loc.cells) > MAX_FEATURES:
        raise TooLarge(f"more than {MAX_FEATURES} cells; ask for a smaller bbox")
    features = [{
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": [round(s.cell.lon, 7), round(s.cell.lat, 7)]},
        "properties": {"row": s.cell.row, "col": s.cell.col, "predicted_error_m": round(s.predicted_error_m, 1),
                       "p_unique": round(s.p_unique, 4)},
    } for s in loc.cells]
    return {"type": "FeatureCollection", "properties": reference_properties(region, loc), "features": features}


@router.post("/{region_id}/localizability", status_code=202, response_model=RegionCreated,
             dependencies=[OperatorDep], responses=errors(*AUTHED, *BODY, 403, 404, 409))
def measure_localizability(region_id: str, body: MeasureRequest, services: ServicesDep) -> RegionCreated:
    """Measure the region's localizability with other maps (dates) of it: a worker job renders frames from each
    over the cells, localizes them as one-shots, and replaces the published generation's predictions with what
    locked (see the README, "The localizability map")."""
    services.stores.regions.get_region(region_id)  # 404 before anything about the sources
    params = body.model_dump()
    params["sources"] = [str(services.import_path(source)) for source in body.sources]
    region, job = services.measure_localizability(region_id, params)
    return RegionCreated(region=RegionPublic.of(region, services.model_version(region)), job=JobPublic.of(job))


def _digest(text: str) -> str:
    return hashlib.sha1(text.encode()).hexdigest()[:10]


def score_grid(services: Services, region: Region, box: Bounds | None) -> tuple[ScoreGrid, LocalizabilityMap]:
    """The scores of the cells in `box` (all: None) laid on the region's grid (TooLarge past MAX_GRID_CELLS)."""
    loc = services.stores.regions.localizability(region.id, box, MAX_GRID_CELLS)
    if len(loc.cells) > MAX_GRID_CELLS:
        raise TooLarge(f"more than {MAX_GRID_CELLS} cells at once; zoom in or assess a shorter route")
    return ScoreGrid.of(region_grid(region), loc.cells), loc


def _padded(b: Bounds, metres: float) -> Bounds:
    dlat = metres / 111_320.0
    dlon = dlat / max(0.01, math.cos(math.radians((b.south + b.north) / 2)))
    return Bounds(max(-180.0, b.west - dlon), max(-90.0, b.south - dlat), min(180.0, b.east + dlon),
                  min(90.0, b.north + dlat))


@router.get("/{region_id}/localizability/{z}/{x}/{y}.png", response_class=Response, responses=PNG_RESPONSES,
            dependencies=[TileKeyDep])
def get_localizability_tile(region_id: str, z: int, x: int, y: int, request: Request,
                            services: ServicesDep) -> Response:
    """A Web Mercator tile of the predicted error on the documented colour scale (`?token=` may carry the key)."""
    region = services.stores.regions.get_region(region_id)
    head = services.stores.regions.localizability(region_id, None, 0)  # 409 without a published map
    bounds, gsd = region.bounds, region.gsd_m
    if bounds is None or gsd is None:
        raise NotFound(f"region {region_id!r} has no footprint")
    low, high = zoom_range(gsd, bounds)
    if not low <= z <= high:
        raise NotFound(f"zoom {z} is outside the region's range {low}..{high}")
    if not valid_tile(z, x, y) or not tile_overlaps(bounds, z, x, y):
        raise NotFound(f"tile {z}/{x}/{y} is outside region {region_id!r}")
    etag = etag_of(region).rstrip('"') + f'-loc-{_digest(head.reference.model)}"'  # a new measurement: new tiles
    headers = {"ETag": etag, "Cache-Control": CACHE_CONTROL}
    if matches_etag(request.headers.get("if-none-match"), etag):
        return Response(status_code=304, headers=headers)

    def render() -> Any:
        grid, _ = score_grid(services, region, _padded(tile_bounds_wgs84(z, x, y), float(region.cell_size_m or 0)))
        return grid.tile(z, x, y)

    png = renderer(request).cached(("loc", region.id, head.generation, head.reference.model, z, x, y), render)
    return Response(png, media_type="image/png", headers=headers)


@router.post("/{region_id}/assess", dependencies=[StationDep], responses=errors(*AUTHED, *BODY, 404, 409))
def assess(region_id: str, body: AssessRequest, services: ServicesDep) -> dict[str, Any]:
    """Predicted availability and error every stride along a planned route (GeoJSON LineString), and a summary."""
    region = services.stores.regions.get_region(region_id)
    lonlat, altitudes = body.vertices()
    lons, lats = lonlat[:, 0], lonlat[:, 1]
    box = _padded(Bounds(float(lons.min()), float(lats.min()), float(lons.max()), float(lats.max())),
                  float(region.cell_size_m or 0))
    b = region.bounds
    if b is not None and not (box.west < b.east and b.west < box.east and box.south < b.north and b.south < box.north):
        raise InvalidInput("the route does not cross the region's map")
    scores, loc = score_grid(services, region, box)
    if altitudes is None:
        altitudes = np.full(len(lonlat), loc.reference.altitude_m)
    low, high = altitude_range(region.params, services.settings)
    result = assess_route(scores, lonlat, altitudes, float(region.stride_m or 1.0), (low, high))
    if not any(s.inside for s in result.samples):
        raise InvalidInput("the route does not cross the region's map")
    return {
        "region_id": region.id,
        "reference": {**reference_properties(region, loc), "altitude_range_m": [low, high]},
        "spacing_m": round(result.spacing_m, 2),
        "summary": result.summary(),
        "samples": [asdict(s) for s in result.samples],
    }
