"""The command line of `vnps bridge` (public: extend it, never rename) and its checks.

    vnps bridge --server http://HOST:PORT --region REGION_ID --source SOURCE
                [--key KEY] [--hfov-deg DEG] [--rate HZ]
                [--mavlink CONN] [--mavlink-in CONN] [--mavlink-out CONN]
                [--sysid N] [--compid N] [--gps-id N] [--camera-yaw-offset-deg DEG] [--stale-timeout-s S]
                [--nmea-out DEST]
                [--max-uncertainty-m M] [--gnss-frames N] [--gnss-radius-m M] [--telemetry-age-s S]
                [--send-attitude]

Bad arguments are a `BadArguments` (exit status 2, as argparse's own errors).
"""

from __future__ import annotations

import argparse
import math
import re
from dataclasses import dataclass
from urllib.parse import urlsplit

from app.bridge.mavlink import valid_connection
from app.errors import VNPSError

NMEA_NETWORK = re.compile(r"^(udp|tcp):([^:\s]+):(\d{1,5})$")
NMEA_SERIAL = re.compile(r"^serial:(/dev/[\w./-]+|COM\d+)(,\d{3,7})?$")
DEFAULT_RATE = {"images": 1.0, "video": 5.0, "live": 5.0}


class BadArguments(VNPSError):
    """An argument of `vnps bridge` that cannot be right."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The bridge's flags (README, "Connecting an autopilot")."""
    add = p.add_argument
    add("--server", metavar="http://HOST:PORT", required=True, help="the service")
    add("--region", metavar="REGION_ID", required=True, help="the region to localize in")
    add("--source", metavar="SOURCE", required=True,
        help="a vnps-flight/1 directory, an image directory, a video file, or a stream URL / device "
             "(rtsp://..., /dev/video0)")
    add("--key", metavar="KEY", help="API key (station role)")
    add("--hfov-deg", metavar="DEG", type=float, help="camera HFOV (default: the flight's, else the server's)")
    add("--rate", metavar="HZ", type=float,
        help="frames per second sent (default: a flight by its t, images 1, video at most 5)")
    add("--mavlink", metavar="CONN", help="one link both ways: telemetry in, GPS_INPUT out (e.g. /dev/ttyACM0,57600)")
    add("--mavlink-in", metavar="CONN", help="autopilot telemetry, e.g. udpin:0.0.0.0:14550")
    add("--mavlink-out", metavar="CONN", help="GPS_INPUT out, e.g. udpout:127.0.0.1:14551")
    add("--sysid", metavar="N", type=int, default=1, help="our MAVLink system id (default 1)")
    add("--compid", metavar="N", type=int, default=191, help="our MAVLink component id (default 191: onboard computer)")
    add("--gps-id", metavar="N", type=int, default=0, help="GPS_INPUT gps_id: the autopilot's GPS instance we feed")
    add("--camera-yaw-offset-deg", metavar="DEG", type=float, default=0.0,
        help="camera yaw from the vehicle's nose, clockwise (image top = vehicle yaw + this)")
    add("--stale-timeout-s", metavar="S", type=float, default=2.0,
        help="a fix older than this (from its capture time) is never sent as a fix (default 2)")
    add("--nmea-out", metavar="DEST",
        help="udp:HOST:PORT, tcp:HOST:PORT (a listening socket) or serial:/dev/ttyUSB0,9600")
    add("--max-uncertainty-m", metavar="M", type=float, default=50.0,
        help="a fix whose 95 %% radius exceeds this is sent as no fix (default 50)")
    add("--gnss-frames", metavar="N", type=int, default=3,
        help="consecutive disagreeing frames before a GNSS disagreement is reported (default 3)")
    add("--gnss-radius-m", metavar="M", type=float, default=10.0,
        help="95 %% radius assumed for a GNSS position that reports no accuracy (default 10)")
    add("--telemetry-age-s", metavar="S", type=float, default=1.0,
        help="autopilot telemetry older than this at a frame's time is not used (default 1)")
    add("--send-attitude", action="store_true",
        help="the camera is fixed to the airframe looking down: send the vehicle's roll and pitch (ATTITUDE, turned "
             "by --camera-yaw-offset-deg) as the frame's roll_deg / pitch_deg (needs --mavlink or --mavlink-in)")


@dataclass(frozen=True)
class NmeaDest:
    kind: str  # udp, tcp, serial
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 9600


@dataclass(frozen=True)
class BridgeConfig:
    """The checked arguments."""

    server: str
    region: str
    source: str
    key: str | None
    hfov_deg: float | None
    rate: float | None
    mavlink_in: str | None  # telemetry link (the same string as mavlink_out for --mavlink)
    mavlink_out: str | None
    sysid: int
    compid: int
    gps_id: int
    camera_yaw_offset_deg: float
    stale_timeout_s: float
    nmea: NmeaDest | None
    max_uncertainty_m: float
    gnss_frames: int
    gnss_radius_m: float
    telemetry_age_s: float
    send_attitude: bool = False  # the frame's roll_deg / pitch_deg from ATTITUDE (a camera fixed to the airframe)

    @property
    def bidirectional(self) -> bool:
        return self.mavlink_in is not None and self.mavlink_in == self.mavlink_out


def parse_nmea(dest: str) -> NmeaDest:
    """An --nmea-out destination."""
    if match := NMEA_NETWORK.match(dest):
        port = int(match.group(3))
        if not 0 < port < 65536:
            raise BadArguments(f"--nmea-out {dest!r}: port out of range")
        return NmeaDest(match.group(1), host=match.group(2), port=port)
    if match := NMEA_SERIAL.match(dest):
        return NmeaDest("serial", device=match.group(1), baud=int(match.group(2)[1:]) if match.group(2) else 9600)
    raise BadArguments(f"--nmea-out {dest!r}: expected udp:HOST:PORT, tcp:HOST:PORT or serial:DEVICE[,BAUD]")


def _finite(name: str, value: float | None, lo: float, hi: float) -> None:
    if value is not None and not (math.isfinite(value) and lo <= value <= hi):
        raise BadArguments(f"{name} must be between {lo:g} and {hi:g}, got {value}")


def check(args: argparse.Namespace) -> BridgeConfig:
    """The arguments as a `BridgeConfig`, or `BadArguments` saying what is wrong."""
    url = urlsplit(args.server)
    if url.scheme not in ("http", "https", "ws", "wss") or not url.netloc:
        raise BadArguments(f"--server {args.server!r}: expected http://HOST:PORT")
    if not args.region.strip():
        raise BadArguments("--region must not be empty")
    if args.mavlink and (args.mavlink_in or args.mavlink_out):
        raise BadArguments("give either --mavlink (one link both ways) or --mavlink-in / --mavlink-out")
    for flag, conn in (("--mavlink", args.mavlink), ("--mavlink-in", args.mavlink_in),
                       ("--mavlink-out", args.mavlink_out)):
        if conn is not None and not valid_connection(conn):
            raise BadArguments(f"{flag} {conn!r}: expected udpin:/udpout:/udp:/tcp:/tcpin:HOST:PORT or a serial "
                               "device such as /dev/ttyACM0,57600")
    if args.send_attitude and not (args.mavlink or args.mavlink_in):
        raise BadArguments("--send-attitude needs the autopilot's telemetry: give --mavlink or --mavlink-in")
    _finite("--hfov-deg", args.hfov_deg, 1.0, 170.0)
    _finite("--rate", args.rate, 0.01, 100.0)
    _finite("--camera-yaw-offset-deg", args.camera_yaw_offset_deg, -360.0, 360.0)
    _finite("--stale-timeout-s", args.stale_timeout_s, 0.05, 600.0)
    _finite("--max-uncertainty-m", args.max_uncertainty_m, 0.1, 1e6)
    _finite("--gnss-radius-m", args.gnss_radius_m, 0.1, 1e5)
    _finite("--telemetry-age-s", args.telemetry_age_s, 0.01, 60.0)
    for flag, value, lo, hi in (("--sysid", args.sysid, 1, 255), ("--compid", args.compid, 1, 255),
                                ("--gps-id", args.gps_id, 0, 255), ("--gnss-frames", args.gnss_frames, 1, 1000)):
        if not lo <= value <= hi:
            raise BadArguments(f"{flag} must be between {lo} and {hi}, got {value}")
    return BridgeConfig(
        server=args.server, region=args.region, source=args.source, key=args.key, hfov_deg=args.hfov_deg,
        rate=args.rate, mavlink_in=args.mavlink or args.mavlink_in, mavlink_out=args.mavlink or args.mavlink_out,
        sysid=args.sysid, compid=args.compid, gps_id=args.gps_id, camera_yaw_offset_deg=args.camera_yaw_offset_deg,
        stale_timeout_s=args.stale_timeout_s, nmea=parse_nmea(args.nmea_out) if args.nmea_out else None,
        max_uncertainty_m=args.max_uncertainty_m, gnss_frames=args.gnss_frames, gnss_radius_m=args.gnss_radius_m,
        telemetry_age_s=args.telemetry_age_s, send_attitude=args.send_attitude,
    )
