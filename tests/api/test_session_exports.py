"""A session's track as GPX and KML beside the GeoJSON, closed sessions kept without a viewer watching,
and GNSS reports on a session."""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator
from typing import Any
from xml.etree import ElementTree as ET

import pytest
from support import ServerThread
from viewer.flight import flight_frames

from app.api.trackfiles import gpx, iso_time, kml, segments
from app.client import APIError, Client
from app.config import Settings
from app.store.models import Region

GPX = "{http://www.topografix.com/GPX/1/1}"
KML = "{http://www.opengis.net/kml/2.2}"
T0_USEC = 1_790_000_000_000_000


@pytest.fixture(scope="module")
def flown(naip_region: tuple[Settings, Region]) -> Iterator[tuple[ServerThread, str, list[dict[str, Any]]]]:
    """A server and one closed session of 8 frames (nothing listed the sessions while it flew)."""
    with ServerThread(naip_region[0]) as running:
        with Client(f"http://127.0.0.1:{running.port}", timeout=60) as vnps, vnps.stream(naip_region[1].id) as stream:
            fixes = [stream.send({**h, "time_usec": T0_USEC + i * 500_000}, jpeg)
                     for i, (h, jpeg) in enumerate(flight_frames(8))]
            session_id = stream.session_id
        yield running, session_id, fixes


def test_a_closed_session_is_kept_though_no_viewer_saw_it(flown: tuple[ServerThread, str, list[dict[str, Any]]]) -> None:
    server, session_id, fixes = flown
    with Client(f"http://127.0.0.1:{server.port}") as vnps:
        listed = {s["id"]: s for s in vnps.sessions()}
        assert listed[session_id]["live"] is False and listed[session_id]["frames"] == len(fixes)
        assert vnps.session(session_id)["gnss"] is None


def test_gpx_and_kml_hold_the_geojson_track(flown: tuple[ServerThread, str, list[dict[str, Any]]]) -> None:
    server, session_id, fixes = flown
    with Client(f"http://127.0.0.1:{server.port}") as vnps:
        geo = vnps.track(session_id)
        gpx_doc, kml_doc = vnps.track(session_id, "gpx"), vnps.track(session_id, "kml")
        raw = vnps.http.get(f"http://127.0.0.1:{server.port}/v1/sessions/{session_id}/track.gpx")
        with pytest.raises(APIError) as unknown:
            vnps.track("nope", "kml")
    assert isinstance(geo, dict) and isinstance(gpx_doc, bytes) and isinstance(kml_doc, bytes)
    assert raw.headers["content-type"].startswith("application/gpx+xml")
    assert f'filename="vnps-{session_id}.gpx"' in raw.headers["content-disposition"]
    assert unknown.value.status == 404
    line = geo["features"][0]
    coords = line["geometry"]["coordinates"]
    located = [f for f in fixes if f["lat"] is not None]
    assert len(coords) == len(located) > 0
    assert line["properties"]["time_usec"] == [f["time_usec"] for f in located]
    points = ET.fromstring(gpx_doc).findall(f"{GPX}trk/{GPX}trkseg/{GPX}trkpt")
    flat = [v for pair in coords for v in pair]
    assert [float(p.get(k) or "nan") for p in points for k in ("lon", "lat")] == pytest.approx(flat, abs=1e-7)
    times = [p.findtext(f"{GPX}time") for p in points]
    assert times == [iso_time(f["time_usec"]) for f in located]
    assert dt.datetime.fromisoformat(str(times[0])) == dt.datetime.fromtimestamp(located[0]["time_usec"] / 1e6, dt.UTC)
    assert all(p.find(f"{GPX}ele") is None for p in points)  # the region has no ground elevation
    doc = ET.fromstring(kml_doc)
    lines = doc.findall(f"{KML}Document/{KML}Placemark/{KML}LineString/{KML}coordinates")
    kml_coords = [float(v) for text in lines for pair in str(text.text).split() for v in pair.split(",")]
    assert kml_coords == pytest.approx(flat, abs=1e-7)
    assert doc.findtext(f"{KML}Document/{KML}Placemark/{KML}LineString/{KML}altitudeMode") == "clampToGround"


def test_track_files_split_at_frames_without_a_position_and_use_msl_altitude() -> None:
    points: list[dict[str, Any]] = [
        {"lat": 47.0, "lon": -99.0, "state": "tracking", "confidence": 0.9, "time_usec": T0_USEC,
         "uncertainty_m": 5.0, "altitude_msl_m": 900.0},
        {"lat": None, "lon": None, "state": "lost", "confidence": 0.0, "time_usec": T0_USEC + 1},
        {"lat": 47.001, "lon": -99.001, "state": "tracking", "confidence": 0.8, "time_usec": T0_USEC + 2,
         "uncertainty_m": None, "altitude_msl_m": 901.5},
    ]
    assert [len(s) for s in segments(points)] == [1, 1]
    root = ET.fromstring(gpx("s1", "r1", points))
    segs = root.findall(f"{GPX}trk/{GPX}trkseg")
    assert len(segs) == 2 and segs[1].findtext(f"{GPX}trkpt/{GPX}ele") == "901.50"
    assert "uncertainty_m=5.00" in str(segs[0].findtext(f"{GPX}trkpt/{GPX}desc"))
    doc = ET.fromstring(kml("s1", "r1", points))
    assert doc.findtext(f"{KML}Document/{KML}Placemark/{KML}LineString/{KML}altitudeMode") == "absolute"
    assert doc.findall(f"{KML}Document/{KML}Placemark")[-1].findtext(f"{KML}Point/{KML}coordinates") == \
        "-99.0010000,47.0010000,901.50"
    assert ET.fromstring(gpx("s2", "r1", [])).find(f"{GPX}trk/{GPX}trkseg") is None
    assert iso_time(0) == "1970-01-01T00:00:00.000000Z"


def test_gnss_reports_are_recorded_on_the_session(flown: tuple[ServerThread, str, list[dict[str, Any]]]) -> None:
    server, session_id, _ = flown
    report = {"state": "disagree", "time_usec": T0_USEC, "distance_m": 212.0, "gnss_lat": 47.0, "gnss_lon": -99.0,
              "gnss_uncertainty_m": 6.0, "fix_uncertainty_m": 9.0, "frames": 3, "source": "GPS_RAW_INT"}
    with Client(f"http://127.0.0.1:{server.port}") as vnps:
        first = vnps.report_gnss(session_id, report)
        again = vnps.report_gnss(session_id, report | {"frames": 4, "time_usec": T0_USEC + 500_000})
        agree = vnps.report_gnss(session_id, report | {"state": "agree", "distance_m": 3.0, "time_usec": T0_USEC + 10**6})
        back = vnps.report_gnss(session_id, report | {"time_usec": T0_USEC + 2 * 10**6})
        refused = []
        for bad in ({"state": "spoofed"}, report | {"distance_m": -1.0}, report | {"gnss_lat": 91.0},
                    report | {"extra": 1}):
            with pytest.raises(APIError) as err:
                vnps.report_gnss(session_id, bad)
            refused.append(err.value)
        with pytest.raises(APIError) as missing:
            vnps.report_gnss("nope", report)
        shown = vnps.session(session_id)["gnss"]
    assert first["gnss"]["state"] == "disagree" and first["gnss"]["disagreements"] == 1
    assert first["gnss"]["since_usec"] == T0_USEC and first["gnss"]["last"]["distance_m"] == 212.0
    assert again["gnss"]["disagreements"] == 1 and again["gnss"]["since_usec"] == T0_USEC  # the same episode
    assert agree["gnss"]["state"] == "agree" and agree["gnss"]["since_usec"] == T0_USEC + 10**6
    assert back["gnss"]["disagreements"] == 2 and shown == back["gnss"]
    assert all(e.status == 422 and e.code == "invalid_input" for e in refused)
    assert missing.value.status == 404
