"""The README documents what users configure."""

from __future__ import annotations

import re
from pathlib import Path

from app.config import Settings

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def test_every_setting_is_in_the_readme_table() -> None:
    documented = set()
    for line in README.splitlines():
        if line.startswith("| `VNPS_"):
            first = line.split("|")[1]
            names = re.findall(r"`(VNPS_[A-Z_]+|_[A-Z_]+)`", first)
            stem = ""
            for name in names:  # "`VNPS_DEFAULT_ALTITUDE_MIN_M` / `_MAX_M`" documents both
                if name.startswith("VNPS_"):
                    stem = name
                    documented.add(name)
                else:
                    documented.add(stem.rsplit("_", 2)[0] + name)
    expected = {f"VNPS_{name.upper()}" for name in Settings.model_fields}
    assert expected - documented == set(), "settings missing from the README's configuration table"
    assert documented - expected == set(), "README rows for settings that do not exist"
