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

import numpy as np

from app.eval.metrics import integrity

DATA_SETS = {"naip": "NAIP", "turku": "Turku", "odm": "ODM", "levir": "LEVIR/WHU", "whu": "LEVIR/WHU",
             "aero": "aero-vloc"}
MIN_POOL = 200  # fixes a pool needs before its coverage means much


def data_set(scenario: str) -> str:
    """The data set a scenario flies over (its name's first word)."""
    head = scenario.split("-")[0].split("_")[0]
    return DATA_SETS.get(head, head)


@dataclass
class Pool:
    """The frames of one data set: per frame its error (NaN: no claimed fix), stated radius and source."""

    errors: list[float] = field(default_factory=list)
    radii: list[float | None] = field(default_factory=list)
    sources: list[str] = field(default_factory=list)

    def add(self, record: dict) -> None:
        """Take one record's frames."""
        errors = record.get("errors_m") or []
        radii = record.get("uncertainty_m") or [None] * len(errors)
        sources = record.get("sources") or [None] * len(errors)
        for e, u, s in zip(errors, radii, sources, strict=False):
            self.errors.append(math.nan if e is None else float(e))
            self.radii.append(u)
            self.sources.append(s or "unknown")

    @property
    def frames(self) -> int:
        return len(self.errors)

    def figures(self, source: str | None = None) -> tuple[dict[str, float | None], int]:
        """misleading, exceed_3u and coverage (app/eval/metrics.py) of all the frames, or of the claimed fixes of
        one source; and how many claimed fixes that is."""
        keep = [i for i, e in enumerate(self.errors)
                if source is None or (math.isfinite(e) and self.sources[i] == source)]
        errors = np.array([self.errors[i] for i in keep], float)
        return integrity(errors, [self.radii[i] for i in keep]), int(np.isfinite(errors).sum())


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
    sources = sorted({s for p in table.values() for s, e in zip(p.sources, p.errors, strict=True) if math.isfinite(e)})
    out = ["## Integrity per data set (pooled over routes, seeds and telemetry modes)", "",
           f"coverage: share of claimed fixes within their `uncertainty_m` (target 0.90-0.99, a pool of at least "
           f"{MIN_POOL} fixes); per source: coverage (fixes).", "",
           "| data set | mode | frames | claimed fixes | coverage | exceed 3u | misleading | "
           + " | ".join(sources) + " |", "|---|---|---|---|---|---|---|" + "---|" * len(sources)]
    for (name, mode), p in sorted(table.items()):
        pooled, n = p.figures()
        per = []
        for s in sources:
            figures, k = p.figures(s)
            per.append("" if not k else f"{_f(figures.get('coverage'))} ({k})")
        small = "" if n >= MIN_POOL else " (small pool)"
        out.append(f"| {name} | {mode} | {p.frames} | {n} | {_f(pooled.get('coverage'))}{small} | "
                   f"{_f(pooled.get('exceed_3u'), 3)} | {_f(pooled.get('misleading'), 3)} | " + " | ".join(per) + " |")
    return [*out, ""]


def _f(v: float | None, digits: int = 2) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"
