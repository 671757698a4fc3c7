"""`vnps bridge`: frames from a camera or a recording in, the service's fixes out to an autopilot.

    source (flight dir / images / video / stream) --frames--> the service's /v1/stream (app.client)
    autopilot --MAVLink telemetry (ATTITUDE, GLOBAL_POSITION_INT, DISTANCE_SENSOR, SYSTEM_TIME)--> frame headers
    fixes --> MAVLink GPS_INPUT and/or NMEA GGA + RMC + GST (UDP, TCP, serial)
    autopilot GNSS (GPS_RAW_INT / GPS2_RAW / GLOBAL_POSITION_INT) vs fixes --> STATUSTEXT, log, session report

Modules: `args` (the public command line and its checks), `sources` (frame sources) and `metadata` (XMP
heights and headings of still images), `telemetry` (autopilot state matched to frames by time), `mavlink`
(links), `gps_input` (a fix as GPS_INPUT, and GPS time), `nmea` (sentences) and `nmea_out` (UDP, TCP, serial),
`outputs` (what goes out per answer: the stale-fix rules), `gnss` (the GNSS monitor), `runner` (the loop that
ties them together), `command` (the `vnps bridge` command and its exit statuses), `clock`.
"""
