"""CPU per frame of a stream without region_id against one pinned to its region, in one process.

The two regions are the handover test's (tests/neighbours.py: the 2012 NAIP tile cut in two, the eastern part
in the next UTM zone); the flight is its eastward crossing, rendered from the 2020 image, stopped before the
handover so that both sessions see the same frames in the same region once locked.

    python scripts/bench_roaming.py [--frames 100] [--repeats 2] [--data DIR]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]  # the test helpers that cut the regions

from neighbours import east_tif, tile_x, west_tif  # noqa: E402
from support import DEMO_ALTITUDES, NAIP_2020, SHIPPED_MODELS, ingest, make_settings  # noqa: E402

from app.localize.engine import Engine  # noqa: E402
from app.localize.frame import Telemetry, decode_image  # noqa: E402
from app.services import open_services  # noqa: E402
from app.sim.flight import Camera, load_rgb, render_flight  # noqa: E402
from app.sim.route import Pose  # noqa: E402


def main() -> None:
    """Ingest the two regions (unless `--data` holds them), then time both kinds of session."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100, choices=range(20, 101), metavar="20..100")
    parser.add_argument("--repeats", type=int, default=2, choices=range(1, 6), metavar="1..5")
    parser.add_argument("--data", type=Path, help="a data dir with the two regions (default: a fresh one)")
    args = parser.parse_args()
    data = args.data or Path(tempfile.mkdtemp(prefix="roaming-"))
    settings = make_settings(data / "data", SHIPPED_MODELS)
    with open_services(settings, ort_threads=1) as services:
        stores, engine = services.stores, services.engine
        if not stores.regions.list_regions():
            for name, tif in (("west", west_tif(data / "west.tif")), ("east", east_tif(data / "east.tif"))):
                ingest(stores, settings, services.encoders, tif, name, altitude_m_min=DEMO_ALTITUDES[0],
                       altitude_m_max=DEMO_ALTITUDES[1])
        west = next(r.id for r in stores.regions.list_regions() if r.name == "west")
        run(engine, west, args.frames, args.repeats)


def run(engine: Engine, west: str, frames_n: int, repeats: int) -> None:
    """Fly the frames through a pinned and a roaming session, `repeats` times; print median CPU per state."""
    image, transform = load_rgb(NAIP_2020)
    y = transform.f + image.shape[0] * transform.e / 2
    poses = [Pose(0.5 * i, tile_x(100) + 15.0 * i, y, 420.0, 90.0) for i in range(frames_n)]
    frames = [(decode_image(f.jpeg), Telemetry(f.altitude_m, f.heading_deg, 60.0), f.pose.t)
              for f in render_flight(image, transform, poses, Camera(), seed=3)]
    for repeat in range(repeats):
        for name, region_id in (("pinned", west), ("roaming", None)):
            session_id, session = engine.open_session(region_id)
            times: dict[str, list[float]] = {}
            for rgb, telemetry, t in frames:
                t0 = time.perf_counter()
                state = session.process(rgb, telemetry, t).state
                times.setdefault(state, []).append((time.perf_counter() - t0) * 1e3)
            engine.close_session(session_id)
            summary = ", ".join(f"{state} {len(v)} frames, median {statistics.median(v):.1f} ms"
                                for state, v in times.items())
            print(f"run {repeat + 1} {name}: {summary}")


if __name__ == "__main__":
    main()
