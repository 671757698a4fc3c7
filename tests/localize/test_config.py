"""The engine configuration: typed, documented, frozen sections; the evaluation presets; the table of knobs."""

from __future__ import annotations

import dataclasses

import pytest

from app.localize.config import DEFAULT, PRESETS, EngineConfig, StreamConfig, config_markdown, config_rows


def test_every_leaf_field_is_listed_with_its_type_default_and_description() -> None:
    rows = config_rows(EngineConfig())
    paths = [r[0] for r in rows]
    assert len(paths) == len(set(paths)) > 100
    assert all(kind and value and doc for _, kind, value, doc in rows), [r for r in rows if not all(r)]
    by_path = {r[0]: r for r in rows}
    assert by_path["stream.lost_after"][1:3] == ("int", "6")
    assert by_path["oneshot.accept_score"][1:3] == ("float", "0.16")
    assert by_path["stream.track_heading_steps_deg"][2] == "(-10.0, -5.0, 0.0, 5.0, 10.0)"
    assert by_path["window.tau"][2] == "0.35" and by_path["tracker.gate_sigma"][2] == "4.0"
    sections = {p.split(".")[0] for p in paths}
    assert sections == {f.name for f in dataclasses.fields(EngineConfig)}


def test_rows_show_the_values_of_the_config_given() -> None:
    rows = dict((r[0], r[2]) for r in config_rows(PRESETS["ours -sparse"]))
    assert rows["stream.sparse"] == "False" and rows["stream.refine"] == "True"


def test_markdown_table_has_one_line_per_field() -> None:
    text = config_markdown(DEFAULT)
    lines = text.strip().splitlines()
    assert lines[0] == "| field | type | default | description |" and lines[1].startswith("| ---")
    rows = config_rows(DEFAULT)
    assert len(lines) == len(rows) + 2
    assert "| `stream.lost_after` | `int` | `6` | consecutive rejected frames before the track is lost |" in lines
    assert all(line.count(" | ") == 3 for line in lines)


def test_sections_are_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT.stream.lost_after = 3  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT.stream = StreamConfig()  # type: ignore[misc]


def test_presets_switch_one_part_of_the_stream_off() -> None:
    assert list(PRESETS) == ["ours", "ours -sparse", "ours -window", "ours -refine", "ours -filter", "ours -metric",
                             "ours -attitude", "ours -lock"]
    assert PRESETS["ours -attitude"] == dataclasses.replace(
        DEFAULT, attitude=dataclasses.replace(DEFAULT.attitude, rectify=False, estimate=False))
    assert PRESETS["ours -metric"] == dataclasses.replace(DEFAULT, metric=dataclasses.replace(DEFAULT.metric,
                                                                                              enabled=False))
    assert PRESETS["ours"] == EngineConfig()
    switched = {"ours -sparse": "sparse", "ours -window": "sliding_window", "ours -refine": "refine",
                "ours -filter": "use_filter"}
    for name, switch in switched.items():
        preset = PRESETS[name]
        assert preset == dataclasses.replace(DEFAULT, stream=dataclasses.replace(DEFAULT.stream, **{switch: False}))
