"""Camera footprint and ground sampling distance for a nadir camera."""

from __future__ import annotations

import math


def footprint_m(altitude_m: float, hfov_deg: float) -> float:
    """Ground width covered by the image width at `altitude_m` above ground."""
    return 2.0 * altitude_m * math.tan(math.radians(hfov_deg) / 2.0)


def frame_gsd_m(altitude_m: float, hfov_deg: float, width_px: int) -> float:
    """Metres per pixel of a nadir frame `width_px` wide."""
    return footprint_m(altitude_m, hfov_deg) / width_px
