"""Pydantic models of the public API (request and response bodies)."""

from __future__ import annotations

from typing import Any, Literal, cast

from pydantic import BaseModel, Field, model_validator

from app.localize.enrich import map_accuracy_m
from app.localize.fix import Fix
from app.localize.frame import MAX_TIME_USEC
from app.store.models import Job, Region


class ErrorBody(BaseModel):
    """Every error answer: a message for people and a short code for programs."""

    model_config = {"json_schema_extra": {"examples": [{"detail": "region 'abc' does not exist", "code": "not_found"}]}}

    detail: str = Field(description="what went wrong, for people")
    code: str = Field(description="what went wrong, for programs: not_found, not_ready, conflict, too_large, "
                                  "bad_image, bad_raster, invalid_input, unauthorized, forbidden, busy, unavailable, "
                                  "bad_request, method_not_allowed, internal")


class BoundsPublic(BaseModel):
    west: float
    south: float
    east: float
    north: float


class RegionPublic(BaseModel):
    id: str
    name: str
    state: Literal["pending", "ingesting", "ready", "failed"]
    error: str | None
    crs: str | None
    bounds: BoundsPublic | None = Field(description="WGS84 west, south, east, north in degrees")
    gsd_m: float | None = Field(description="working ground sampling distance, metres per pixel")
    cell_size_m: float | None
    stride_m: float | None
    cells: int
    created_at: str
    updated_at: str
    altitude_m_min: float | None = None
    altitude_m_max: float | None = None
    adapted: bool = Field(False, description="its cells and frames use an encoder pair adapted to this region")
    model_version: str | None = Field(None, description="version of the encoder pair the region uses")
    ground_elevation_m: float | None = Field(None, description="ground above mean sea level, m (None: unknown)")
    map_accuracy_m: float = Field(0.0, description="the map's own georeferencing error, m (95 % radius), part of "
                                                   "every fix's uncertainty_m")

    @classmethod
    def of(cls, r: Region, model_version: str | None = None) -> RegionPublic:
        bounds = BoundsPublic(**vars(r.bounds)) if r.bounds else None
        return cls(
            id=r.id, name=r.name, state=r.state, error=r.error, crs=r.crs, bounds=bounds, gsd_m=r.gsd_m,
            cell_size_m=r.cell_size_m, stride_m=r.stride_m, cells=r.cells, created_at=r.created_at,
            updated_at=r.updated_at, altitude_m_min=r.params.get("altitude_m_min"),
            altitude_m_max=r.params.get("altitude_m_max"), adapted=r.model_dir is not None,
            model_version=model_version or r.model_version, ground_elevation_m=r.ground_elevation_m,
            map_accuracy_m=map_accuracy_m(r),
        )


class JobPublic(BaseModel):
    id: str
    kind: str
    region_id: str | None
    state: Literal["queued", "running", "succeeded", "failed"]
    progress: float = Field(ge=0.0, le=1.0)
    message: str | None
    error: str | None
    attempts: int
    created_at: str
    updated_at: str
    params: dict[str, Any] = Field(default_factory=dict, description="what the job was asked to do")
    result: dict[str, Any] | None = Field(None, description="what a finished job reports (adaptation figures)")

    @classmethod
    def of(cls, j: Job) -> JobPublic:
        params = {k: v for k, v in j.params.items() if k not in ("source", "keep_source", "sources")}  # no paths
        if "sources" in j.params:
            params["dates"] = len(j.params["sources"])
        return cls(
            id=j.id, kind=j.kind, region_id=j.region_id, state=j.state, progress=j.progress, message=j.message,
            error=j.error, attempts=j.attempts, created_at=j.created_at, updated_at=j.updated_at,
            params=params, result=j.result,
        )


class AdaptRequest(BaseModel):
    """`POST /v1/regions/{id}/adapt`: how long and how to fine-tune on the region's map."""

    model_config = {"extra": "forbid"}

    steps: int = Field(300, ge=1, le=20000, description="optimisation steps")
    batch: int = Field(16, ge=2, le=128, description="anchors per step (each with three positives)")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="random seed of sampling and initialisation")
    lr: float = Field(3e-4, gt=0, le=1e-2, description="peak learning rate")
    val_fraction: float = Field(0.2, ge=0.05, le=0.5, description="eastern share of the map held out for validation")
    keep: float = Field(0.0, ge=0.0, le=100.0, description="weight of the pull towards the current encoders' embeddings")
    sources: list[str] = Field(default_factory=list, max_length=16,
                               description="other maps (dates) of the region, paths inside VNPS_IMPORT_DIR")
    force: bool = Field(False, description="switch to the adapted encoders even when validation does not improve")

    @model_validator(mode="before")
    @classmethod
    def _json_types(cls, data: Any) -> Any:
        """Each field as the JSON type the schema gives it: no "300" for 300 or 0 for false (102.0 is 102)."""
        if not isinstance(data, dict):
            return data
        numbers = {"steps", "batch", "seed", "lr", "val_fraction", "keep"}
        for name, value in data.items():
            if name in numbers and (isinstance(value, bool) or not isinstance(value, int | float)):
                raise ValueError(f"{name} must be a number")
            if name == "force" and not isinstance(value, bool):
                raise ValueError("force must be true or false")
            if name == "sources" and not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
                raise ValueError("sources must be a list of paths")
        return data


class RegionCreated(BaseModel):
    region: RegionPublic
    job: JobPublic


class CandidatePublic(BaseModel):
    lat: float
    lon: float
    score: float = Field(description="cosine similarity of the frame's vector to the cell's, -1..1")


class VelocityPublic(BaseModel):
    east: float = Field(description="m/s towards true east")
    north: float = Field(description="m/s towards true north")


ROLL_DOC = ("camera roll away from nadir, degrees, right side down positive: the optical axis tilts towards the "
            "image's left edge (yaw, then pitch, then roll; a gimbal's roll as it reports it); |roll_deg| <= 45 and "
            "tilt + hfov_deg / 2 < 75 (README, \"Camera attitude\")")
PITCH_DOC = ("camera pitch away from nadir, degrees, nose up positive: the optical axis tilts towards the image top "
             "(yaw, then pitch, then roll; a gimbal: its pitch + 90, so -90 looking down is 0); |pitch_deg| <= 45 and "
             "tilt + hfov_deg / 2 < 75 (README, \"Camera attitude\")")

TILT_SIGMA_DOC = ("1-sigma of the camera's tilt, degrees, above 0 and at most 30: of the sent roll_deg / pitch_deg "
                  "when they are sent (default 0.7, a gimbal's IMU), else of the tilt nobody measured (default 2, a "
                  "stabilised camera; 5-10 for one fixed to a multirotor); it widens uncertainty_m by about "
                  "height x tan(sigma) (README, \"Camera attitude\")")


class CovariancePublic(BaseModel):
    ee: float = Field(description="east variance, m^2")
    en: float = Field(description="east-north covariance, m^2")
    nn: float = Field(description="north variance, m^2")


AttitudeSource = Literal["telemetry", "estimated", "fused", "assumed"]


class ImageCenterPublic(BaseModel):
    """The ground point under the image's principal point (its centre)."""

    lat: float
    lon: float
    x: float = Field(description="easting in the region's working CRS, metres")
    y: float = Field(description="northing in the region's working CRS, metres")


class AttitudePublic(BaseModel):
    """The camera attitude the fix used (README, "Camera attitude")."""

    roll_deg: float = Field(description="right side down positive: the optical axis towards the image's left edge")
    pitch_deg: float = Field(description="nose up positive: the optical axis towards the image top")
    yaw_deg: float = Field(description="bearing the image top faces, clockwise from true north (= heading_deg)")


class FixPublic(BaseModel):
    status: Literal["ok", "ambiguous", "no_match"]
    lat: float | None = Field(description="latitude of the camera's nadir: the ground point vertically below it")
    lon: float | None = Field(description="longitude of the camera's nadir")
    x: float | None = Field(description="easting of the camera's nadir in the region's working CRS, metres")
    y: float | None = Field(description="northing of the camera's nadir in the region's working CRS, metres")
    crs: str
    confidence: float = Field(ge=0.0, le=1.0)
    uncertainty_m: float | None
    heading_deg: float | None = Field(description="bearing the image top faces, clockwise from true north")
    altitude_m: float | None = Field(None, description="given, or estimated from the matched scale")
    region_id: str = Field(description="the region the fix is in (the one chosen when the request named none)")
    method: str | None = Field(None, description="the registration that placed the frame: `orientation` (dense "
                                                 "gradient-orientation correlation) or `keypoints` (local features "
                                                 "at the map's registration resolution); on a stream, `odometry` "
                                                 "for a tracked frame carried by the filter between registrations "
                                                 "(`stream.register_every_s`); null without a position")
    candidates: list[CandidatePublic]
    timing_ms: dict[str, float]
    velocity_mps: VelocityPublic | None = Field(None, description="the track filter's velocity (None: unknown)")
    speed_accuracy_mps: float | None = Field(None, description="1-sigma of each velocity component, m/s")
    covariance_m2: CovariancePublic | None = Field(
        None, description="1-sigma position covariance, east/north; its major axis x 2.45 is uncertainty_m")
    time_usec: int | None = Field(None, description="capture time (the station's, else receive time), "
                                                    "microseconds since the Unix epoch, UTC")
    altitude_msl_m: float | None = Field(None, description="altitude above mean sea level: the station's, or "
                                                           "altitude_m plus the region's ground_elevation_m")
    yaw_deg: float | None = Field(None, description="vehicle yaw, clockwise from true north: heading_deg minus "
                                                    "the session's camera_yaw_offset_deg")
    image_center: ImageCenterPublic | None = Field(
        None, description="the ground point under the image centre (equal to the nadir for a nadir view); null "
                          "without a position")
    attitude: AttitudePublic | None = Field(
        None, description="the camera's roll, pitch and yaw the fix used; null when not known")
    attitude_source: AttitudeSource | None = Field(
        None, description="where `attitude` came from: `telemetry` (the station's roll_deg / pitch_deg), "
                          "`estimated` (from the frame against the map), `fused` (both, weighted by their "
                          "variances) or `assumed` (neither: a nadir view "
                          "assumed, the uncertainty widened for the tilt it may have)")

    reason: str | None = Field(None, description="why conflicting evidence gave no claim: a search across regions "
                                                 "(no region_id) where two regions claim different places "
                                                 "(`no_match`), or a one-shot whose keypoints place the frame away "
                                                 "from the dense registration (`ambiguous`); null otherwise")

    @classmethod
    def of(cls, f: Fix) -> FixPublic:
        return cls(
            status=f.status, lat=f.lat, lon=f.lon, x=f.x, y=f.y, crs=f.crs, confidence=f.confidence,
            uncertainty_m=f.uncertainty_m, heading_deg=f.heading_deg, altitude_m=f.altitude_m,
            region_id=f.region_id, method=f.method,
            candidates=[CandidatePublic(lat=c.lat, lon=c.lon, score=c.score) for c in f.candidates],
            timing_ms={k: round(v, 3) for k, v in f.timing_ms.items()},
            velocity_mps=VelocityPublic(**f.velocity_mps) if f.velocity_mps is not None else None,
            speed_accuracy_mps=f.speed_accuracy_mps,
            covariance_m2=CovariancePublic(**f.covariance_m2) if f.covariance_m2 is not None else None,
            time_usec=f.time_usec, altitude_msl_m=f.altitude_msl_m, yaw_deg=f.yaw_deg,
            image_center=ImageCenterPublic(**f.image_center) if f.image_center is not None else None,
            attitude=AttitudePublic(**f.attitude) if f.attitude is not None else None,
            attitude_source=cast(AttitudeSource | None, f.attitude_source),  # checked here: one of the three
            reason=f.reason,
        )


class FrameHeader(BaseModel):
    """The text message that announces each binary frame on the stream."""

    type: Literal["frame"]
    seq: int
    t: float = Field(description="capture time, seconds (any epoch, increasing)")
    altitude_m: float | None = Field(None, description="camera height above ground, 0.5..20000 m")
    heading_deg: float | None = Field(None, description="bearing the image top faces, clockwise from true north")
    hfov_deg: float | None = Field(None, description="horizontal field of view across the width, 1..170 degrees "
                                                     "(default: VNPS_DEFAULT_HFOV_DEG)")
    time_usec: int | None = Field(None, ge=0, le=MAX_TIME_USEC,
                                  description="capture time, microseconds since the Unix epoch (UTC)")
    altitude_msl_m: float | None = Field(None, description="altitude above mean sea level, passed through to the fix")
    roll_deg: float | None = Field(None, description=ROLL_DOC)  # checked with the telemetry: invalid_input
    pitch_deg: float | None = Field(None, description=PITCH_DOC)
    tilt_sigma_deg: float | None = Field(None, description=TILT_SIGMA_DOC)


class Ready(BaseModel):
    status: Literal["ready", "not_ready"]
    checks: dict[str, str] = Field(description="each check (database, migrations, models): ok, or why not")


class Health(BaseModel):
    status: Literal["ok", "degraded"] = Field(description="degraded: running, but the models are missing")
    version: str
    regions: int
    sessions: int
    worker: bool
    models: dict[str, Any]
    allocator: str = Field("glibc", description="The C allocator the process runs on: `jemalloc`, `glibc` or `other` "
                                                "(VNPS_ALLOCATOR).")
