"""Map files that used to read the server's files or reach other hosts: VRTs uploaded or imported, remote
(`/vsicurl/`) sources, sidecar georeferencing; and error messages that named server paths."""

from __future__ import annotations

import http.server
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from rasters import UTM_1M, good_tiff
from support import ServerThread, free_port, make_settings, naip_rgb, write_geotiff

from app.config import Settings

VRT_HEAD = '<VRTDataset rasterXSize="256" rasterYSize="256"><SRS>EPSG:32614</SRS>' \
           "<GeoTransform>487400, 1, 0, 5208000, 0, -1</GeoTransform>"


def raw_band_vrt(target: str) -> str:
    """A VRT whose band is the raw bytes of `target` (how /etc/passwd became a map)."""
    return (VRT_HEAD + '<VRTRasterBand dataType="Byte" band="1" subClass="VRTRawRasterBand">'
            f'<SourceFilename relativetoVRT="0">{target}</SourceFilename><ImageOffset>0</ImageOffset>'
            "<PixelOffset>1</PixelOffset><LineOffset>256</LineOffset></VRTRasterBand></VRTDataset>")


def source_vrt(target: str) -> str:
    """A VRT of three bands read from another dataset (a file elsewhere, or a URL)."""
    bands = "".join(f'<VRTRasterBand dataType="Byte" band="{b}"><SimpleSource><SourceFilename relativeToVRT="0">'
                    f"{target}</SourceFilename><SourceBand>{b}</SourceBand></SimpleSource></VRTRasterBand>"
                    for b in (1, 2, 3))
    return VRT_HEAD + bands + "</VRTDataset>"


class Listener:
    """A local HTTP server on 127.0.0.1 that records every request it gets."""

    def __init__(self) -> None:
        self.requests: list[str] = []
        seen = self.requests

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self) -> None:  # noqa: N802 - the stdlib's name
                seen.append(self.path)
                self.send_response(404)
                self.end_headers()

            do_HEAD = do_GET  # noqa: N815

            def log_message(self, *args: object) -> None:
                pass

        self.port = free_port()
        self.server = http.server.ThreadingHTTPServer(("127.0.0.1", self.port), Handler)
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)

    def __enter__(self) -> Listener:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def import_dir(tmp_path: Path) -> Path:
    folder = tmp_path / "imports"
    folder.mkdir()
    return folder


@pytest.fixture
def server(tmp_path: Path, model_dir: Path, import_dir: Path) -> Iterator[tuple[ServerThread, Settings]]:
    settings = make_settings(tmp_path / "data", model_dir, import_dir=import_dir)
    with ServerThread(settings) as running:
        yield running, settings


def upload(server: ServerThread, name: str, content: bytes) -> httpx.Response:
    return httpx.post(f"http://127.0.0.1:{server.port}/v1/regions", data={"name": "attempt"},
                      files={"file": (name, content, "image/tiff")}, timeout=30)


def import_(server: ServerThread, source: str) -> httpx.Response:
    return httpx.post(f"http://127.0.0.1:{server.port}/v1/regions", data={"name": "attempt", "source": source},
                      timeout=30)


def leftovers(settings: Settings) -> list[Path]:
    uploads = settings.files.uploads
    return list(uploads.iterdir()) if uploads.exists() else []


def test_uploaded_vrt_reading_a_server_file_is_refused(server: tuple[ServerThread, Settings]) -> None:
    running, settings = server
    for name in ("passwd.vrt", "innocent.tif"):
        r = upload(running, name, raw_band_vrt("/etc/passwd").encode())
        assert r.status_code == 422 and r.json()["code"] == "bad_raster", r.text
        assert "GeoTIFF" in r.json()["detail"]
    assert leftovers(settings) == []
    assert httpx.get(f"http://127.0.0.1:{running.port}/v1/regions").json() == []


def test_imported_vrt_pointing_outside_the_import_dir_is_refused(
    server: tuple[ServerThread, Settings], import_dir: Path, tmp_path: Path,
) -> None:
    running, _ = server
    outside = good_tiff(tmp_path / "outside.tif")
    (import_dir / "escape.vrt").write_text(source_vrt(str(outside)))
    (import_dir / "escape.tif").write_text(source_vrt(str(outside)))
    for name in ("escape.vrt", "escape.tif"):
        r = import_(running, name)
        assert r.status_code == 422 and r.json()["code"] == "bad_raster", r.text


def test_remote_sources_are_never_contacted(server: tuple[ServerThread, Settings], import_dir: Path) -> None:
    running, _ = server
    with Listener() as listener:
        url = f"http://127.0.0.1:{listener.port}/map.tif"
        vrt = source_vrt(f"/vsicurl/{url}")
        (import_dir / "remote.vrt").write_text(vrt)
        answers = [upload(running, "remote.vrt", vrt.encode()), import_(running, "remote.vrt"),
                   import_(running, f"/vsicurl/{url}"), import_(running, url)]
    assert [a.status_code for a in answers[:2]] == [422, 422], [a.text for a in answers]
    assert all(a.status_code in (403, 422) for a in answers[2:]), [a.text for a in answers]
    assert listener.requests == [], f"the server fetched {listener.requests}"


def test_sidecar_georeferencing_is_not_used(server: tuple[ServerThread, Settings], import_dir: Path) -> None:
    """A TIFF without georeferencing of its own, with an .aux.xml and a world file beside it, is refused;
    the same pixels with their own georeferencing are accepted, by import and by upload."""
    running, settings = server
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # not georeferenced: that is the point
        write_geotiff(import_dir / "plain.tif", naip_rgb(), None, None)
    (import_dir / "plain.tif.aux.xml").write_text(
        "<PAMDataset><SRS>EPSG:32614</SRS><GeoTransform>487400, 1, 0, 5208000, 0, -1</GeoTransform></PAMDataset>")
    (import_dir / "plain.tfw").write_text("1.0\n0.0\n0.0\n-1.0\n487400.5\n5207999.5\n")
    r = import_(running, "plain.tif")
    assert r.status_code == 422 and r.json()["code"] == "bad_raster", r.text
    assert "no CRS" in r.json()["detail"] or "no geotransform" in r.json()["detail"]
    write_geotiff(import_dir / "good.tif", naip_rgb(), "EPSG:32614", UTM_1M)
    assert import_(running, "good.tif").status_code == 202
    r = upload(running, "good.tif", (import_dir / "good.tif").read_bytes())
    assert r.status_code == 202, r.text
    assert [p.suffix for p in leftovers(settings)] == [".tif"]  # the queued upload, and nothing partial


def test_error_messages_name_no_server_path(server: tuple[ServerThread, Settings], import_dir: Path) -> None:
    running, settings = server
    (import_dir / "broken.tif").write_bytes(b"II*\x00" + b"\x07" * 4000)
    answers = [import_(running, "broken.tif"), import_(running, "../outside.tif"),
               upload(running, "broken.tif", (import_dir / "broken.tif").read_bytes())]
    assert [a.status_code for a in answers] == [422, 403, 422], [a.text for a in answers]
    for answer in answers:
        detail = answer.json()["detail"]
        assert str(import_dir) not in detail and str(settings.data_dir) not in detail and "/tmp" not in detail, detail
