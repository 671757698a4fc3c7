"""One flat exception tree for the whole service; the API maps each class to a status code."""

from __future__ import annotations


class VNPSError(Exception):
    """Base of every domain error; `str(err)` is a message meant for the user."""


class NotFound(VNPSError):
    """A region, job, session or key that does not exist."""


class NotReady(VNPSError):
    """The region exists but cannot serve requests yet (or any more)."""


class TooLarge(VNPSError):
    """An upload or raster over a configured limit."""


class InvalidInput(VNPSError):
    """A field, file or message that is malformed or out of range."""


class BadImage(InvalidInput):
    """An image that does not decode."""


class BadRaster(InvalidInput):
    """A GeoTIFF that cannot be ingested (no CRS, corrupt, empty, all nodata...)."""


class Unauthorized(VNPSError):
    """Missing or unknown API key."""


class Forbidden(VNPSError):
    """The key is valid but its role may not do this."""


class Conflict(VNPSError):
    """The request clashes with work in progress (a job already running on the region)."""


class Busy(VNPSError):
    """A capacity limit (sessions) is reached."""


class Unavailable(VNPSError):
    """The server cannot do this at all in its current setup (a missing optional component)."""
