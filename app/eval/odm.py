"""Convert the ODM Brighton Beach frames (real drone photos with GPS) into a vnps-flight/1 directory.

Truth: the EXIF GPS position (UTM 15N). Telemetry: the heading the top of each image faces, derived from
the SfM camera rotation in ``shots.geojson`` (OpenSfM: x_cam = R x_world + t, world = local east/north/up);
no altitude (the DJI altitude is not height above ground). HFOV from the focal length (0.5555 x width).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import cast

import cv2
import numpy as np

from app.sim.recording import Flight, FlightWriter


def heading_from_rotation(rotation: list[float]) -> float:
    """Bearing (clockwise from north) that the top edge of the image faces, from an OpenSfM angle-axis."""
    r, _ = cv2.Rodrigues(np.asarray(rotation, float))
    up_in_world = -r.T @ np.array([0.0, 1.0, 0.0])  # image y points down, so "top" is -y_cam
    return math.degrees(math.atan2(up_in_world[0], up_in_world[1])) % 360.0


def convert_odm(src: Path, out: Path, only_inside: bool = False) -> Flight:
    """Write `out/flight.json` + frames from the ODM folder `src` (see the module docstring)."""
    shots = {f["properties"]["filename"].split(".")[0]: f["properties"]
             for f in json.loads((src / "shots.geojson").read_text())["features"]}
    rows = list(csv.DictReader((src / "ground_truth.csv").open()))
    rows.sort(key=lambda r: float(r["capture_time_unix"]))
    focal = float(next(iter(shots.values()))["focal"])
    hfov = 2 * math.degrees(math.atan(0.5 / focal))
    writer = FlightWriter(out, "odm-brighton", "EPSG:32615", {"width_px": 400, "height_px": 225, "hfov_deg": hfov},
                          source="recorded", map=str(src / "orthophoto" / "odm_orthophoto.tif"),
                          notes="DJI FC300S frames 400x225; truth = EXIF GPS; heading from SfM rotation")
    t0 = float(rows[0]["capture_time_unix"])
    for r in rows:
        if only_inside and r["sfm_center_inside_odm_orthophoto"] != "1":
            continue
        # cast: None for an unreadable file, which cv2.imencode rejects with cv2.error
        img = cast(np.ndarray, cv2.imread(str(src / "frames" / f"{r['frame']}.tif"), cv2.IMREAD_COLOR))
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        if not ok:
            raise RuntimeError(f"cannot encode {r['frame']}")
        shot = shots.get(r["frame"])
        heading = heading_from_rotation(shot["rotation"]) if shot else None
        writer.add(buf.tobytes(), float(r["capture_time_unix"]) - t0,
                   {"x": float(r["gps_utm15n_e"]), "y": float(r["gps_utm15n_n"]), "altitude_m": None,
                    "heading_deg": heading, "inside_map": r["sfm_center_inside_odm_orthophoto"] == "1"},
                   {"altitude_m": None, "heading_deg": heading, "hfov_deg": hfov})
    return writer.close()
