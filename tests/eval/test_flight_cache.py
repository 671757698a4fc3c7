"""`vnps eval --full` renders a cached simulated flight again when an older simulator wrote it."""

from __future__ import annotations

import json
from pathlib import Path

from app.eval.full import _current


def _write(path: Path, truths: list[dict]) -> Path:
    frames = [{"seq": i, "t": float(i), "file": f"frames/{i:06d}.jpg", "truth": t} for i, t in enumerate(truths)]
    path.write_text(json.dumps({"format": "vnps-flight/1", "frames": frames}))
    return path


def test_a_flight_without_image_centres_is_stale_for_a_tilted_camera(tmp_path: Path) -> None:
    """Before the nadir work the truth point was the image centre: scored against nadir fixes it would count
    the tilt as error, so such a file is rendered again; a level camera's file (no attitude) is kept."""
    old = _write(tmp_path / "old.json", [{"x": 1.0, "y": 2.0}, {"x": 3.0, "y": 4.0}])
    new = _write(tmp_path / "new.json", [{"x": 1.0, "y": 2.0, "image_center": {"x": 1.5, "y": 2.2}}] * 2)
    mixed = _write(tmp_path / "mixed.json", [{"x": 1.0, "y": 2.0, "image_center": {"x": 1.5, "y": 2.2}},
                                             {"x": 3.0, "y": 4.0}])
    assert not _current(old, tilted=True) and _current(old, tilted=False)
    assert _current(new, tilted=True)
    assert not _current(mixed, tilted=True)
    assert not _current(tmp_path / "missing.json", tilted=False)
    (tmp_path / "broken.json").write_text("{not json")
    assert not _current(tmp_path / "broken.json", tilted=True)
    assert not _current(_write(tmp_path / "empty.json", []), tilted=False)


def test_a_malformed_cache_file_is_rendered_again(tmp_path: Path) -> None:
    for i, doc in enumerate(('{"frames": [null]}', '{"frames": [{"truth": null}]}', '{"frames": 3}', '[]')):
        path = tmp_path / f"bad{i}.json"
        path.write_text(doc)
        assert not _current(path, tilted=True)
