"""Rewrite an eval report's report.md and plots from its report.json: `python scripts/eval_rerender.py docs/eval`."""

import sys
from pathlib import Path

from app.eval.report import rerender

if __name__ == "__main__":
    rerender(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/eval"))
