"""The full benchmark's scenarios, built from the shared data dir into a cache dir (never into the repo)."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path
from typing import cast

import cv2
import numpy as np
import rasterio
from rasterio.crs import CRS
from rasterio.transform import from_bounds, from_origin
from rasterio.warp import Resampling, reproject
from rasterio.warp import transform as warp_transform

from app.eval.evaluate import Scenario
from app.eval.odm import convert_odm
from app.eval.scenarios import NAIP_FRAMES, NAIP_MAP, synthetic_geotiff
from app.localize.config import PRESETS
from app.sim.attitude import AttitudeModel
from app.sim.recording import FlightWriter
from app.sim.simulate import SimConfig, simulate

BASELINES = ("ncc", "sift", "vo")
LEARNED = ("ae", "cnn")  # reduced retrieval baselines, trained on each map for ~45 s (NAIP and Turku only)
ALL_OURS = tuple(PRESETS)


def _flight(map_tif: Path, frames_tif: Path, out: Path, cfg: SimConfig) -> Path:
    """The simulated flight in the cache `out`, rendered again when missing or written by an older simulator."""
    if not _current(out / "flight.json", cfg.camera.attitude is not None):
        if out.exists():
            shutil.rmtree(out)
        simulate(map_tif, frames_tif, out, cfg)
    return out


def _current(path: Path, tilted: bool) -> bool:
    """Whether a cached simulated flight is the present simulator's: for a camera with an attitude model
    (`tilted`), every frame's truth has its image centre. Older files rendered the image centre on the truth
    point, so scoring today's nadir fixes against them counts the camera's tilt as error."""
    try:
        frames = json.loads(path.read_text())["frames"]
        return bool(frames) and (not tilted or all("image_center" in (f.get("truth") or {}) for f in frames))
    except (OSError, ValueError, KeyError, TypeError, AttributeError):  # unreadable, or not a flight file
        return False


NAIP_SEEDS = (7, 8, 9)  # 7 first: its flights keep the paper table's names (R1, R2, R3)


def naip(data: Path, cache: Path) -> list[Scenario]:
    """Cross-year NAIP, the paper's routes at full length over three seeds; the ablation rows run on the first."""
    src = data / "naip_multitemporal_nd"
    m, f = src / NAIP_MAP, src / NAIP_FRAMES

    def flight(route: str, seed: int) -> Path:
        first = seed == NAIP_SEEDS[0]
        return _flight(m, f, cache / "naip" / (f"flight_{route}" if first else f"flight_{route}_s{seed}"),
                       SimConfig(route=route, seed=seed, camera=_cam(fps=0.5 if route == "R3" else 1.0),
                                 name=None if first else f"{route}-s{seed}"))

    first = [flight(r, NAIP_SEEDS[0]) for r in ("R1", "R2", "R3")]
    more = [flight(r, s) for s in NAIP_SEEDS[1:] for r in ("R1", "R2", "R3")]
    fast = [_flight(m, f, cache / "naip" / f"flight_R1_10hz_s{s}",
                    SimConfig(route="R1", seed=s, camera=_cam(fps=10.0), name=f"R1-10hz-s{s}")) for s in NAIP_SEEDS]
    notes = ("NAIP 5 m/px quarter-quad (4.7 x 3.6 km), map 2012-07-31, frames rendered from 2020-08-31 (eight years "
             "of real change: crops, field borders, contrast inversions). Paper route lengths; altitudes x5.77 "
             "(346-693 m) so the lowest footprint spans 80 map px; 10 m/s; R1/R2 at 1 frame/s, R3 at 0.5 frame/s; "
             f"seeds {', '.join(map(str, NAIP_SEEDS))} (flights R1-s8 etc.; the first seed's keep the route names).")
    region = "eval-naip-cross-year"  # one ingestion for all of them
    return [
        Scenario("naip-cross-year", m, (346.0, 693.0), first + more, telemetry=(True,),
                 methods=("ours",) + BASELINES + LEARNED, region=region,
                 notes=notes + " With telemetry (altitude + heading, noisy)."),
        Scenario("naip-ablations", m, (346.0, 693.0), first, telemetry=(True,),
                 methods=tuple(p for p in ALL_OURS if p != "ours"), region=region,
                 notes=notes + " The matcher's switches, each off in turn, on the first seed's flights (telemetry on)."),
        Scenario("naip-cross-year-notel", m, (346.0, 693.0), first + more, telemetry=(False,),
                 methods=("ours",) + BASELINES + LEARNED, region=region,
                 notes=notes + " Without telemetry (no altitude, no heading)."),
        Scenario("naip-10hz", m, (346.0, 693.0), fast, telemetry=(True,), methods=("ours",), region=region,
                 notes=notes + " Here R1 at 10 frames/s instead (800 frames a flight, a metre apart: consecutive "
                       "frames repeat each other's evidence), with telemetry."),
    ]


def _cam(fps: float = 1.0, hfov: float = 60.0):  # noqa: ANN202
    from app.sim.attitude import GIMBAL
    from app.sim.flight import Camera

    return Camera(width_px=256, height_px=192, hfov_deg=hfov, fps=fps, attitude=GIMBAL)


def turku_mosaic(data: Path, cache: Path) -> Path:
    """The complete southern 3 x 2 block of WildNav tiles (00-05) reprojected into one transverse-Mercator GeoTIFF."""
    out = cache / "turku" / "turku_mosaic.tif"
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    src = data / "wildnav_turku_satmap" / "map"
    rows = [r for r in csv.reader((src / "map.csv").open()) if r and r[0].strip().strip('"').endswith(".png")]
    tiles = {r[0].strip().strip('"'): tuple(float(v) for v in r[1:5]) for r in rows}
    keep = [f"sat_map_0{i}.png" for i in range(6)]  # rows 3-4 of the grid: no missing tile
    # a transverse Mercator centred on the tiles: no grid convergence, so the lat/lon tiles stay axis-aligned
    utm = CRS.from_proj4("+proj=tmerc +lat_0=0 +lon_0=22.466 +k=1 +x_0=500000 +y_0=0 +ellps=WGS84 +units=m +no_defs")
    lats = [v for k in keep for v in (tiles[k][0], tiles[k][2])]
    lons = [v for k in keep for v in (tiles[k][1], tiles[k][3])]
    xs, ys = warp_transform(CRS.from_epsg(4326), utm, [min(lons), max(lons), min(lons), max(lons)],
                            [min(lats), min(lats), max(lats), max(lats)])
    gsd = 0.135
    left, right, bottom, top = min(xs), max(xs), min(ys), max(ys)
    w, h = int((right - left) / gsd), int((top - bottom) / gsd)
    dst_t = from_origin(left, top, gsd, gsd)
    dst = np.zeros((4, h, w), np.uint8)
    for name in keep:
        lat0, lon0, lat1, lon1 = tiles[name]
        # cast: None for an unreadable file, which cv2.cvtColor below rejects with cv2.error
        img = cast(np.ndarray, cv2.imread(str(src / name), cv2.IMREAD_COLOR))
        rgba = np.concatenate([cv2.cvtColor(img, cv2.COLOR_BGR2RGB).transpose(2, 0, 1),
                               np.full((1, *img.shape[:2]), 255, np.uint8)])
        t = from_bounds(lon0, lat1, lon1, lat0, img.shape[1], img.shape[0])
        part = np.zeros_like(dst)
        reproject(rgba, part, src_transform=t, src_crs="EPSG:4326", dst_transform=dst_t, dst_crs=utm,
                  resampling=Resampling.bilinear)
        mask = part[3] > 0
        dst[:, mask] = part[:, mask]
    # crop to the fully covered rectangle (the tiles' lat/lon edges are not UTM-aligned)
    valid = dst[3] > 0
    rows_ok = np.where(valid.mean(1) > 0.98)[0]
    cols_ok = np.where(valid[rows_ok[0]:rows_ok[-1]].mean(0) > 0.98)[0]
    r0, r1, c0, c1 = rows_ok[0], rows_ok[-1], cols_ok[0], cols_ok[-1]
    dst = dst[:3, r0:r1, c0:c1]
    t = dst_t * rasterio.Affine.translation(c0, r0)
    with rasterio.open(out, "w", driver="GTiff", width=dst.shape[2], height=dst.shape[1], count=3, dtype="uint8",
                       crs=utm, transform=t, compress="deflate", tiled=True) as ds:
        ds.write(dst)
    return out


def turku(data: Path, cache: Path) -> list[Scenario]:
    """UAV-resolution map (0.135 m/px), paper altitudes unchanged; frames from the same map (one date only)."""
    m = turku_mosaic(data, cache)
    flights = [_flight(m, m, cache / "turku" / f"flight_{r}",
                       SimConfig(route=r, seed=5, camera=_cam(fps=0.5 if r == "R3" else 1.0),
                                 length_factor=0.5 if r == "R3" else 1.0))
               for r in ("R1", "R3")]
    return [Scenario(
        "turku-hires", m, (60.0, 120.0), flights, methods=("ours",) + BASELINES + LEARNED,
        notes="WildNav Turku tiles 00-05 mosaicked into one transverse-Mercator GeoTIFF at 0.135 m/px (~600 x 340 m; tiles "
              "07/09/10 are missing, so only the complete southern block is used). Paper altitudes 60-120 m "
              "unchanged. No second date exists: the frames come from the map itself, with the camera model "
              "(tilt, distortion, blur, exposure/white balance, noise, JPEG, cars and cloud shadows) as the only "
              "change. R1 (0.8 km) and R3 (at half length, 3.4 km, 0.5 frame/s, to fit the CPU budget) "
              "are folded: they loop inside the small map.")]


TILT_SEEDS = (21, 22, 23)
TILT_ALTITUDE_M = (60.0, 150.0)
TILT_DECLARED_SIGMA_DEG = 8.0  # what a station flying a camera fixed to the airframe declares


def tilt(data: Path, cache: Path) -> list[Scenario]:
    """The Turku mosaic flown with a level, then a tilted camera: the same route, seeds and noise, so the
    scenarios differ only in the camera's roll / pitch (and whether the station sends them)."""
    from dataclasses import replace

    from app.sim.attitude import LEVEL, TILTED

    m = turku_mosaic(data, cache)

    def flights(kind: str, attitude: AttitudeModel) -> list[Path]:
        return [_flight(m, m, cache / "tilt" / f"flight_{kind}_s{seed}",
                        SimConfig(route="R1", seed=seed, camera=replace(_cam(), attitude=attitude), length_factor=0.5,
                                  altitude_m=TILT_ALTITUDE_M, name=f"R1-{kind}-s{seed}"))
                for seed in TILT_SEEDS]

    level, tilted = flights("level", LEVEL), flights("tilt", TILTED)
    notes = ("WildNav Turku mosaic (0.135 m/px, frames from the map itself, as turku-hires). Route R1 at half "
             "length (0.4 km, 40 frames at 10 m/s), altitudes 60-150 m, 256 x 192 px at 60 deg HFOV, seeds "
             f"{', '.join(map(str, TILT_SEEDS))}: the same route and noise in every scenario. Errors against "
             "the nadir; `center RMSE` against the image centre. The mosaic is small (~600 x 340 m): about one "
             "tilted frame in eight sees past its edge, where the raster is mirrored.")
    region = "eval-tilt-turku"  # one ingestion for the three
    return [
        Scenario("turku-level", m, TILT_ALTITUDE_M, level, telemetry=(True,), methods=("ours",), region=region,
                 notes=notes + " Level camera (no roll, pitch or jitter): nadir and image centre coincide. "
                       "Telemetry: altitude, heading and roll / pitch (0 with the IMU's 0.5 deg noise)."),
        Scenario("turku-level-noatt", m, TILT_ALTITUDE_M, level, telemetry=(True,), methods=("ours",), region=region,
                 attitude=False,
                 notes=notes + " The turku-level flights with telemetry of altitude and heading only (the service "
                       "assumes a stabilised camera and estimates the tilt from the frames)."),
        Scenario("turku-tilt", m, TILT_ALTITUDE_M, tilted, telemetry=(True,), methods=("ours",), region=region,
                 notes=notes + " Tilted camera (app/sim/attitude.py TILTED: 0-20 deg, a body-fixed camera "
                       "banking in turns). Telemetry: altitude, heading and roll / pitch (0.5 deg noise)."),
        Scenario("turku-tilt-noatt", m, TILT_ALTITUDE_M, tilted, telemetry=(True,), methods=("ours",),
                 region=region, attitude=False, tilt_sigma_deg=TILT_DECLARED_SIGMA_DEG,
                 notes=notes + " The turku-tilt flights with telemetry of altitude and heading only: the "
                       "service does not know the roll / pitch and estimates it from the frames; the station "
                       f"declares an unstabilised camera (tilt_sigma_deg {TILT_DECLARED_SIGMA_DEG:g})."),
    ]


def aero_vloc(data: Path, cache: Path) -> list[Scenario]:
    """The real aerial photo against the two satellite tiles, one-shot through POST /v1/localize."""
    src = data / "aero_vloc_testdata"
    out = cache / "aero" / "aero_map.tif"
    utm = CRS.from_epsg(32637)
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        meta = [ln.split() for ln in (src / "map" / "map_metadata.txt").read_text().splitlines()[1:] if ln.strip()]
        # cast: imread gives None for an unreadable file, which cv2.cvtColor rejects with cv2.error
        imgs = [(cv2.cvtColor(cast(np.ndarray, cv2.imread(str(src / "map" / r[0]))), cv2.COLOR_BGR2RGB),
                 [float(v) for v in r[1:5]])
                for r in meta]
        lat0, lon0 = max(m[1][0] for m in imgs), min(m[1][1] for m in imgs)
        lat1, lon1 = min(m[1][2] for m in imgs), max(m[1][3] for m in imgs)
        mosaic = np.concatenate([i for i, _ in imgs], axis=1)
        t = from_bounds(lon0, lat1, lon1, lat0, mosaic.shape[1], mosaic.shape[0])
        xs, ys = warp_transform(CRS.from_epsg(4326), utm, [lon0, lon1, lon0, lon1], [lat0, lat0, lat1, lat1])
        gsd = 0.34
        left, top = min(xs), max(ys)
        w, h = int((max(xs) - left) / gsd), int((top - min(ys)) / gsd)
        dst = np.zeros((3, h, w), np.uint8)
        reproject(np.ascontiguousarray(mosaic.transpose(2, 0, 1)), dst, src_transform=t, src_crs="EPSG:4326",
                  dst_transform=from_origin(left, top, gsd, gsd), dst_crs=utm, resampling=Resampling.bilinear)
        with rasterio.open(out, "w", driver="GTiff", width=w, height=h, count=3, dtype="uint8", crs=utm,
                           transform=from_origin(left, top, gsd, gsd), compress="deflate") as ds:
            ds.write(dst)
    fd = cache / "aero" / "flight_query0"
    if not (fd / "flight.json").exists():
        lon, lat = (float(v) for v in (src / "queries" / "queries.txt").read_text().splitlines()[1].split()[1:3])
        x, y = warp_transform(CRS.from_epsg(4326), utm, [lon], [lat])
        writer = FlightWriter(fd, "query0", "EPSG:32637", {"width_px": 4004, "height_px": 2662, "hfov_deg": None},
                              source="recorded", notes="aero-vloc queries/0.jpg, centre from queries.txt")
        writer.add((src / "queries" / "0.jpg").read_bytes(), 0.0, {"x": x[0], "y": y[0], "altitude_m": None,
                                                                      "heading_deg": None},
                   {"altitude_m": None, "heading_deg": None, "hfov_deg": None})
        writer.close()
    return [Scenario(
        "aero-vloc-oneshot", out, (100.0, 400.0), [fd], mode="oneshot", telemetry=(False,),
        methods=("ours", "ncc", "sift"),
        notes="aero-vloc: two Google satellite tiles (~0.34 m/px, reprojected to UTM 37N) and one real aerial "
              "photo (4004 x 2662, rotated, black borders, no EXIF), one-shot through POST /v1/localize with no "
              "telemetry (altitude searched over 100-400 m, heading over 12 directions). A single frame: the "
              "error is that frame's error.")]


def odm(data: Path, cache: Path) -> list[Scenario]:
    """The 18 real ODM Brighton frames streamed against the site orthophoto, truth = their GPS."""
    src = data / "odm_brighton_beach_lowres"
    fd = cache / "odm" / "flight_brighton"
    if not (fd / "flight.json").exists():
        convert_odm(src, fd)
    return [Scenario(
        "odm-brighton", src / "orthophoto" / "odm_orthophoto.tif", (20.0, 120.0), [fd],
        methods=("ours", "ncc", "sift", "vo"), telemetry=(True, False),
        notes="ODM Brighton Beach: 18 real DJI frames (400 x 225, HFOV 84 deg) against the 0.3 m/px orthophoto "
              "(92 x 84 m, with holes) built from the same frames (easy, self-consistent). Truth = EXIF GPS "
              "(GPS vs SfM 0.4 m mean). Telemetry = heading from the SfM rotation only (no height above ground "
              "exists; altitude searched over 20-120 m). 3 of 18 frame centres lie outside the orthophoto."),
        Scenario(
            "odm-brighton-oneshot", src / "orthophoto" / "odm_orthophoto.tif", (20.0, 120.0), [fd], mode="oneshot",
            methods=("ours", "sift"), telemetry=(False,),
            notes="The same 18 ODM frames, each localized alone through POST /v1/localize with the HFOV only (no "
                  "heading, no altitude, no attitude). Truth = the camera's EXIF GPS position.")]


# the held-out cross-date pairs, in the order their seeds and synthetic origins are drawn (the first pairs of each
# set were the only ones evaluated once, so they keep their flights): LEVIR's every pair but dynamicearth_test_1024
# (its A/B residual of 4-6 px is past the target's floor), WHU's 000121 and the two extreme-change pairs on which
# declining to fix is the right answer
BITEMPORAL_PAIRS = (
    ("levir_cd_1024", ("test_5.png", "test_12.png", "test_7.png", "test_8.png", "test_102.png", "test_115.png"), 0.5),
    ("whu_cd_1024", ("000121.png", "000213.png", "000241.png"), 0.2),
)


def bitemporal(data: Path, cache: Path) -> list[Scenario]:
    """LEVIR-CD (0.5 m/px) and WHU-CD (0.2 m/px) pairs: map = date A, frames rendered from date B."""
    out = []
    for ds_name, pairs, gsd in BITEMPORAL_PAIRS:
        src = data / "bitemporal" / ds_name
        for i, p in enumerate(pairs):
            origin = (500000.0 + 5000.0 * i, 5500000.0)  # a synthetic UTM 33N georeference per pair
            a = synthetic_geotiff(src / "A" / p, cache / ds_name / f"{p[:-4]}_A.tif", gsd, origin)
            b = synthetic_geotiff(src / "B" / p, cache / ds_name / f"{p[:-4]}_B.tif", gsd, origin)
            fd = _flight(a, b, cache / ds_name / f"flight_{p[:-4]}_R1",
                         SimConfig(route="R1", seed=3 + i, camera=_cam(), length_factor=0.5))
            out.append(Scenario(
                f"{ds_name}-{p[:-4]}", a, (60.0, 120.0), [fd], methods=("ours",) + BASELINES,
                notes=f"{ds_name}: 1024 x 1024 pair at {gsd} m/px with a synthetic UTM 33N georeference; map = date "
                      "A, frames rendered from date B (years apart, new buildings). R1 at half length (400 m) "
                      "folded into the 0.5 km (LEVIR) / 0.2 km (WHU) square; paper altitudes 60-120 m. The A/B "
                      "residual offset (1-3 px) is a floor on the error."))
    return out


BUILDERS = {"naip": naip, "turku": turku, "aero": aero_vloc, "odm": odm, "bitemporal": bitemporal, "tilt": tilt}


def full_scenarios(data: Path, cache: Path, wanted: list[str] | None = None) -> list[Scenario]:
    """Every scenario, or the named ones: a builder's name (naip, turku, aero, odm, bitemporal, tilt) stands for
    all of its scenarios, any other name for the one scenario of that name (e.g. naip-cross-year-notel)."""
    names = wanted or list(BUILDERS)
    single = [n for n in names if n not in BUILDERS]
    built = {n: BUILDERS[n](data, cache) for n in BUILDERS if n in names or single}
    known = {s.name for scenarios in built.values() for s in scenarios}
    unknown = set(single) - known
    if unknown:
        raise ValueError(f"unknown scenarios {sorted(unknown)}; expected builders {sorted(BUILDERS)} or scenario "
                         f"names {sorted(known)}")
    out = [s for n in names if n in BUILDERS for s in built[n]]
    return out + [s for scenarios in built.values() for s in scenarios if s.name in single and s not in out]
