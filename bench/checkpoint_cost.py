"""What checkpointing costs (issue "never lose a long run"): wall time and peak RSS of
`gcode-dem rectangle` with checkpoints at the default interval (60 s), with one every 10 s,
and without (`checkpoint_interval = 0`: frames straight into the NetCDF file), each in a
fresh process, the three interleaved. Sizes: `dataset1` (1,500 elements), `LxRxC` blocks.

`make bench` runs dataset 1, `make bench-large` the 24,500- and 125,000-element blocks."""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
from pathlib import Path

GCODE_DEM = Path(sys.executable).with_name("gcode-dem")


def run(case: str, interval: float, out: str) -> tuple[float, float]:
    """Wall time (s) and peak RSS (MiB) of one run."""
    what = ["--dataset", "1"] if case == "dataset1" else []
    if not what:
        layers, rows, columns = case.split("x")
        what = ["--layers", layers, "--rows", rows, "--columns", columns]
    cmd = ["/usr/bin/time", "-f", "TIME %e %M", str(GCODE_DEM), "rectangle", *what, "-o", out]
    cmd += ["--quiet", "--set", f"checkpoint_interval={interval:g}"]
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    wall, rss_kib = re.search(r"TIME ([\d.]+) (\d+)", res.stderr).groups()
    return float(wall), int(rss_kib) / 1024


def main(cases: list[str], repeats: int = 2) -> None:
    print("| part | no checkpoints | every 60 s (default) | every 10 s | cost at 60 s |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        out = f"{tmp}/r.nc"
        for case in cases:
            runs: dict[int, list] = {0: [], 60: [], 10: []}
            for _ in range(repeats):  # interleaved: the machine's speed drifts over minutes
                for interval, got in runs.items():
                    got.append(run(case, interval, out))
            best = {i: (min(w for w, _ in r), max(m for _, m in r)) for i, r in runs.items()}
            cost = best[60][0] / best[0][0] - 1
            cells = [f"{best[i][0]:.2f} s, {best[i][1]:.0f} MiB" for i in (0, 60, 10)]
            print(f"| {case} | {' | '.join(cells)} | {100 * cost:+.1f} % |", flush=True)
    print("(best of", repeats, "runs each; target: at most +3 % at the default interval)")


if __name__ == "__main__":
    main(sys.argv[1:] or ["dataset1"])
