"""NMEA out of `vnps bridge`: GGA, RMC and GST over UDP and TCP, parsed with pynmea2 (checksums checked) and
compared with the service's fixes."""

from __future__ import annotations

import datetime as dt
import math
import os
import select
import socket
import threading
import time
from typing import Any

import numpy as np
import pynmea2
import pytest
from support import ServerThread, free_port

from app.bridge.nmea import ellipse, sentence, sentences
from app.sim.recording import Flight

from .conftest import sessions_in, url
from .feed import FeedRecorder
from .recorded import bridge, start_bridge

SIGMA_95 = 2.4477


def hhmmss(time_usec: int) -> dt.time:
    """The NMEA time of a capture time (hundredths of a second)."""
    stamp = dt.datetime.fromtimestamp(time_usec / 1e6, dt.UTC)
    return stamp.replace(microsecond=stamp.microsecond // 10000 * 10000).timetz()  # pynmea2's times are UTC-aware


def degrees(value: str, hemisphere: str) -> float:
    """ddmm.mmmm / dddmm.mmmm as signed degrees."""
    whole = int(float(value) / 100)
    return (whole + (float(value) - whole * 100) / 60.0) * (-1 if hemisphere in "SW" else 1)


class UdpListener:
    """Collects the datagrams sent to 127.0.0.1:port."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.lines: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.lines.append(self.sock.recv(1024).decode("ascii"))
            except TimeoutError:
                continue

    def __enter__(self) -> UdpListener:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        self.sock.close()


def test_nmea_over_udp_holds_the_fixes(server: ServerThread, naip_region: Any, told_flight: Flight) -> None:
    with FeedRecorder(server.ws_url) as feed, UdpListener() as nmea:
        run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(told_flight.root),
                     "--nmea-out", f"udp:127.0.0.1:{nmea.port}", "--rate", "4")
        assert run.returncode == 0, run.stderr
        (session_id,) = sessions_in(run.stderr)
        fixes = [f for f in feed.wait_fixes(1) if f["session_id"] == session_id]
        time.sleep(0.3)
    parsed = [pynmea2.parse(line.strip(), check=True) for line in nmea.lines]  # raises on a bad checksum
    assert all(line.endswith("\r\n") and len(line) <= 82 for line in nmea.lines)
    by_kind: dict[str, dict[dt.time, Any]] = {"GGA": {}, "RMC": {}, "GST": {}}
    for p in parsed:
        by_kind[p.sentence_type][p.timestamp] = p
    valid = 0
    for fix in fixes:
        when = hhmmss(fix["time_usec"])
        gga, rmc = by_kind["GGA"][when], by_kind["RMC"][when]
        ok = fix["status"] == "tracking" and fix["match"] != "ambiguous" and fix["uncertainty_m"] <= 50
        assert (int(gga.gps_qual), rmc.status) == ((1, "A") if ok else (0, "V")), fix
        if not ok:
            assert gga.lat == "" and when not in by_kind["GST"]
            continue
        valid += 1
        for value, hemisphere, want in ((gga.lat, gga.lat_dir, fix["lat"]), (gga.lon, gga.lon_dir, fix["lon"]),
                                        (rmc.lat, rmc.lat_dir, fix["lat"]), (rmc.lon, rmc.lon_dir, fix["lon"])):
            assert degrees(value, hemisphere) == pytest.approx(want, abs=1e-8)  # 7 decimals of a minute
        assert float(gga.horizontal_dil) == pytest.approx(fix["uncertainty_m"] / SIGMA_95, abs=0.006)
        assert gga.altitude is None and gga.num_sats == "12"
        velocity = fix["velocity_mps"]
        if velocity is not None:
            assert float(rmc.spd_over_grnd) == pytest.approx(math.hypot(velocity["east"], velocity["north"]) * 3600 / 1852,
                                                             abs=0.006)
            course = math.degrees(math.atan2(velocity["east"], velocity["north"])) % 360
            assert float(rmc.true_course) == pytest.approx(course, abs=0.006)
        gst = by_kind["GST"][when]
        cov = fix["covariance_m2"]
        major = math.sqrt(max(np.linalg.eigvalsh(np.array([[cov["ee"], cov["en"]], [cov["en"], cov["nn"]]]))))
        assert float(gst.std_dev_major) == pytest.approx(major, abs=0.006)
        assert float(gst.std_dev_major) * SIGMA_95 == pytest.approx(fix["uncertainty_m"], abs=0.02)
        assert float(gst.std_dev_latitude) == pytest.approx(math.sqrt(cov["nn"]), abs=0.006)
        assert float(gst.std_dev_longitude) == pytest.approx(math.sqrt(cov["ee"]), abs=0.006)
    assert valid >= 12 and len(fixes) >= 52


def test_nmea_over_tcp_reaches_a_connected_client(server: ServerThread, naip_region: Any, told_flight: Flight) -> None:
    port = free_port()
    process = start_bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(told_flight.root),
                           "--nmea-out", f"tcp:127.0.0.1:{port}", "--rate", "6")
    received = b""
    try:
        deadline = time.monotonic() + 30
        while True:  # the bridge listens once it has started
            try:
                client = socket.create_connection(("127.0.0.1", port), timeout=1)
                break
            except OSError:
                assert time.monotonic() < deadline and process.poll() is None, "the bridge never listened"
                time.sleep(0.1)
        with client:
            client.settimeout(1.0)
            while process.poll() is None and time.monotonic() < deadline + 60:
                try:
                    received += client.recv(65536)
                except TimeoutError:
                    continue
    finally:
        _, log = process.communicate(timeout=60)
    assert process.returncode == 0, log
    lines = [line for line in received.decode("ascii").split("\r\n") if line]
    parsed = [pynmea2.parse(line, check=True) for line in lines]
    kinds = [p.sentence_type for p in parsed]
    assert kinds.count("GGA") >= 10 and kinds.count("RMC") == kinds.count("GGA") and "GST" in kinds


def test_sentences_checksums_and_the_error_ellipse() -> None:
    # the classic example sentence of the NMEA literature
    assert sentence("GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,") == \
        "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n"
    major, minor, bearing = ellipse({"ee": 9.0, "en": 0.0, "nn": 1.0})  # long east-west
    assert (major, minor, bearing) == pytest.approx((3.0, 1.0, 90.0))
    major, minor, bearing = ellipse({"ee": 1.0, "en": 0.0, "nn": 4.0})
    assert (major, minor, bearing) == pytest.approx((2.0, 1.0, 0.0))
    major, minor, bearing = ellipse({"ee": 2.5, "en": 1.5, "nn": 2.5})  # along north-east
    assert (major, minor, bearing) == pytest.approx((2.0, 1.0, 45.0))


def test_hostile_fix_values_do_not_break_the_sentences() -> None:
    fix = {"type": "fix", "status": "tracking", "match": "ok", "lat": -33.5, "lon": 151.25, "uncertainty_m": 4.8954,
           "time_usec": 1_790_000_000_250_000, "covariance_m2": {"ee": "wide", "en": None, "nn": math.nan},
           "velocity_mps": {"east": math.inf, "north": 1.0}, "altitude_msl_m": "high"}
    lines = sentences(fix, 50.0)
    gga, rmc, gst = (pynmea2.parse(line.strip(), check=True) for line in lines)
    assert (gga.lat_dir, gga.lon_dir, gga.altitude) == ("S", "E", None)
    assert degrees(gga.lat, gga.lat_dir) == pytest.approx(-33.5) and degrees(gga.lon, gga.lon_dir) == pytest.approx(151.25)
    assert rmc.spd_over_grnd is None and rmc.true_course is None  # an infinite velocity is no velocity
    assert float(gst.std_dev_major) == float(gst.std_dev_minor) == pytest.approx(2.0, abs=0.006)  # the 95 % circle
    assert [pynmea2.parse(x.strip()).sentence_type for x in sentences({"time_usec": 0}, 50.0)] == ["GGA", "RMC"]


def test_nmea_over_a_serial_port(server: ServerThread, naip_region: Any, told_flight: Flight) -> None:
    """A pseudo-terminal stands in for the serial cable: pyserial writes one end, the test reads the other."""
    master, slave = os.openpty()
    received = bytearray()
    stop = threading.Event()

    def read() -> None:
        while not stop.is_set():
            if select.select([master], [], [], 0.2)[0]:
                received.extend(os.read(master, 4096))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(told_flight.root),
                     "--nmea-out", f"serial:{os.ttyname(slave)},115200", "--rate", "10")
        time.sleep(0.3)
    finally:
        stop.set()
        reader.join(5)
        os.close(master)
        os.close(slave)
    assert run.returncode == 0, run.stderr
    lines = [line for line in received.decode("ascii", errors="replace").split("\r\n") if line.startswith("$")]
    parsed = [pynmea2.parse(line, check=True) for line in lines]
    assert sum(p.sentence_type == "GGA" for p in parsed) >= 25
    assert any(p.sentence_type == "GGA" and int(p.gps_qual) == 1 for p in parsed)
