"""The rule that picks a region's working GSD, cell size and stride when the operator gives none."""

from __future__ import annotations

from dataclasses import dataclass

from app.errors import InvalidInput
from app.geo.camera import footprint_m

FRAME_PX_AT_MIN_ALTITUDE = 256  # working pixels across the smallest expected frame footprint


@dataclass(frozen=True)
class Layout:
    gsd_m: float
    cell_size_m: float
    stride_m: float


def choose_layout(
    native_gsd_m: float,
    *,
    gsd_m: float | None = None,
    cell_size_m: float | None = None,
    stride_m: float | None = None,
    altitude_m_min: float = 60.0,
    altitude_m_max: float = 150.0,
    hfov_deg: float = 60.0,
    cell_px_min: int = 64,
    stride_fraction: float = 0.25,
) -> Layout:
    """Working GSD, cell and stride in metres.

    - gsd: never finer than the map; no finer than needed for the smallest frame (at the lowest
      altitude) to span 256 working pixels: `max(native, footprint(alt_min) / 256)`.
    - cell: the smallest frame footprint, but at least `cell_px_min` working pixels.
    - stride: `stride_fraction` of the cell.
    """
    if altitude_m_min <= 0 or altitude_m_max < altitude_m_min:
        raise InvalidInput("altitudes must satisfy 0 < altitude_m_min <= altitude_m_max")
    for name, value in (("gsd_m", gsd_m), ("cell_size_m", cell_size_m), ("stride_m", stride_m)):
        if value is not None and value <= 0:
            raise InvalidInput(f"{name} must be positive, got {value}")
    smallest = footprint_m(altitude_m_min, hfov_deg)
    gsd = gsd_m if gsd_m is not None else max(native_gsd_m, smallest / FRAME_PX_AT_MIN_ALTITUDE)
    cell = cell_size_m if cell_size_m is not None else max(smallest, cell_px_min * gsd)
    stride = stride_m if stride_m is not None else cell * stride_fraction
    if cell < 8 * gsd:
        raise InvalidInput(f"cell_size_m {cell:g} spans fewer than 8 pixels at gsd_m {gsd:g}")
    if stride > cell:
        raise InvalidInput(f"stride_m {stride:g} is larger than cell_size_m {cell:g}")
    return Layout(gsd_m=gsd, cell_size_m=cell, stride_m=stride)
