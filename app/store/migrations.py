"""Numbered migrations shared by both backends: `NNN_name.sql` files applied once each, in numeric order."""

from __future__ import annotations

import re
from pathlib import Path

from app.errors import VNPSError

MIGRATION_NAME = re.compile(r"^(\d+)_[\w-]+\.sql$")


def migration_files(migrations_dir: Path) -> list[tuple[int, Path]]:
    """(version, path) of every migration in the directory, by version; a badly named file is an error."""
    files: list[tuple[int, Path]] = []
    for path in sorted(migrations_dir.glob("*.sql")):
        match = MIGRATION_NAME.match(path.name)
        if not match:
            raise VNPSError(f"migration file {path.name} is not named NNN_name.sql")
        files.append((int(match.group(1)), path))
    return sorted(files)


def split_statements(script: str) -> list[str]:
    """Split a migration into statements (migrations put no `--` or `;` inside string literals)."""
    lines = [line.split("--", 1)[0] for line in script.splitlines()]
    return [s.strip() for s in "\n".join(lines).split(";") if s.strip()]


def pending(migrations_dir: Path, applied: set[int]) -> list[int]:
    """Versions of the directory's migrations that are not in `applied`."""
    return [version for version, _ in migration_files(migrations_dir) if version not in applied]
