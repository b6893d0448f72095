"""Speed figures: `make bench`.

For each of the paper's datasets, in a fresh process each: elements, steps, wall time of
the stepping (median of several runs), whole-pipeline wall time and peak resident memory.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time


def one(dataset: int, repeats: int) -> dict:
    import gcode_dem as gd

    start = time.perf_counter()
    model = gd.build_model(gd.paper_dataset(dataset))
    build = time.perf_counter() - start
    stepping = []
    for _ in range(repeats):
        ds = gd.run_model(model)
        stepping.append(ds.attrs["stepping_wall_time"])
    return {
        "dataset": dataset,
        "elements": ds.sizes["element"],
        "steps": int(ds.attrs["n_steps"]),
        "simulated_s": float(ds.time[-1]),
        "build_s": build,
        "stepping_median_s": statistics.median(stepping),
        "stepping_min_s": min(stepping),
        "energy_error": float(ds.attrs["energy_balance_relative_error"]),
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(args.one, args.repeats)))
        return 0
    print("paper datasets, forward Euler at the deposition interval, print + cooldown")
    print(
        f"{'dataset':>7} {'elements':>8} {'steps':>7} {'simulated':>10} {'build':>7} "
        f"{'stepping (median)':>18} {'min':>7} {'peak RSS':>9} {'energy err':>10}"
    )
    worst = 0.0
    for d in (1, 2, 3):
        out = subprocess.run(
            [sys.executable, __file__, "--one", str(d), "--repeats", str(args.repeats)],
            capture_output=True,
            text=True,
            check=True,
        )
        r = json.loads(out.stdout)
        worst = max(worst, r["stepping_median_s"])
        print(
            f"{d:>7} {r['elements']:>8} {r['steps']:>7} {r['simulated_s']:>9.1f}s "
            f"{r['build_s']:>6.3f}s {r['stepping_median_s']:>17.3f}s {r['stepping_min_s']:>6.3f}s "
            f"{r['peak_rss_mib']:>6.0f} MiB {r['energy_error']:>10.1e}"
        )
    target = 1.0
    print(
        f"target: stepping under {target:.1f} s per dataset -> "
        f"{'met' if worst < target else 'NOT met'} (worst median {worst:.3f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
