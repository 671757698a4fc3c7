"""The browser the viewer tests drive: Debian's Chromium, and the marks of a module that needs it."""

from __future__ import annotations

from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
BROWSER_MARKS = [  # the pytestmark of a test module that drives Chromium (the `browser` fixture of conftest.py)
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason=f"needs Debian's Chromium at {CHROMIUM} (apt-get install chromium)"),
]
