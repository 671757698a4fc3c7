"""Evidence steps of a stream: frames at least a set capture time apart.

Frames closer in time than that repeat the evidence of the last step: at 10 Hz a frame moves about a metre
and sees nearly the same ground, so a wrong place that beats the right one on a frame beats it on the next
nine too. The hypothesis bank judges, and a young track is challenged and counts its fixes, per step, not per
frame: a lock then rests on the same length of flight whatever the frame rate.
"""

from __future__ import annotations

from dataclasses import dataclass

TOLERANCE_S = 1e-6  # frames stamped exactly `every_s` apart are steps, whatever the rounding of their times


@dataclass
class EvidenceClock:
    """Counts steps: the first frame, then each frame at least `every_s` after the last step."""

    every_s: float
    steps: int = 0
    now: bool = False  # whether the frame last ticked is a step
    last_t: float | None = None  # the capture time of the last step

    def tick(self, t: float) -> bool:
        """Take the next frame's capture time (seconds, increasing); whether it is a step."""
        self.now = self.last_t is None or t - self.last_t >= self.every_s - TOLERANCE_S
        if self.now:
            self.last_t = t
            self.steps += 1
        return self.now
