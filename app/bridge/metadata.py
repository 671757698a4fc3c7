"""GPS-free metadata of a still image: the camera's height above ground and heading from its XMP packet.

Drone cameras write an XMP packet (plain XML inside the JPEG) with the flight's relative altitude and the
gimbal or flight yaw (DJI: `drone-dji:RelativeAltitude`, `GimbalYawDegree`, `FlightYawDegree`). Positions
in the metadata are never read: the point of the bridge is to find them. Values are checked (finite, in
range) and dropped otherwise.
"""

from __future__ import annotations

import math
import re

XMP_START, XMP_END = b"<x:xmpmeta", b"</x:xmpmeta>"
MAX_SCAN = 1 << 20  # the packet sits near the start of the file
ALTITUDE_KEYS = ("RelativeAltitude",)
HEADING_KEYS = ("GimbalYawDegree", "FlightYawDegree")


def _value(xmp: str, key: str) -> float | None:
    # attribute form (key="+12.3") or element form (<ns:key>12.3</ns:key>)
    match = re.search(rf'[:\s]{key}\s*=\s*"([^"]*)"', xmp) or re.search(rf":{key}>([^<]*)<", xmp)
    if match is None:
        return None
    try:
        value = float(match.group(1).strip())
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def xmp_packet(data: bytes) -> str | None:
    """The XMP packet of an image file's bytes, if it has one."""
    head = data[:MAX_SCAN]
    start = head.find(XMP_START)
    end = head.find(XMP_END, start)
    if start < 0 or end < 0:
        return None
    return head[start:end + len(XMP_END)].decode("utf-8", errors="replace")


def image_telemetry(data: bytes) -> dict[str, float]:
    """`altitude_m` and `heading_deg` from an image's XMP packet, where present and plausible."""
    xmp = xmp_packet(data)
    if xmp is None:
        return {}
    out: dict[str, float] = {}
    altitude = next((v for k in ALTITUDE_KEYS if (v := _value(xmp, k)) is not None), None)
    if altitude is not None and 0.5 <= altitude <= 20000:
        out["altitude_m"] = altitude
    heading = next((v for k in HEADING_KEYS if (v := _value(xmp, k)) is not None), None)
    if heading is not None and abs(heading) <= 720:
        out["heading_deg"] = heading % 360.0
    return out
