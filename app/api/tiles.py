"""Map tiles of a region's working raster, for the viewer (and any XYZ client).

Authentication: tiles need a station (or operator) key like every other read. Because an <img> cannot
send headers, the key may also be given as `?token=<key>` in the tile URL; the viewer does that.
Tiles change only when a region publishes a new ingestion generation: the ETag names the generation,
clients revalidate with If-None-Match (304), and the viewer adds `?g=<generation>` to bust its cache.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request, Response

from app.api.deps import Services, ServicesDep, TileKeyDep
from app.api.openapi import AUTHED, errors
from app.errors import NotFound, NotReady
from app.geo.raster_store import RasterStore
from app.geo.tiles import TileRenderer, tile_overlaps, valid_tile, zoom_range
from app.store.models import Bounds, Region

router = APIRouter(prefix="/v1/regions", tags=["tiles"], dependencies=[TileKeyDep])

CACHE_CONTROL = "public, max-age=300"
PNG_RESPONSES: dict[int | str, dict[str, Any]] = {
    **errors(*AUTHED, 404, 409),
    200: {"content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
          "description": "a 256 px RGBA PNG, transparent outside the data"},
    304: {"description": "not modified (If-None-Match matched the ETag)"},
}
PNG_RESPONSES[404] = {**PNG_RESPONSES[404], "description": "unknown region, or a tile outside its bounds or zoom range"}
PNG_RESPONSES[409] = {**PNG_RESPONSES[409], "description": "the region has no published imagery yet"}


def renderer(request: Request) -> TileRenderer:
    """The app's tile renderer and LRU cache, made on first use."""
    state = request.app.state
    if getattr(state, "tile_renderer", None) is None:
        state.tile_renderer = TileRenderer()
    return state.tile_renderer


def _published(services: Services, region_id: str) -> tuple[Region, Bounds, float, str]:
    """The region with its footprint, GSD and working raster; NotReady until a generation is published."""
    region = services.stores.regions.get_region(region_id)
    if region.state != "ready" or region.raster_path is None or region.bounds is None or region.gsd_m is None:
        raise NotReady(f"region {region_id!r} is {region.state}; it has no imagery to show yet")
    return region, region.bounds, region.gsd_m, RasterStore.of(services.settings).location(region)


def etag_of(region: Region) -> str:
    """The validator of every tile of the region's published generation."""
    return f'"{region.id}-g{region.generation}"'


def matches_etag(if_none_match: str | None, etag: str) -> bool:
    if not if_none_match:
        return False
    tags = {t.strip().removeprefix("W/") for t in if_none_match.split(",")}
    return "*" in tags or etag in tags


@router.get("/{region_id}/tiles/{z}/{x}/{y}.png", response_class=Response, responses=PNG_RESPONSES)
def get_tile(region_id: str, z: int, x: int, y: int, request: Request, services: ServicesDep) -> Response:
    """A Web Mercator XYZ tile of the region's imagery (`?token=` may carry the API key)."""
    region, bounds, gsd_m, raster = _published(services, region_id)
    low, high = zoom_range(gsd_m, bounds)
    if not low <= z <= high:
        raise NotFound(f"zoom {z} is outside the region's range {low}..{high}")
    if not valid_tile(z, x, y) or not tile_overlaps(bounds, z, x, y):
        raise NotFound(f"tile {z}/{x}/{y} is outside region {region_id!r}")
    etag = etag_of(region)
    headers = {"ETag": etag, "Cache-Control": CACHE_CONTROL}
    if matches_etag(request.headers.get("if-none-match"), etag):
        return Response(status_code=304, headers=headers)
    png = renderer(request).png((region.id, region.generation, z, x, y), raster, z, x, y)
    return Response(png, media_type="image/png", headers=headers)


@router.get("/{region_id}/tilejson.json", responses=errors(*AUTHED, 404, 409))
def get_tilejson(region_id: str, request: Request, services: ServicesDep) -> dict[str, Any]:
    """TileJSON 3.0 of the region's tiles: URL template (root-relative), zoom range, bounds, generation."""
    region, b, gsd_m, _ = _published(services, region_id)
    low, high = zoom_range(gsd_m, b)
    # a root-relative URL: right behind any proxy that serves the viewer and the API from one origin
    path = request.scope.get("root_path", "") + request.app.url_path_for(
        "get_tile", region_id=region.id, z="0", x="0", y="0")
    template = path.replace("/0/0/0.png", "/{z}/{x}/{y}.png") + f"?g={region.generation}"
    return {
        "tilejson": "3.0.0", "name": region.name, "tiles": [template], "minzoom": low, "maxzoom": high,
        "bounds": [b.west, b.south, b.east, b.north], "generation": region.generation, "tile_size": 256,
    }
