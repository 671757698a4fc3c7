"""Frame sources: a directory of images with XMP heights and headings through the bridge, and a stream
read by its own thread (newest frame first, its capture time, its end)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest
from support import ServerThread

from app.bridge.sources import FlightSource, ImageDirSource, LiveSource, Pacing, SourceFailed, VideoFileSource, open_source
from app.sim.recording import Flight

from .conftest import sessions_in, url
from .feed import FeedRecorder
from .recorded import ALTITUDE_M, HEADING_DEG, Straight, bridge, write_video


def with_xmp(jpeg: bytes, altitude_m: float, yaw_deg: float) -> bytes:
    """A JPEG with a DJI-style XMP packet (APP1) right after its start marker."""
    xmp = (f'<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF><rdf:Description drone-dji:RelativeAltitude="+{altitude_m:.2f}"'
           f' drone-dji:GimbalYawDegree="{yaw_deg - 360:.1f}"/></rdf:RDF></x:xmpmeta>').encode()
    body = b"http://ns.adobe.com/xap/1.0/\x00" + xmp
    return jpeg[:2] + b"\xff\xe1" + (len(body) + 2).to_bytes(2, "big") + body + jpeg[2:]


def test_an_image_directory_with_xmp_goes_through_the_bridge(server: ServerThread, naip_region: Any,
                                                             told_flight: Flight, tmp_path: Path) -> None:
    images = tmp_path / "images"
    images.mkdir()
    for f in told_flight.frames[:24]:
        (images / f"IMG_{f.seq:04d}.JPG").write_bytes(with_xmp(told_flight.jpeg(f), ALTITUDE_M, HEADING_DEG))
    (images / "notes.txt").write_text("not an image")
    with FeedRecorder(server.ws_url) as feed:
        run = bridge("--server", url(server), "--region", naip_region[1].id, "--source", str(images), "--rate", "5",
                     "--hfov-deg", "60")
        assert run.returncode == 0, run.stderr
        (session_id,) = sessions_in(run.stderr)
        fixes = [f for f in feed.wait_fixes(1) if f["session_id"] == session_id]
    assert "24 images in" in run.stderr
    seqs = [f["seq"] for f in fixes]
    assert seqs == sorted(set(seqs)) and len(seqs) >= 22 and set(seqs) <= set(range(24))  # name order
    located = [f for f in fixes if f["lat"] is not None]
    assert len(located) >= 20 and all(f["altitude_m"] == pytest.approx(ALTITUDE_M) for f in located)  # from the XMP
    assert sum(f["status"] == "tracking" for f in fixes) >= 7


def test_a_stream_source_reads_in_its_own_thread(tmp_path: Path) -> None:
    video = write_video(tmp_path / "live.avi", Straight(6), fps=50.0)
    source = LiveSource(str(video))  # a file played as a stream: read as fast as it decodes
    got = []
    try:
        with pytest.raises(SourceFailed, match="ended"):
            for frame in source.frames():
                got.append(frame)
                time.sleep(0.05)  # slower than the stream: older frames are skipped, never queued
    finally:
        source.close()
    assert got and all(f.captured_usec is not None for f in got)
    assert [f.seq for f in got] == sorted({f.seq for f in got}) and got[-1].seq <= 5
    assert source.pacing is Pacing.LIVE


def test_sources_are_told_apart(told_flight: Flight, tmp_path: Path) -> None:
    assert isinstance(open_source(str(told_flight.root)), FlightSource)
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "a.png").write_bytes(b"png")
    assert isinstance(open_source(str(frames)), ImageDirSource)
    video = write_video(tmp_path / "v.avi", Straight(3), fps=2.0)
    source = open_source(str(video), video_interval_s=1.0)
    assert isinstance(source, VideoFileSource)
    assert [f.seq for f in source.frames()] == [0, 2]  # one frame per second of video: the second one skipped
    source.close()
    with pytest.raises(SourceFailed, match="cannot open the video stream"):
        open_source("rtsp://127.0.0.1:1/none")
