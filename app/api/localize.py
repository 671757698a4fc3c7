"""One-shot localization of a single image."""

from __future__ import annotations

import time

from fastapi import APIRouter, Request

from app.api.deps import ServicesDep, StationDep
from app.api.errors import status_of
from app.api.forms import LocalizeForm, parse_fields, prior_of
from app.api.frames import decode_frame, run_frame_work, work_gate
from app.api.multipart import read_form
from app.api.openapi import AUTHED, BODY, errors, form_body
from app.api.schemas import FixPublic
from app.errors import InvalidInput, VNPSError
from app.localize.frame import Telemetry

router = APIRouter(prefix="/v1", tags=["localize"], dependencies=[StationDep])


@router.post("/localize", response_model=FixPublic, responses=errors(*AUTHED, *BODY, 404, 409, 503),
             openapi_extra=form_body(LocalizeForm, "image", True, "the frame: JPEG, PNG or TIFF"))
async def localize(request: Request, services: ServicesDep) -> FixPublic:
    """Locate one image in a ready region (without `region_id`: in the ready regions the prior reaches, or every
    ready one, up to VNPS_MAX_SEARCH_REGIONS; the fix's `region_id` says which).

    The image's size is read from its header and refused (413) past VNPS_MAX_IMAGE_PIXELS or the memory
    ceiling before it is decoded; the work stops when the client goes away."""
    metrics = request.app.state.metrics
    received_usec = time.time_ns() // 1000
    try:
        form = await read_form(request, "image", int(services.settings.max_image_mb * 2**20))
        fields = parse_fields(LocalizeForm, form.fields)
        if form.filename is None:
            raise InvalidInput("image: Field required")
        prior = prior_of(fields.prior_lat, fields.prior_lon, fields.prior_radius_m)
        telemetry = Telemetry(altitude_m=fields.altitude_m, heading_deg=fields.heading_deg,
                              hfov_deg=fields.hfov_deg, altitude_msl_m=fields.altitude_msl_m,
                              time_usec=fields.time_usec if fields.time_usec is not None else received_usec,
                              roll_deg=fields.roll_deg, pitch_deg=fields.pitch_deg, tilt_sigma_deg=fields.tilt_sigma_deg,
                              ).validate(default_hfov_deg=services.settings.default_hfov_deg)
        yaw_offset = fields.camera_yaw_offset_deg
        data, region_id = form.data or b"", fields.region_id

        def run() -> FixPublic:  # the engine reads the region once (404, then a bad image 422, then 409)
            fix = services.engine.localize(region_id, lambda: decode_frame(services, data), telemetry, prior,
                                           yaw_offset)
            return FixPublic.of(fix)

        answer = await run_frame_work(work_gate(request.app), run, gone=request.is_disconnected)
    except VNPSError as exc:
        metrics.oneshots.labels(status_of(exc)[1]).inc()
        raise
    metrics.oneshots.labels(answer.status).inc()
    metrics.stage_times("oneshot", answer.timing_ms)
    return answer
