"""The one client of the VNPS API for code outside the server: HTTP and the WebSocket stream, sync and async.

    with Client("http://127.0.0.1:8000", api_key=KEY) as vnps:
        region = vnps.add_region("map.tif", "field", altitude_m_min=80, altitude_m_max=150)
        fix = vnps.localize(region["id"], jpeg, altitude_m=120, roll_deg=2.5, pitch_deg=-1.0)
        with vnps.stream(region["id"]) as stream:
            for answer in stream.send_all(frames):  # (header, image) pairs in, `fix`/`error` messages out
                ...
            answer = stream.send(frame_header(7, 3.5, altitude_m=120, roll_deg=2.5, pitch_deg=-1.0), jpeg)

`AsyncClient` has the same methods as coroutines (`async with client.stream(id) as stream`, `async for`);
`ReconnectingStream` reopens a stream with backoff when the service goes away (what `vnps bridge` uses);
`sessions`, `session`, `track` (GeoJSON, GPX or KML) and `report_gnss` read and annotate sessions.
Only the standard library, httpx and websockets: nothing from the server side.
"""

from app.client.errors import APIError, JobFailed, StreamRefused
from app.client.http import AsyncClient, Client, GridFields, OneShotFields, Prior, Progress
from app.client.reconnect import Backoff, ReconnectingStream
from app.client.stream import JSON, AsyncStream, Frame, Stream, frame_header, stream_url

__all__ = ["JSON", "APIError", "AsyncClient", "AsyncStream", "Backoff", "Client", "Frame", "GridFields", "JobFailed",
           "OneShotFields", "Prior", "Progress", "ReconnectingStream", "Stream", "StreamRefused", "frame_header",
           "stream_url"]
