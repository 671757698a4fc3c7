"""Baseline localization methods for `vnps eval`, each a small module with one entry point, picked by name.

Every baseline is a class built as ``cls(map_rgb, transform, conf)`` (the map at a working GSD, north up,
its affine transform in the flight CRS, a conf dict) with ``start(x, y, heading_deg)`` (the known start, used
by the trackers and by odometry) and ``step(rgb, telemetry, t) -> (x, y) | None`` per frame; ``model_bytes``
is the size of what it keeps (descriptors, weights).
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

BASELINES = {
    "ncc": "app.baselines.ncc:NCCTracker",
    "sift": "app.baselines.sift:SiftRegistration",
    "vo": "app.baselines.odometry:VisualOdometry",
    "ae": "app.baselines.retrieval:AutoencoderRetrieval",
    "cnn": "app.baselines.retrieval:TripletCNNRetrieval",
}


def get_baseline(name: str) -> Any:
    """The baseline class registered under `name`."""
    if name not in BASELINES:
        raise KeyError(f"unknown baseline {name!r}; expected one of {sorted(BASELINES)}")
    module, cls = BASELINES[name].split(":")
    return getattr(import_module(module), cls)
