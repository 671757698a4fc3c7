"""The form fields of the routes that take files, validated like any request body."""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel, Field, ValidationError, field_validator

from app.api.schemas import PITCH_DOC, ROLL_DOC, TILT_SIGMA_DOC
from app.errors import InvalidInput
from app.geo.attitude import MAX_ANGLE_DEG
from app.localize.enrich import MAX_MAP_ACCURACY_M
from app.localize.frame import MAX_TILT_SIGMA_DEG, MAX_TIME_USEC
from app.localize.regions import Prior

M = TypeVar("M", bound=BaseModel)


class GridForm(BaseModel):
    """The optional grid fields shared by upload and re-ingest (none: the layout rule)."""

    model_config = {"extra": "ignore"}

    gsd_m: float | None = Field(None, gt=0, allow_inf_nan=False, description="working GSD, m/px (default: the layout rule)")
    cell_size_m: float | None = Field(None, gt=0, allow_inf_nan=False, description="grid cell side, metres")
    stride_m: float | None = Field(None, gt=0, allow_inf_nan=False, description="grid stride, metres")
    altitude_m_min: float | None = Field(None, gt=0, le=100_000, allow_inf_nan=False,
                                     description="lowest expected flight altitude, metres")
    altitude_m_max: float | None = Field(None, gt=0, le=100_000, allow_inf_nan=False,
                                     description="highest expected flight altitude, metres")
    ground_elevation_m: float | None = Field(None, ge=-500, le=9000, allow_inf_nan=False, description=(
        "elevation of the ground above mean sea level, m: fixes then carry altitude_msl_m"))
    map_accuracy_m: float | None = Field(None, ge=0, le=MAX_MAP_ACCURACY_M, allow_inf_nan=False, description=(
        "the map's own georeferencing error, m (95 % radius, CE95): added to every fix's uncertainty (default 0)"))
    source: str | None = Field(None, min_length=1, max_length=1024,
                               description="server-side path inside VNPS_IMPORT_DIR (instead of `file`)")

    @field_validator("source")
    @classmethod
    def _no_nul(cls, value: str | None) -> str | None:
        if value is not None and "\x00" in value:
            raise ValueError("must not contain a NUL character")
        return value

    def grid(self) -> dict[str, float | None]:
        return self.model_dump(exclude={"source", "name"})


class RegionForm(GridForm):
    """`POST /v1/regions`."""

    name: str = Field(min_length=1, max_length=200, pattern=r"^[^\x00]*$", description="the region's name")


class LocalizeForm(BaseModel):
    """`POST /v1/localize` (besides the image)."""

    model_config = {"extra": "ignore"}

    region_id: str | None = Field(None, min_length=1, max_length=64, description=(
        "a ready region; without it the ready regions the prior reaches (every ready one without a prior, at most "
        "VNPS_MAX_SEARCH_REGIONS) are searched and the best answer taken"))
    altitude_m: float | None = Field(None, allow_inf_nan=False, description="camera height above ground, metres")
    heading_deg: float | None = Field(None, allow_inf_nan=False,
                                      description="bearing the image top faces, clockwise from north")
    hfov_deg: float | None = Field(None, allow_inf_nan=False, description="horizontal field of view across the width")
    prior_lat: float | None = Field(None, ge=-90, le=90, allow_inf_nan=False)
    prior_lon: float | None = Field(None, ge=-180, le=180, allow_inf_nan=False)
    prior_radius_m: float | None = Field(None, gt=0, le=1e7, allow_inf_nan=False,
                                         description="search radius around the prior, metres")
    time_usec: int | None = Field(None, ge=0, le=MAX_TIME_USEC, description=(
        "capture time, microseconds since the Unix epoch (UTC); default: when the request arrived"))
    altitude_msl_m: float | None = Field(None, allow_inf_nan=False, description="altitude above mean sea level, "
                                                                                "passed through")
    camera_yaw_offset_deg: float = Field(0.0, ge=-360, le=360, allow_inf_nan=False, description=(
        "camera yaw from the vehicle's nose, clockwise: yaw_deg = heading_deg - this"))
    roll_deg: float | None = Field(None, ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG, allow_inf_nan=False,
                                   description=ROLL_DOC)
    pitch_deg: float | None = Field(None, ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG, allow_inf_nan=False,
                                    description=PITCH_DOC)
    tilt_sigma_deg: float | None = Field(None, gt=0, le=MAX_TILT_SIGMA_DEG, allow_inf_nan=False,
                                         description=TILT_SIGMA_DOC)


def parse_fields(model: type[M], fields: dict[str, str]) -> M:
    """The form's fields as `model` (empty optional values count as absent); InvalidInput with the first error."""
    given: dict[str, Any] = {}
    for name, value in fields.items():
        info = model.model_fields.get(name)
        if info is None:
            continue
        if value == "" and not info.is_required():
            continue
        given[name] = value
    try:
        return model.model_validate(given)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "form"
        raise InvalidInput(f"{where}: {first['msg']}") from exc


def prior_of(lat: float | None, lon: float | None, radius_m: float | None) -> Prior | None:
    """The prior of a request's three fields (all or none); InvalidInput for a partial or impossible one."""
    given = [v is not None for v in (lat, lon, radius_m)]
    if not any(given):
        return None
    if not all(given):
        raise InvalidInput("a prior needs all of prior_lat, prior_lon and prior_radius_m")
    prior = Prior(lat, lon, radius_m)  # type: ignore[arg-type]  # all three given
    prior.check()
    return prior
