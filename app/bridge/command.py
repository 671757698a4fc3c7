"""`vnps bridge` in the `vnps` command line: open everything, run, and turn failures into exit statuses.

Exit status: 0 at the end of a finite source, after the last fix went out; 2 on bad arguments (argparse's
and `BadArguments`/`BadSource`, printed as `error: ...`); 1 when the bridge cannot go on, with one of these
messages on stderr: `error: cannot open the MAVLink ... link ...`, `error: cannot open NMEA ...` / `cannot
listen for NMEA clients ...`, `error: OpenCV cannot open the video ...`, `error: the video stream ... sent no
frame for 10 s` / `... ended`, `error: the server refused the stream: ...` (an unknown region, a bad key),
`error: the service at URL answered no frame`; 130 when interrupted.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys

from app.bridge.args import add_arguments, check
from app.config import Settings

log = logging.getLogger("vnps.bridge")
HELP = "Stream a camera or a recording to the service and feed its fixes to an autopilot (MAVLink GPS_INPUT, NMEA)."
EXAMPLE = ("vnps bridge --server http://127.0.0.1:8000 --region 1a2b3c4d5e6f --source /dev/video0 "
           "--mavlink /dev/ttyACM0,57600 --nmea-out udp:127.0.0.1:10110")


def configure(p: argparse.ArgumentParser) -> None:
    """Add the bridge's flags to its sub-parser."""
    add_arguments(p)


def cmd_bridge(args: argparse.Namespace, settings: Settings) -> int:
    """Run the bridge until its source ends (see the module docstring for the exit statuses)."""
    from app.bridge.args import DEFAULT_RATE
    from app.bridge.mavlink import Link, LinkFailed
    from app.bridge.nmea_out import NmeaOut, NmeaOutFailed, open_nmea
    from app.bridge.outputs import Outputs
    from app.bridge.runner import Bridge, BridgeStopped
    from app.bridge.sources import SourceFailed, open_source
    from app.bridge.telemetry import AutopilotState

    config = check(args)  # BadArguments: exit status 2
    rate = config.rate or DEFAULT_RATE["video"]
    links: list[Link] = []
    nmea: NmeaOut | None = None
    source = None
    try:
        source = open_source(config.source, 1.0 / rate)  # BadSource: exit status 2
        state = AutopilotState(config.telemetry_age_s) if config.mavlink_in else None
        telemetry_link: Link | None = None
        out_link: Link | None = None
        if config.mavlink_in:
            telemetry_link = Link(config.mavlink_in, config.sysid, config.compid,
                                  "autopilot" if config.bidirectional else "telemetry").open()
            links.append(telemetry_link)
        if config.mavlink_out:
            if config.bidirectional:
                out_link = telemetry_link
            else:
                out_link = Link(config.mavlink_out, config.sysid, config.compid, "GPS_INPUT").open()
                links.append(out_link)
        if config.nmea is not None:
            nmea = open_nmea(config.nmea)
        if telemetry_link is not None and state is not None:
            telemetry_link.start(state.handle)
        if out_link is not None and out_link is not telemetry_link:
            out_link.start(None)  # drained, so that the autopilot's replies do not pile up
        outputs = Outputs(out_link, nmea, config.gps_id, config.max_uncertainty_m, config.stale_timeout_s)
        log.info("bridge: %s -> %s region %s; GPS_INPUT %s, NMEA %s, telemetry %s", source.name, config.server,
                 config.region, config.mavlink_out or "off", args.nmea_out or "off", config.mavlink_in or "off")
        bridge = Bridge(config, source, outputs, telemetry_link, out_link or telemetry_link, state)
        asyncio.run(bridge.run())
        return 0
    except (LinkFailed, NmeaOutFailed, SourceFailed, BridgeStopped) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        log.info("interrupted")
        return 130
    finally:
        for link in links:
            link.close()
        if nmea is not None:
            nmea.close()
        if source is not None:
            source.close()
