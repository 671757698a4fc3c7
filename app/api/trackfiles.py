"""A session's track as GPX 1.1 and KML 2.2 documents (beside the GeoJSON of `GET /v1/sessions/{id}/track`).

Both take the track points a session keeps (`t`, `lat`, `lon`, `state`, `confidence`, `time_usec`,
`uncertainty_m`, `altitude_msl_m`) and write only the located ones. GPX: one `trkseg` per run of
consecutive located frames, `ele` when the altitude above mean sea level is known, `time` from the
capture time, the tracking state and uncertainty in `desc`. KML: the track as a LineString (absolute
altitudes when every point has one, else clamped to the ground) and the last position as a Point.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence
from typing import Any
from xml.etree import ElementTree as ET

GPX_NS = "http://www.topografix.com/GPX/1/1"
KML_NS = "http://www.opengis.net/kml/2.2"
GPX_TYPE = "application/gpx+xml"
KML_TYPE = "application/vnd.google-earth.kml+xml"

Point = dict[str, Any]


def iso_time(time_usec: int) -> str:
    """Microseconds since the Unix epoch as an ISO 8601 UTC timestamp (`...Z`)."""
    stamp = dt.datetime.fromtimestamp(time_usec / 1e6, tz=dt.UTC)
    return stamp.strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _located(p: Point) -> bool:
    return p.get("lat") is not None and p.get("lon") is not None


def segments(points: Sequence[Point]) -> list[list[Point]]:
    """Runs of consecutive located points (a frame without a position breaks the track)."""
    runs: list[list[Point]] = [[]]
    for p in points:
        if _located(p):
            runs[-1].append(p)
        elif runs[-1]:
            runs.append([])
    return [run for run in runs if run]


def _xml(root: ET.Element) -> bytes:
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)


def gpx(session_id: str, region_id: str, points: Sequence[Point]) -> bytes:
    """The track as a GPX 1.1 document."""
    ET.register_namespace("", GPX_NS)
    root = ET.Element(f"{{{GPX_NS}}}gpx", {"version": "1.1", "creator": "VNPS"})
    meta = ET.SubElement(root, f"{{{GPX_NS}}}metadata")
    ET.SubElement(meta, f"{{{GPX_NS}}}name").text = f"VNPS session {session_id}"
    ET.SubElement(meta, f"{{{GPX_NS}}}desc").text = f"visual fixes over region {region_id}"
    trk = ET.SubElement(root, f"{{{GPX_NS}}}trk")
    ET.SubElement(trk, f"{{{GPX_NS}}}name").text = session_id
    for run in segments(points):
        seg = ET.SubElement(trk, f"{{{GPX_NS}}}trkseg")
        for p in run:
            pt = ET.SubElement(seg, f"{{{GPX_NS}}}trkpt", {"lat": f"{float(p['lat']):.7f}", "lon": f"{float(p['lon']):.7f}"})
            if p.get("altitude_msl_m") is not None:
                ET.SubElement(pt, f"{{{GPX_NS}}}ele").text = f"{float(p['altitude_msl_m']):.2f}"
            if p.get("time_usec") is not None:
                ET.SubElement(pt, f"{{{GPX_NS}}}time").text = iso_time(int(p["time_usec"]))
            desc = f"state={p.get('state')} confidence={float(p.get('confidence') or 0):.3f}"
            if p.get("uncertainty_m") is not None:
                desc += f" uncertainty_m={float(p['uncertainty_m']):.2f}"
            ET.SubElement(pt, f"{{{GPX_NS}}}desc").text = desc
    return _xml(root)


def _coordinates(points: Sequence[Point], absolute: bool) -> str:
    def one(p: Point) -> str:
        text = f"{float(p['lon']):.7f},{float(p['lat']):.7f}"
        return text + (f",{float(p['altitude_msl_m']):.2f}" if absolute else "")

    return " ".join(one(p) for p in points)


def kml(session_id: str, region_id: str, points: Sequence[Point]) -> bytes:
    """The track as a KML 2.2 document: one LineString per segment and the last position."""
    ET.register_namespace("", KML_NS)
    root = ET.Element(f"{{{KML_NS}}}kml")
    doc = ET.SubElement(root, f"{{{KML_NS}}}Document")
    ET.SubElement(doc, f"{{{KML_NS}}}name").text = f"VNPS session {session_id}"
    ET.SubElement(doc, f"{{{KML_NS}}}description").text = f"visual fixes over region {region_id}"
    runs = segments(points)
    located = [p for run in runs for p in run]
    absolute = bool(located) and all(p.get("altitude_msl_m") is not None for p in located)
    mode = "absolute" if absolute else "clampToGround"
    for i, run in enumerate(runs):
        mark = ET.SubElement(doc, f"{{{KML_NS}}}Placemark")
        ET.SubElement(mark, f"{{{KML_NS}}}name").text = f"track {i + 1}"
        times = [p["time_usec"] for p in run if p.get("time_usec") is not None]
        if times:
            span = ET.SubElement(mark, f"{{{KML_NS}}}TimeSpan")
            ET.SubElement(span, f"{{{KML_NS}}}begin").text = iso_time(int(min(times)))
            ET.SubElement(span, f"{{{KML_NS}}}end").text = iso_time(int(max(times)))
        line = ET.SubElement(mark, f"{{{KML_NS}}}LineString")
        ET.SubElement(line, f"{{{KML_NS}}}altitudeMode").text = mode
        ET.SubElement(line, f"{{{KML_NS}}}coordinates").text = _coordinates(run, absolute)
    if located:
        last = located[-1]
        mark = ET.SubElement(doc, f"{{{KML_NS}}}Placemark")
        ET.SubElement(mark, f"{{{KML_NS}}}name").text = "position"
        ET.SubElement(mark, f"{{{KML_NS}}}description").text = f"state={last.get('state')}"
        point = ET.SubElement(mark, f"{{{KML_NS}}}Point")
        ET.SubElement(point, f"{{{KML_NS}}}altitudeMode").text = mode
        ET.SubElement(point, f"{{{KML_NS}}}coordinates").text = _coordinates([last], absolute)
    return _xml(root)
