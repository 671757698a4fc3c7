"""The bridge's loop: pace the source, stamp and annotate each frame, stream it, send each fix on.

Three asyncio tasks and the links' reader threads:
- `_produce` reads the source in a thread, paces it and leaves the newest frame in a one-frame slot (a frame
  the stream could not take in time is dropped, never queued);
- `_stream` takes the slot's frame, adds the autopilot's heading and height (and with --send-attitude the
  camera's roll and pitch) at its capture time, sends it
  through a `ReconnectingStream` and hands the answer to the outputs and the GNSS monitor;
- `_tick` sends our HEARTBEAT and the "no position" keepalive once a second and watches the telemetry.
A service outage only costs frames: the MAVLink and NMEA outputs go on, and nothing waits on the service.
"""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass, field
from typing import Any

from app.bridge.args import DEFAULT_RATE, BridgeConfig
from app.bridge.clock import now_usec
from app.bridge.gnss import GnssChange, GnssMonitor
from app.bridge.mavlink import Link
from app.bridge.outputs import Outputs
from app.bridge.sources import FrameSource, Pacing, SourceFrame
from app.bridge.telemetry import AutopilotState, camera_attitude
from app.client import AsyncClient, Backoff, ReconnectingStream, StreamRefused
from app.client.errors import APIError

log = logging.getLogger("vnps.bridge")
TICK_S = 0.2
ANSWER_TIMEOUT_S = 10.0
TELEMETRY_WAIT_S = 3.0  # before the first frame, wait this long at most for the autopilot to speak
PROGRESS_S = 10.0  # a progress line this often


class BridgeStopped(Exception):
    """The bridge cannot go on (exit status 1); the message says why."""


@dataclass
class Stats:
    frames: int = 0  # taken from the source
    dropped: int = 0  # replaced in the slot before they could be sent
    sent: int = 0  # sent to the service
    answers: int = 0  # fixes (and errors) that came back
    lost: int = 0  # sent while the connection broke, or skipped while the service was unreachable
    gnss_reports: list[str] = field(default_factory=list)


class Bridge:
    """One run of `vnps bridge` over an opened source, links and NMEA output."""

    def __init__(self, config: BridgeConfig, source: FrameSource, outputs: Outputs, telemetry_link: Link | None,
                 status_link: Link | None, state: AutopilotState | None) -> None:
        self.config, self.source, self.outputs = config, source, outputs
        self.telemetry_link, self.status_link, self.state = telemetry_link, status_link, state
        self.monitor = GnssMonitor(config.gnss_frames, config.gnss_frames, config.gnss_radius_m)
        self.stats = Stats()
        self._slot: SourceFrame | None = None
        self._ready = asyncio.Event()
        self._done = False
        self._silent = False
        self.session_id: str | None = None

    # --- the source --------------------------------------------------------------------------------

    def _interval(self) -> float | None:
        pacing, rate = self.source.pacing, self.config.rate
        if rate is None:
            rate = DEFAULT_RATE.get(pacing.value)
        return None if rate is None else 1.0 / rate

    async def _produce(self) -> None:
        try:
            await self._pace()
        finally:
            self._done = True
            self._ready.set()

    async def _pace(self) -> None:
        if self.state is not None:  # the first frames should not go without the autopilot's heading and height
            deadline = time.monotonic() + TELEMETRY_WAIT_S
            while self.state.last_heard_usec is None and time.monotonic() < deadline:
                await asyncio.sleep(0.05)
        frames = self.source.frames()
        pacing, interval = self.source.pacing, self._interval()
        start = last_due = time.monotonic()
        first_t: float | None = None
        index = 0
        while (frame := await asyncio.to_thread(next, frames, None)) is not None:
            first_t = frame.t if first_t is None else first_t
            if pacing is Pacing.VIDEO or (pacing is Pacing.FLIGHT and interval is None):
                due = start + (frame.t - first_t)  # the recording's own pace
            elif pacing is Pacing.LIVE:
                due = time.monotonic() if index == 0 or interval is None else max(time.monotonic(), last_due + interval)
            else:
                due = start + index * (interval or 0.0)
            last_due = due
            await asyncio.sleep(max(0.0, due - time.monotonic()))
            frame.captured_usec = frame.captured_usec or now_usec()  # a recording is replayed as if live
            index += 1
            self.stats.frames += 1
            if self._slot is not None:
                self.stats.dropped += 1
            self._slot = frame
            self._ready.set()

    # --- the stream --------------------------------------------------------------------------------

    def header(self, frame: SourceFrame) -> dict[str, Any]:
        """The frame's stream header: capture time, camera HFOV and, from the autopilot or the source, telemetry."""
        assert frame.captured_usec is not None
        header: dict[str, Any] = {"seq": frame.seq, "t": round(frame.t, 6), "time_usec": frame.captured_usec}
        hfov = self.config.hfov_deg or frame.telemetry.get("hfov_deg") or self.source.hfov_deg
        if hfov is not None:
            header["hfov_deg"] = hfov
        if self.state is not None:  # the autopilot's telemetry replaces the source's
            now = self.state.at(frame.captured_usec)
            turn = self.config.camera_yaw_offset_deg
            if self.config.send_attitude and now.roll_deg is not None and now.pitch_deg is not None:
                # the camera's own yaw-pitch-roll angles; the service refuses a frame tilted past its limits
                turn, pitch, roll = camera_attitude(now.roll_deg, now.pitch_deg, self.config.camera_yaw_offset_deg)
                header["roll_deg"], header["pitch_deg"] = round(roll, 3), round(pitch, 3)
            if now.heading_deg is not None:
                header["heading_deg"] = round((now.heading_deg + turn) % 360.0, 3)
            if now.altitude_m is not None:
                header["altitude_m"] = round(now.altitude_m, 3)
        else:
            header |= {k: frame.telemetry[k] for k in ("altitude_m", "heading_deg", "roll_deg", "pitch_deg")
                       if k in frame.telemetry}
        return header

    async def _stream(self, client: AsyncClient) -> None:
        stream = ReconnectingStream(client, self.config.region, timeout=ANSWER_TIMEOUT_S,
                                    camera_yaw_offset_deg=self.config.camera_yaw_offset_deg,
                                    backoff=Backoff(0.5, 5.0), on_session=self._on_session, on_down=self._on_down)
        try:
            while True:
                if self._slot is None:
                    if self._done:
                        return
                    self._ready.clear()
                    await self._ready.wait()
                    continue
                frame, self._slot = self._slot, None
                header = self.header(frame)
                log.debug("frame %s: %s", frame.seq, header)
                answer = await stream.send(header, frame.image)
                if answer is None:
                    self.stats.lost += 1
                    continue
                self.stats.sent += 1
                self.stats.answers += 1
                await self._answered(client, header, answer)
        finally:
            await stream.close()

    def _on_session(self, hello: dict[str, Any]) -> None:
        self.session_id = str(hello.get("session_id"))
        log.info("session %s open on region %s", self.session_id, hello.get("region_id"))

    def _on_down(self, reason: str) -> None:
        log.warning("service unreachable (%s): frames are dropped until it is back; the autopilot gets no "
                    "position meanwhile", reason)

    async def _answered(self, client: AsyncClient, header: dict[str, Any], answer: dict[str, Any]) -> None:
        if answer.get("type") != "fix":
            log.warning("frame %s: %s (%s)", header["seq"], answer.get("message"), answer.get("code"))
            return
        if answer.get("seq") != header["seq"]:  # one frame in flight at a time: anything else is not its answer
            log.warning("frame %s: the answer is for frame %r; dropped", header["seq"], answer.get("seq"))
            return
        answer["time_usec"] = header["time_usec"]  # the capture time is ours: the fix is of that instant
        valid = self.outputs.send_answer(answer, send_yaw="heading_deg" not in header, now_usec=now_usec())
        log.debug("frame %s: %s %s sent as %s", header["seq"], answer.get("status"), answer.get("match"),
                  "fix" if valid else "no position")
        if valid and self.state is not None:
            change = self.monitor.update(answer, self.state.gnss_at(int(answer["time_usec"]), self._gnss_sources()))
            if change is not None:
                await self._report(client, change)

    # --- GNSS monitoring ---------------------------------------------------------------------------

    def _gnss_sources(self) -> tuple[str, ...]:
        """The autopilot's GNSS messages to compare with, best first: raw receivers we do not feed; the EKF's
        position only when we feed it nothing (else it holds our own fixes)."""
        if self.config.mavlink_out is None:
            return ("GPS_RAW_INT", "GPS2_RAW", "GLOBAL_POSITION_INT")
        ours = {0: "GPS_RAW_INT", 1: "GPS2_RAW"}.get(self.config.gps_id)
        return tuple(s for s in ("GPS_RAW_INT", "GPS2_RAW") if s != ours)

    async def _report(self, client: AsyncClient, change: GnssChange) -> None:
        fields = (f"gnss={change.state} distance_m={change.distance_m:.1f} fix_radius_m={change.fix_radius_m:.1f} "
                  f"gnss_radius_m={change.gnss_radius_m:.1f} frames={change.frames} source={change.sample.source}")
        self.stats.gnss_reports.append(change.state)
        if change.state == "disagree":
            log.warning("GNSS disagrees with the visual fix: %s", fields)
        else:
            log.info("GNSS agrees with the visual fix: %s", fields)
        if self.status_link is not None:
            self.status_link.send_statustext("warning" if change.state == "disagree" else "info", change.text())
        if self.session_id is not None:
            try:
                await client.report_gnss(self.session_id, change.report())
            except (APIError, OSError) as exc:
                log.warning("could not record the GNSS report on session %s: %s", self.session_id, exc)

    # --- once a second -----------------------------------------------------------------------------

    async def _tick(self) -> None:
        last_beat = 0.0
        started = last_progress = time.monotonic()
        while True:
            now = time.monotonic()
            if now - last_progress >= PROGRESS_S:
                last_progress = now
                c = self.outputs.counts
                log.info("progress: %d frames, %d answered, %d fixes sent, %d no-position, GNSS %s", self.stats.frames,
                         self.stats.answers, c.fixes, c.no_fix + c.keepalive, self.monitor.state)
            if now - last_beat >= 1.0:
                last_beat = now
                for link in {id(x): x for x in (self.outputs.link, self.telemetry_link) if x is not None}.values():
                    link.send_heartbeat()
                self._watch_telemetry(now - started)
            self.outputs.keepalive(now_usec())
            await asyncio.sleep(TICK_S)

    def _watch_telemetry(self, running_s: float) -> None:
        if self.state is None:
            return
        heard = self.state.last_heard_usec
        silent_s = (now_usec() - heard) / 1e6 if heard is not None else running_s
        limit = max(2.0, 2 * self.config.telemetry_age_s)
        if silent_s > limit and not self._silent:
            self._silent = True
            log.warning("autopilot telemetry silent for %.1f s: frames go without its heading and height", silent_s)
        elif silent_s <= limit and self._silent:
            self._silent = False
            log.info("autopilot telemetry back")
        if self.state.clock_note:
            log.debug(self.state.clock_note)

    # --- the whole run -----------------------------------------------------------------------------

    async def run(self) -> None:
        """Stream the source to its end (raises BridgeStopped when that cannot be done)."""
        async with AsyncClient(self.config.server, self.config.key, timeout=ANSWER_TIMEOUT_S) as client:
            producer = asyncio.create_task(self._produce())
            ticker = asyncio.create_task(self._tick())
            try:
                await self._stream(client)
                await producer  # re-raises a source failure
            except StreamRefused as exc:
                raise BridgeStopped(f"{exc.detail} ({exc.code})") from exc  # "the server refused the stream: ..."
            finally:
                for task in (producer, ticker):
                    task.cancel()
                await asyncio.gather(producer, ticker, return_exceptions=True)
        c = self.outputs.counts
        log.info("done: %d frames, %d answered, %d dropped, %d lost to outages; sent %d fixes, %d no-position "
                 "(%d stale), %d keepalives", self.stats.frames, self.stats.answers, self.stats.dropped,
                 self.stats.lost, c.fixes, c.no_fix, c.stale, c.keepalive)
        if self.stats.answers == 0:
            raise BridgeStopped(f"the service at {self.config.server} answered no frame")
