"""The worked example of docs/optimize.md: the Cura cylinder in samples/ rewritten so every
layer heals to 0.5 and is at most 90 C when covered; writes docs/images/optimize.png.

    python docs/optimize_example.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import gcode_dem as gd
from gcode_dem.plotting import plot_optimization

ROOT = Path(__file__).resolve().parents[1]
PART = ROOT / "samples" / "cura_cyl10x5_lh0.4_abs_lines20_fwretract.gcode"


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        r = gd.optimize(PART, Path(tmp) / "cylinder_opt.gcode", min_healing=0.5)
        wall = time.perf_counter() - start
        print(r.summary())
        print(f"wall {wall:.1f} s")
        plot_optimization(r.to_dataset(), Path(tmp))
        out = ROOT / "docs" / "images" / "optimize.png"
        out.write_bytes((Path(tmp) / "optimization.png").read_bytes())
        print(f"-> {out}")


if __name__ == "__main__":
    main()
