"""Integrity pooled per data set: are the claimed 95 % radii (uncertainty_m) honest over many fixes?

A record's data set is named by its scenario's first word (naip, turku, odm, levir/whu, aero); the pool
takes every "ours" record (ablations excluded) of that data set, all routes, seeds and telemetry modes.
Per pool: frames, claimed fixes, coverage (share of fixes within their uncertainty_m: 0.95 for an honest
radius), exceed_3u and misleading (as in app/eval/metrics.py), and the coverage per source of the fix
(the registration that placed it, or coasting on the filter's prediction).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

DATA_SETS = {"naip": "NAIP", "turku": "Turku", "odm": "ODM", "levir": "LEVIR/WHU", "whu": "LEVIR/WHU",
             "aero": "aero-vloc"}
MIN_POOL = 200  # fixes a pool needs before its coverage means much


def data_set(scenario: str) -> str:
    """The data set a scenario flies over (its name's first word)."""
    head = scenario.split("-")[0].split("_")[0]
    return DATA_SETS.get(head, head)


@dataclass
class Pool:
    """Fixes of one data set: per fix, its error, claimed radius and source."""

    frames: int = 0
    errors: list[float] = field(default_factory=list)
    radii: list[float] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)

    def add(self, record: dict) -> None:
        """Take one record's claimed fixes (frames with an error and a stated radius)."""
        errors = record.get("errors_m") or []
        radii = record.get("uncertainty_m") or [None] * len(errors)
        sources = record.get("sources") or [None] * len(errors)
        self.frames += len(errors)
        for e, u, s in zip(errors, radii, sources, strict=False):
            if e is None or not math.isfinite(e):
                continue
            self.errors.append(float(e))
            self.radii.append(float(u) if u is not None and math.isfinite(u) else 0.0)
            self.sources.append(s or "unknown")

    @property
    def fixes(self) -> int:
        return len(self.errors)

    def coverage(self, source: str | None = None) -> tuple[float, int]:
        """Share of fixes (of one source, or all) within their radius, and how many fixes that is."""
        pairs = [(e, u) for e, u, s in zip(self.errors, self.radii, self.sources, strict=True)
                 if source is None or s == source]
        if not pairs:
            return math.nan, 0
        return sum(e <= u for e, u in pairs) / len(pairs), len(pairs)

    def exceed_3u(self) -> float:
        return sum(e > 3 * u for e, u in zip(self.errors, self.radii, strict=True)) / max(self.fixes, 1)

    def misleading(self) -> float:
        bad = sum(e > max(50.0, 3 * u) for e, u in zip(self.errors, self.radii, strict=True))
        return bad / max(self.frames, 1)


def pools(records: list[dict]) -> dict[tuple[str, str], Pool]:
    """One pool per (data set, mode) over the service's own records."""
    out: dict[tuple[str, str], Pool] = {}
    for r in records:
        if r["method"] != "ours":
            continue
        out.setdefault((data_set(r["scenario"]), r["mode"]), Pool()).add(r)
    return out


def integrity_table(records: list[dict]) -> list[str]:
    """The report's pooled integrity table (empty without service records that state radii)."""
    table = pools(records)
    if not table:
        return []
    sources = sorted({s for p in table.values() for s in p.sources})
    out = ["## Integrity per data set (pooled over routes, seeds and telemetry modes)", "",
           f"coverage: share of claimed fixes within their `uncertainty_m` (target 0.90-0.99, a pool of at least "
           f"{MIN_POOL} fixes); per source: coverage (fixes).", "",
           "| data set | mode | frames | claimed fixes | coverage | exceed 3u | misleading | "
           + " | ".join(sources) + " |", "|---|---|---|---|---|---|---|" + "---|" * len(sources)]
    for (name, mode), p in sorted(table.items()):
        cov, n = p.coverage()
        per = []
        for s in sources:
            c, k = p.coverage(s)
            per.append("" if not k else f"{c:.2f} ({k})")
        small = "" if n >= MIN_POOL else " (small pool)"
        out.append(f"| {name} | {mode} | {p.frames} | {n} | {_f(cov)}{small} | {_f(p.exceed_3u(), 3)} | "
                   f"{_f(p.misleading(), 3)} | " + " | ".join(per) + " |")
    return [*out, ""]


def _f(v: float, digits: int = 2) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{digits}f}"
