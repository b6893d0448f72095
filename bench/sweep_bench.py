"""Sweep speed: 8 runs of dataset 1, one after another in one process, against a sweep on a
2-worker LocalCluster (in `make bench`). Target: the sweep in at most 0.6 x the time of
the runs one after another.

Two sweep figures: the whole `gd.sweep` call starting its own cluster (workers start once
per sweep) and closing it, and a sweep sent to a 2-worker LocalCluster already running
(`client=`, as from a notebook or `--scheduler`). The runs one after another do the same
work per run as a worker does (`run_one`: build the model, step it, summarise it).

usage: python bench/sweep_bench.py [--repeats 3] [--runs 8]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time


def _line(label: str, walls: list[float]) -> float:
    med = statistics.median(walls)
    each = ", ".join(f"{t:.2f}" for t in walls)
    print(f"{label:<44} {med:6.2f} s  ({each})")
    return med


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--runs", type=int, default=8)
    args = ap.parse_args()

    from dask.distributed import Client, LocalCluster

    import gcode_dem as gd
    from gcode_dem.sweep import run_one

    toolpath = gd.paper_dataset(1)
    base = gd.Parameters()
    values = [483.0 + 4.0 * k for k in range(args.runs)]
    vary = {"deposition_temperature": values}
    walls: dict[str, list[float]] = {"seq": [], "own": [], "running": []}
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0")
    client = Client(cluster)
    gd.sweep(toolpath, {"deposition_temperature": values[:2]}, base, client=client, progress=False)
    for _ in range(args.repeats):  # interleaved: the machine's speed drifts
        start = time.perf_counter()
        for v in values:
            result = run_one(toolpath, base, {"deposition_temperature": v}, 0.9, None)
            assert not result["error"], result["error"]
        walls["seq"].append(time.perf_counter() - start)
        start = time.perf_counter()
        ds = gd.sweep(toolpath, vary, base, client=client, progress=False)
        walls["running"].append(time.perf_counter() - start)
        assert ds.attrs["failed_runs"] == 0
        start = time.perf_counter()  # (the running cluster's workers idle meanwhile)
        ds = gd.sweep(toolpath, vary, base, workers=2, progress=False)
        walls["own"].append(time.perf_counter() - start)
        assert ds.attrs["failed_runs"] == 0
    client.close()
    cluster.close()
    print(f"\nsweep: {args.runs} runs of dataset 1 (median of {args.repeats})")
    seq = _line("one after another in one process", walls["seq"])
    running = _line("on a running 2-worker LocalCluster", walls["running"])
    own = _line("starting and closing its 2-worker cluster", walls["own"])
    for label, wall in (("running cluster", running), ("own cluster", own)):
        ratio = wall / seq
        verdict = "met" if ratio <= 0.6 else "NOT met"
        print(f"target (sweeps, {label}): at most 0.6 x -> {verdict} ({ratio:.2f} x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
