"""Client-side load on a real `vnps serve`: simulated stations streaming prerecorded frames over WebSocket.

Shared by `scripts/soak.py` and `scripts/bench_streams.py`. Only 127.0.0.1 is ever contacted: the server is
started here, on the loopback address, in its own process (so its CPU time and RSS are its own).
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import websockets

from app.sim.flight import Camera, SimFrame, load_rgb, render_flight
from app.sim.route import CircuitSpec, RouteSpec, make_circuit, make_route

REPO = Path(__file__).resolve().parents[2]
NAIP = REPO / "data" / "naip"
SAMPLE_MAP = NAIP / "m_4709963_se_14_1_20120731.tif"
SAMPLE_FRAMES_FROM = NAIP / "m_4709963_se_14_1_20200831.tif"
SAMPLE_ALTITUDES = (380.0, 480.0)
LOOPBACK = "127.0.0.1"

Frame = tuple[dict[str, float | None], bytes]  # (telemetry fields of the frame header, JPEG)


@dataclass
class Tally:
    """What the clients saw."""

    sent: int = 0
    answered: int = 0
    skipped: int = 0
    dropped: int = 0
    errors: dict[str, int] = field(default_factory=dict)
    stream_ms: list[float] = field(default_factory=list)
    oneshot_ms: list[float] = field(default_factory=list)
    oneshots: int = 0
    oneshots_backlogged: int = 0
    states: dict[str, int] = field(default_factory=dict)  # answered frames by the stream's state
    engine_ms: dict[str, list[float]] = field(default_factory=dict)  # each answered frame's `timing_ms.total`, by state
    latency_ms: dict[str, list[float]] = field(default_factory=dict)  # each answered frame's `latency_ms`, by state
    skipped_by_state: dict[str, int] = field(default_factory=dict)  # frames superseded, by the answered one's state

    def error(self, code: str) -> None:
        """Count one error by its code."""
        self.errors[code] = self.errors.get(code, 0) + 1


def percentile(values: list[float], q: float) -> float:
    """The q-th percentile, NaN for no values."""
    return float(np.percentile(values, q)) if values else float("nan")


def rss_mb(pid: int) -> float:
    """Resident set size of a process, MB (NaN once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds a process has used so far (all its threads)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def sample_loops(n_routes: int, hz: float, frames_per_route: int) -> list[list[Frame]]:
    """Flights over the bundled NAIP sample, rendered from its 2020 image with telemetry (altitude, heading,
    HFOV): (header fields, JPEG) per frame, each played forward then back (the one-shot benchmark's frames)."""
    image, transform = load_rgb(SAMPLE_FRAMES_FROM)
    w, h = image.shape[1] * transform.a, image.shape[0] * -transform.e
    out = []
    for seed in range(n_routes):
        spec = RouteSpec((transform.c + 400, transform.c + w - 400), (transform.f - h + 400, transform.f - 400),
                         length_m=frames_per_route * 30.0 / hz, speed_mps=30.0, fps=hz, altitude_m=SAMPLE_ALTITUDES,
                         seed=100 + seed)
        frames = [({"altitude_m": f.altitude_m, "heading_deg": f.heading_deg, "hfov_deg": 60.0}, f.jpeg)
                  for f in render_flight(image, transform, make_route(spec)[:frames_per_route], Camera(), seed=seed)]
        out.append(frames + frames[-2:0:-1])
    return out


def circuit_flights(n_routes: int, hz: float, lap_m: float = 3770.0, speed_mps: float = 30.0) -> list[list[SimFrame]]:
    """Closed circuits over the bundled NAIP sample, rendered from its 2020 image with telemetry: one lap each,
    with the true poses, so a stream that flies it round and round keeps a physical motion (a loop played back
    and forth reverses at once, which no aircraft does). The default lap is a 600 m radius: at 30 m/s a turn
    of 2.9 degrees/s, 1.5 m/s^2 of lateral acceleration."""
    image, transform = load_rgb(SAMPLE_FRAMES_FROM)
    w, h = image.shape[1] * transform.a, image.shape[0] * -transform.e
    margin = 400.0 + lap_m / (2 * np.pi)
    rng = np.random.default_rng(100)
    out = []
    for seed in range(n_routes):
        centre = (float(rng.uniform(transform.c + margin, transform.c + w - margin)),
                  float(rng.uniform(transform.f - h + margin, transform.f - margin)))
        spec = CircuitSpec(centre, lap_m, speed_mps, hz, SAMPLE_ALTITUDES, float(rng.uniform(0, 2 * np.pi)))
        out.append(list(render_flight(image, transform, make_circuit(spec), Camera(), seed=seed)))
    return out


def sample_circuits(n_routes: int, hz: float, lap_m: float = 3770.0, speed_mps: float = 30.0) -> list[list[Frame]]:
    """`circuit_flights` as the stream benchmark sends them: (header fields: altitude, heading, HFOV; JPEG)."""
    return [[({"altitude_m": f.altitude_m, "heading_deg": f.heading_deg, "hfov_deg": 60.0}, f.jpeg) for f in lap]
            for lap in circuit_flights(n_routes, hz, lap_m, speed_mps)]


def station_starts(routes: list[list[Frame]], n: int) -> list[tuple[list[Frame], int]]:
    """For each of `n` stations: its route (round robin) and the frame it starts at, so the stations that share
    a route fly it spread evenly around the lap rather than as copies of one another."""
    share = -(-n // len(routes))  # stations per route, at most
    return [(routes[i % len(routes)], (i // len(routes)) * len(routes[i % len(routes)]) // share) for i in range(n)]


async def stream(url: str, frames: list[Frame], hz: float, until: float, tally: Tally, first_frame: int = 0) -> None:
    """One station: a frame every 1/hz s until `until`, from frame `first_frame` of the (looped) `frames` on;
    reconnects (counting a drop) if the server closes."""
    seq = 0
    while time.monotonic() < until:
        try:
            async with websockets.connect(url, max_size=2**24, open_timeout=30) as ws:
                json.loads(await asyncio.wait_for(ws.recv(), 30))

                async def receive() -> None:
                    async for raw in ws:
                        message = json.loads(raw)
                        if message["type"] == "fix":
                            tally.answered += 1
                            tally.skipped += int(message["skipped"])
                            tally.stream_ms.append(float(message["latency_ms"]))
                            state = str(message.get("status"))  # the stream's state (`match` is the fix's)
                            tally.states[state] = tally.states.get(state, 0) + 1
                            tally.latency_ms.setdefault(state, []).append(float(message["latency_ms"]))
                            tally.skipped_by_state[state] = (tally.skipped_by_state.get(state, 0)
                                                             + int(message["skipped"]))
                            total = (message.get("timing_ms") or {}).get("total")
                            if isinstance(total, int | float):
                                tally.engine_ms.setdefault(state, []).append(float(total))
                        else:
                            tally.error(f"stream:{message.get('code')}")

                receiver = asyncio.create_task(receive())
                start, first = time.monotonic(), seq
                while time.monotonic() < until and not receiver.done():
                    telemetry, jpeg = frames[(first_frame + seq) % len(frames)]
                    await ws.send(json.dumps({"type": "frame", "seq": seq, "t": seq / hz, **telemetry}))
                    await ws.send(jpeg)
                    seq += 1
                    tally.sent += 1
                    await asyncio.sleep(max(0.0, start + (seq - first) / hz - time.monotonic()))
                if receiver.done():  # the server closed this stream
                    raise websockets.ConnectionClosed(None, None)
                await asyncio.sleep(1.0)  # the last answers
                receiver.cancel()
                return
        except (websockets.ConnectionClosed, OSError, TimeoutError):
            tally.dropped += 1
            await asyncio.sleep(1.0)


async def post_localize(client: httpx.AsyncClient, region_id: str, fields: dict[str, float | None],
                        jpeg: bytes) -> httpx.Response:
    """`POST /v1/localize` of one frame in the region, with the given header fields (None ones left out)."""
    form = {"region_id": region_id, **{k: str(v) for k, v in fields.items() if v is not None}}
    return await client.post("/v1/localize", data=form, files={"image": ("frame.jpg", jpeg, "image/jpeg")})


def ingest_sample(data: Path, name: str) -> str:
    """Ingest the bundled NAIP 2012 map into the data directory `data` with `vnps ingest`; its region id."""
    env = os.environ | {"VNPS_DATA_DIR": str(data), "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-m", "app.cli", "ingest", str(SAMPLE_MAP), "--name", name,
                           "--altitude-m-min", str(SAMPLE_ALTITUDES[0]), "--altitude-m-max", str(SAMPLE_ALTITUDES[1])],
                          cwd=REPO, env=env, capture_output=True, text=True, check=True)
    return str(json.loads(done.stdout.strip().splitlines()[-1])["region"])


def start_server(data: Path, port: int, env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
    """`vnps serve --no-worker` on 127.0.0.1:`port` over `data`, without auth; its log in `data/server.log`."""
    full = os.environ | {"VNPS_DATA_DIR": str(data), "VNPS_AUTH": "false", "PYTHONPATH": str(REPO)} | (env or {})
    log = (data / "server.log").open("wb")
    return subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--no-worker", "--host", LOOPBACK,
                             "--port", str(port)], cwd=REPO, env=full, stdout=log, stderr=subprocess.STDOUT)


def wait_ready(base: str, server: subprocess.Popen[bytes], timeout_s: float = 90.0) -> None:
    """Wait until the server answers /readyz; SystemExit when it dies or takes longer than `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if httpx.get(f"{base}/readyz", timeout=5).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline or server.poll() is not None:
            raise SystemExit("the server did not become ready")
        time.sleep(0.5)


@dataclass(frozen=True)
class Served:
    """A running `vnps serve` over a fresh data directory holding the sample region."""

    process: subprocess.Popen[bytes]
    base: str  # http://127.0.0.1:PORT
    region_id: str
    log: Path  # the server's log (removed with its data directory when the block ends)

    def stream_url(self) -> str:
        """The WebSocket stream URL over the sample region."""
        return f"{self.base.replace('http', 'ws', 1)}/v1/stream?region_id={self.region_id}"


def failures_logged(log: Path, most: int = 5) -> list[str]:
    """The server log's reports of failed frames (`... failed (trace ...)` and the traceback after each), the
    first `most` of them: what an `internal` error was, kept before the log goes with its directory."""
    lines = log.read_text(errors="replace").splitlines() if log.exists() else []
    out: list[str] = []
    for i, line in enumerate(lines):
        if "failed (trace" in line and len(out) < most:
            tail = [line]
            for nxt in lines[i + 1:i + 60]:
                if not nxt.startswith((" ", "Traceback", "\t")) and not nxt.split(":")[0].endswith(("Error", "Exception")):
                    break
                tail.append(nxt)
            out.append("\n".join(tail))
    return out


@contextmanager
def served_sample(port: int, name: str) -> Iterator[Served]:
    """The sample region ingested into a temporary data directory and served on 127.0.0.1:`port` until the
    block ends (then the server is stopped and the directory removed)."""
    with tempfile.TemporaryDirectory(prefix=f"vnps-{name}-") as tmp:
        data = Path(tmp)
        region_id = ingest_sample(data, name)
        server = start_server(data, port)
        try:
            base = f"http://{LOOPBACK}:{port}"
            wait_ready(base, server)
            yield Served(server, base, region_id, data / "server.log")
        finally:
            server.terminate()
            server.wait(20)
