"""One-shot localization of a single image."""

from __future__ import annotations

import time
from typing import Annotated

from fastapi import APIRouter, File, Form, UploadFile
from fastapi.concurrency import run_in_threadpool

from app.api.deps import ServicesDep, StationDep
from app.api.schemas import FixPublic
from app.api.uploads import read_upload
from app.errors import InvalidInput
from app.localize.engine import Prior
from app.localize.frame import MAX_TIME_USEC, Telemetry, decode_image

router = APIRouter(prefix="/v1", tags=["localize"], dependencies=[StationDep])


@router.post("/localize", response_model=FixPublic)
async def localize(
    services: ServicesDep,
    image: Annotated[UploadFile, File(description="JPEG, PNG or TIFF")],
    region_id: Annotated[str, Form()],
    altitude_m: Annotated[float | None, Form(description="camera height above ground, metres")] = None,
    heading_deg: Annotated[float | None, Form(description="bearing the image top faces, clockwise from north")] = None,
    hfov_deg: Annotated[float | None, Form(description="horizontal field of view across the width")] = None,
    prior_lat: Annotated[float | None, Form(ge=-90, le=90)] = None,
    prior_lon: Annotated[float | None, Form(ge=-180, le=180)] = None,
    prior_radius_m: Annotated[float | None, Form(gt=0)] = None,
    time_usec: Annotated[int | None, Form(ge=0, le=MAX_TIME_USEC, description=(
        "capture time, microseconds since the Unix epoch (UTC); default: when the request arrived"))] = None,
    altitude_msl_m: Annotated[float | None, Form(description="altitude above mean sea level, passed through")] = None,
    camera_yaw_offset_deg: Annotated[float, Form(ge=-360, le=360, description=(
        "camera yaw from the vehicle's nose, clockwise: yaw_deg = heading_deg - this"))] = 0.0,
) -> FixPublic:
    """Locate one image in a ready region."""
    received_usec = time.time_ns() // 1000
    data = await read_upload(image, int(services.settings.max_image_mb * 2**20))
    given = [v is not None for v in (prior_lat, prior_lon, prior_radius_m)]
    if any(given) and not all(given):
        raise InvalidInput("a prior needs all of prior_lat, prior_lon and prior_radius_m")
    prior = Prior(prior_lat, prior_lon, prior_radius_m) if all(given) else None  # type: ignore[arg-type]
    telemetry = Telemetry(altitude_m=altitude_m, heading_deg=heading_deg, hfov_deg=hfov_deg,
                          altitude_msl_m=altitude_msl_m,
                          time_usec=time_usec if time_usec is not None else received_usec).validate()

    def run() -> FixPublic:  # the engine reads the region once (404 / 409 before the image is decoded)
        fix = services.engine.localize(region_id, lambda: decode_image(data), telemetry, prior, camera_yaw_offset_deg)
        return FixPublic.of(fix)

    return await run_in_threadpool(run)
