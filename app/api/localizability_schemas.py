"""The body of `POST /v1/regions/{id}/assess`: a GeoJSON LineString and the altitudes to fly it at."""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, Field, model_validator

MAX_VERTICES = 1000
MIN_ALTITUDE_M, MAX_ALTITUDE_M = 1.0, 10_000.0

Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]  # a JSON number: no bool, string, NaN
Altitude = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=MIN_ALTITUDE_M, le=MAX_ALTITUDE_M)]


class LineString(BaseModel):
    """A GeoJSON LineString in WGS84: [lon, lat] positions (a third number, GeoJSON's elevation, is ignored)."""

    model_config = {"extra": "ignore"}  # GeoJSON allows members such as "bbox"

    type: Literal["LineString"]
    coordinates: list[Annotated[list[Number], Field(min_length=2, max_length=3)]] = Field(
        min_length=2, max_length=MAX_VERTICES)

    @model_validator(mode="after")
    def _in_range(self) -> LineString:
        for i, position in enumerate(self.coordinates):
            if not (-180 <= position[0] <= 180 and -90 <= position[1] <= 90):
                raise ValueError(f"position {i} must have -180 <= lon <= 180 and -90 <= lat <= 90")
        return self


class AssessRequest(BaseModel):
    """A planned route and its altitude above ground: one for the whole route, or one per vertex; neither:
    the localizability map's reference altitude."""

    model_config = {"extra": "forbid"}

    route: LineString
    altitude_m: Altitude | None = Field(None, description="metres above ground along the whole route")
    altitudes_m: list[Altitude] | None = Field(None, max_length=MAX_VERTICES,
                                               description="metres above ground at each vertex of the route")

    @model_validator(mode="after")
    def _altitudes(self) -> AssessRequest:
        if self.altitude_m is not None and self.altitudes_m is not None:
            raise ValueError("give altitude_m or altitudes_m, not both")
        if self.altitudes_m is not None and len(self.altitudes_m) != len(self.route.coordinates):
            raise ValueError("altitudes_m needs one altitude per vertex of the route")
        return self

    def vertices(self) -> tuple[np.ndarray, np.ndarray | None]:
        """(N x 2 lon/lat, N altitudes or None when none was given)."""
        lonlat = np.array([[p[0], p[1]] for p in self.route.coordinates], np.float64)
        if self.altitudes_m is not None:
            return lonlat, np.array(self.altitudes_m, np.float64)
        if self.altitude_m is not None:
            return lonlat, np.full(len(lonlat), self.altitude_m)
        return lonlat, None


class MeasureRequest(BaseModel):
    """The body of `POST /v1/regions/{id}/localizability`: other maps (dates) of the region to measure it with."""

    model_config = {"extra": "forbid"}

    sources: list[Annotated[str, Field(min_length=1, max_length=4096)]] = Field(
        min_length=1, max_length=16, description="other maps (dates) of the region, paths inside VNPS_IMPORT_DIR")
    frames: int = Field(1, ge=1, le=8, description="frames rendered per cell and date")
    step: int = Field(1, ge=1, le=3, description="measure every STEP-th row and column of cells")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="random seed of the frames' poses")

    @model_validator(mode="before")
    @classmethod
    def _json_numbers(cls, data: Any) -> Any:
        """Each number a JSON number: no "2" for 2 and no true for 1 (2.0 is 2, as JSON Schema's integer allows)."""
        if isinstance(data, dict):
            for name in ("frames", "step", "seed"):
                value = data.get(name)
                if name in data and (isinstance(value, bool) or not isinstance(value, int | float)):
                    raise ValueError(f"{name} must be a number")
        return data
