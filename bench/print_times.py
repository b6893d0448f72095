"""Print times of every corpus file: by feed rate, with acceleration, and the slicer's own
estimate, side by side (`python bench/print_times.py [CORPUS_DIR]`)."""

from __future__ import annotations

import sys
from pathlib import Path

from gcode_dem.gcode import read_gcode_report


def main() -> int:
    root = Path(__file__).resolve().parents[1]
    corpus = Path(sys.argv[1]) if len(sys.argv) > 1 else root.parent / "shared" / "gcode"
    print("file | feed rate (s) | acceleration (s) | slicer estimate (s)")
    for path in sorted(corpus.glob("*.gcode")):
        _, r = read_gcode_report(path)
        estimate = "-" if r.header_time is None else f"{r.header_time:.0f}"
        print(f"{path.name[:60]} | {r.time_feedrate:.0f} | {r.time_acceleration:.0f} | {estimate}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
