"""What optimizing a 50,000-element part costs: simulations and wall time, against one
simulation of the part as sliced (the issue's target: at most 20 simulations' worth).

The part: a PrusaSlicer-like 6 x 6 mm tower, 40 layers of 0.2 mm, on a 25 x 25 mm base of
5 layers (bench/stacked.py), about 51,000 elements: the tower's 2-s layers stack too hot.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import stacked  # noqa: E402

import gcode_dem as gd  # noqa: E402
from gcode_dem import simulation  # noqa: E402


def one_simulation(path: Path, params: gd.Parameters) -> tuple[float, int]:
    """Wall time of reading and simulating the file once, without frames (what each of
    the optimizer's simulations does), and its element count."""
    start = time.perf_counter()
    model = simulation.build_model(gd.read_gcode(path, params), params)
    simulation.run_without_frames(model)
    return time.perf_counter() - start, len(model.elements)


def main() -> None:
    """``python bench/optimize_bench.py [quality] [speed]`` (both by default)."""
    params = gd.Parameters()
    with tempfile.TemporaryDirectory() as tmp:
        part = Path(tmp) / "tower_on_base.gcode"
        sizes = stacked.tower_on_base((25.0, 25.0, 5), (6.0, 6.0, 40))
        stacked.write(str(part), sizes, layer_height=0.2, width=0.45)
        # (the first in a process pays for its imports and caches: the unit is the faster)
        single, n = min(one_simulation(part, params) for _ in range(2))
        print(f"part: {n} elements, {len(sizes)} layers; one simulation {single:.1f} s")
        for priority in sys.argv[1:] or ("quality", "speed"):
            start = time.perf_counter()
            r = gd.optimize(
                part,
                Path(tmp) / f"opt_{priority}.gcode",
                min_healing=0.5,
                priority=priority,
                progress=lambda line: print("  " + line, flush=True),
            )
            wall = time.perf_counter() - start
            print(
                f"optimize --priority {priority}: {r.simulations} simulations (check included), "
                f"wall {wall:.1f} s = {wall / single:.1f} simulations' worth; print "
                f"{r.before.print_time:.0f} s -> {r.after.print_time:.0f} s; bounds "
                + ("met" if r.met else f"missed in {len(r.unfixed())} layer(s)")
                + (
                    ""
                    if r.verified is None
                    else f", file check {'passed' if r.verified else 'FAILED'}"
                )
            )


if __name__ == "__main__":
    main()
