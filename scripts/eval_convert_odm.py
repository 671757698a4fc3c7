"""Convert the ODM Brighton frames into a vnps-flight/1 dir: `python scripts/eval_convert_odm.py SRC OUT`."""

import sys
from pathlib import Path

from app.eval.odm import convert_odm

if __name__ == "__main__":
    src = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/odm_brighton_beach_lowres")
    out = Path(sys.argv[2] if len(sys.argv) > 2 else "/tmp/odm_brighton_flight")
    flight = convert_odm(src, out)
    print(f"{out}/flight.json: {len(flight.frames)} frames")
