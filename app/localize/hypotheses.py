"""A bank of place hypotheses for locking a track: where the aircraft may be, each carried forward by the
frame-to-frame odometry and judged by the matches that land on it.

Every relocalizing frame brings its sightings: the verified placements of its retrieved candidates (and of
each hypothesis's own neighbourhood). A sighting within the gate of a hypothesis's odometry prediction
supports it (its score is that frame's evidence for it); a sighting that lands on none starts a new one.
A hypothesis locks only when it has been supported on several frames of the recent window AND its
evidence beats the best distinct rival's by a clear factor: one lucky frame on a look-alike place never
locks, and two places that both keep matching stay contested (no position is vouched for).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from app.localize.config import LockConfig
from app.localize.enrich import rotation

__all__ = ["HypothesisBank", "Lock", "PlaceHypothesis", "Sighting"]


@dataclass(frozen=True)
class Sighting:
    """A place one frame matched: the nadir in the working CRS (metres) and the match's score."""

    x: float
    y: float
    score: float
    heading_deg: float = 0.0  # the grid heading and scale the frame matched with
    scale: float = 1.0


@dataclass
class PlaceHypothesis:
    """One place the aircraft may be: where it is now (its last match carried forward by odometry)."""

    x: float
    y: float
    evidence: deque[float]  # per frame of the window: the score that landed on it (0 for none)
    flown_m: float = 0.0  # odometry distance since its last match
    last: Sighting | None = None  # its latest match
    origin: tuple[float, float] = (0.0, 0.0)  # its first match
    carried: np.ndarray = field(default_factory=lambda: np.zeros(2))  # odometry since its first match, metres
    carried_m: float = 0.0  # the length of that path

    def advance(self, step: np.ndarray, heading_deg: float, scale: float) -> None:
        """Carry it by one frame's odometry `step` (grid metres, measured with the frame turned to `heading_deg`
        and scaled by `scale`): turned and scaled to its own heading and scale first."""
        if self.last is not None:  # turned clockwise by the heading difference, as headings are
            step = rotation(self.last.heading_deg - heading_deg) @ step * (self.last.scale / scale)
        self.x += float(step[0])
        self.y += float(step[1])
        self.flown_m += float(np.hypot(*step))
        self.carried = self.carried + step
        self.carried_m += float(np.hypot(*step))

    def drift_m(self, s: Sighting) -> float:
        """How far a sighting lies from where odometry carried the first match: a spot of the map that resembles
        the view stays where it is while the aircraft moves on, so its matches fall ever farther behind."""
        return math.hypot(s.x - self.origin[0] - float(self.carried[0]), s.y - self.origin[1] - float(self.carried[1]))

    def predicted(self) -> np.ndarray:
        """Where it is now."""
        return np.array([self.x, self.y])

    @property
    def support(self) -> int:
        """Frames of the window with a match on it."""
        return sum(1 for e in self.evidence if e > 0)

    @property
    def weight(self) -> float:
        """Its evidence over the window."""
        return float(sum(self.evidence))


@dataclass(frozen=True)
class Lock:
    """The bank's verdict on its leading hypothesis."""

    x: float
    y: float
    hypothesis: PlaceHypothesis
    ratio: float  # its evidence over the best distinct rival's (inf: no rival)
    locked: bool  # whether it beats the rivals clearly enough to lock


class HypothesisBank:
    """Hypotheses of a session that is initializing, relocalizing or still young."""

    def __init__(self, config: LockConfig, stride_m: float) -> None:
        self.config = config
        self.stride_m = stride_m
        self.hypotheses: list[PlaceHypothesis] = []

    def clear(self) -> None:
        self.hypotheses = []

    @property
    def base_gate_m(self) -> float:
        """The gate before any distance flown widens it."""
        return max(self.config.gate_m, self.config.gate_strides * self.stride_m)

    def gate_m(self, hyp: PlaceHypothesis) -> float:
        """How far from its prediction a match may land on it."""
        return self.base_gate_m + self.config.gate_growth * hyp.flown_m

    def fits(self, hyp: PlaceHypothesis, s: Sighting) -> bool:
        """Whether a sighting lands on a hypothesis: near its prediction, and near where the odometry carried its
        first match (the same gate, widened with the whole path flown since)."""
        here = hyp.predicted()
        if math.hypot(s.x - here[0], s.y - here[1]) > self.gate_m(hyp):
            return False
        return hyp.drift_m(s) <= self.base_gate_m + self.config.gate_growth * hyp.carried_m

    def advance(self, step: np.ndarray, heading_deg: float, scale: float) -> None:
        """Carry every hypothesis by one frame's odometry (see PlaceHypothesis.advance)."""
        for hyp in self.hypotheses:
            hyp.advance(step, heading_deg, scale)

    def observe(self, sightings: list[Sighting]) -> None:
        """Judge every hypothesis (already advanced to this frame) on the frame's sightings; unclaimed sightings
        start new hypotheses."""
        cfg = self.config
        taken: dict[int, PlaceHypothesis] = {}  # sighting -> the strongest hypothesis it landed on
        fresh: list[PlaceHypothesis] = []
        merged: set[int] = set()
        for hyp in sorted(self.hypotheses, key=lambda h: -h.weight):
            best, score = None, 0.0
            for i, s in enumerate(sightings):
                if s.score > score and self.fits(hyp, s):
                    best, score = i, s.score
            hyp.evidence.append(score)
            if best is None:
                continue
            if best in taken:  # a weaker copy of a place already followed: from here on both are the same
                merged.add(id(hyp))
                continue
            s = sightings[best]
            taken[best] = hyp
            hyp.x, hyp.y, hyp.flown_m, hyp.last = s.x, s.y, 0.0, s
        # out of the window without a match, or merged into a stronger copy (which frees room for distinct rivals)
        self.hypotheses = [h for h in self.hypotheses if h.support > 0 and id(h) not in merged]
        for i, s in enumerate(sightings):
            if i in taken or any(math.hypot(s.x - o.x, s.y - o.y) <= self.gate_m(o) for o in fresh):
                continue  # landed on a hypothesis (or on one born from this frame)
            evidence: deque[float] = deque([s.score], maxlen=cfg.window_frames)
            fresh.append(PlaceHypothesis(s.x, s.y, evidence, last=s, origin=(s.x, s.y)))
        self.hypotheses += fresh
        self.hypotheses.sort(key=lambda h: -h.weight)
        del self.hypotheses[cfg.max_hypotheses:]

    def verdict(self) -> Lock | None:
        """The leading hypothesis, whether it locks, and by what margin (None with no hypothesis)."""
        if not self.hypotheses:
            return None
        cfg = self.config
        lead = self.hypotheses[0]
        here = lead.predicted()
        rivals = [h.weight for h in self.hypotheses[1:]
                  if float(np.hypot(*(h.predicted() - here))) > 2.0 * self.gate_m(lead)]
        rival = max([cfg.rival_floor, *rivals]) if rivals else 0.0
        ratio = lead.weight / rival if rival > 0 else math.inf
        locked = lead.support >= cfg.min_support and ratio >= cfg.min_ratio and lead.evidence[-1] > 0
        return Lock(float(here[0]), float(here[1]), lead, ratio, locked)
