"""`vnps eval --full --scenarios`: builders stand for all their scenarios, other names for one scenario each."""

from __future__ import annotations

from pathlib import Path

import pytest

from app.eval import full
from app.eval.evaluate import Scenario


def _builder(*names: str):  # noqa: ANN202
    def build(data: Path, cache: Path) -> list[Scenario]:
        return [Scenario(n, data / "m.tif", (100.0, 200.0), []) for n in names]
    return build


@pytest.fixture()
def builders(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(full, "BUILDERS", {"naip": _builder("naip-a", "naip-b"), "odm": _builder("odm-a")})


def _names(wanted: list[str] | None) -> list[str]:
    return [s.name for s in full.full_scenarios(Path("/d"), Path("/c"), wanted)]


def test_builders_and_single_scenarios(builders: None) -> None:
    assert _names(None) == ["naip-a", "naip-b", "odm-a"]
    assert _names(["odm"]) == ["odm-a"]
    assert _names(["naip-b"]) == ["naip-b"]
    assert _names(["odm", "naip-b"]) == ["odm-a", "naip-b"]
    assert _names(["naip", "naip-b"]) == ["naip-a", "naip-b"]  # no scenario twice


def test_unknown_name_is_refused_with_the_known_ones(builders: None) -> None:
    with pytest.raises(ValueError, match="naip-c.*naip-a"):
        _names(["naip-c"])
