"""Speed figures: `make bench`.

For each of the paper's datasets, in a fresh process each: elements, steps, wall time of
the stepping (median of several runs), model build time and peak resident memory. Then the
G-code reader on a generated 1,000,000-line PrusaSlicer-like file: lines per second and
peak resident memory.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def one(dataset: int, repeats: int, track_bonds: bool = True) -> dict:
    import gcode_dem as gd

    params = gd.Parameters(track_bonds=track_bonds)
    start = time.perf_counter()
    model = gd.build_model(gd.paper_dataset(dataset, params), params)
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


def reader(n_lines: int, repeats: int, stateful: bool = False) -> dict:
    from prusa_like import write, write_stateful

    from gcode_dem import read_gcode

    with tempfile.TemporaryDirectory() as tmp:
        path = f"{tmp}/prusa_like.gcode"
        (write_stateful if stateful else write)(path, n_lines)
        with open(path, "rb") as fh:
            lines = fh.read().count(b"\n")
        walls = []
        for _ in range(repeats):
            start = time.perf_counter()
            toolpath = read_gcode(path)  # file to Toolpath, as `simulate` reads it
            walls.append(time.perf_counter() - start)
    return {
        "lines": lines,
        "moves": toolpath.n_moves,
        "wall_median_s": statistics.median(walls),
        "wall_min_s": min(walls),
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def accuracy(source: str) -> dict:
    """Wall time and worst error at saved frames against the paper's Euler at 0.5 ms."""
    import numpy as np

    import gcode_dem as gd

    tp = gd.paper_dataset(int(source)) if source.isdigit() else gd.read_gcode(source)
    runs = {
        "reference: euler 0.5 ms": gd.Parameters(method="euler", time_step=5e-4),
        "euler (paper step)": gd.Parameters(method="euler"),
        "euler+trbdf2": gd.Parameters(method="euler+trbdf2"),
        "heun+trbdf2": gd.Parameters(method="heun+trbdf2"),
        "rk3+trbdf2 (auto < 20k)": gd.Parameters(method="rk3+trbdf2"),
        "multirate (auto >= 20k)": gd.Parameters(method="multirate"),
    }
    out = {}
    ref = None
    for name, params in runs.items():
        ds = gd.simulate(tp, params)
        if ref is None:
            ref = ds
        out[name] = {
            "elements": ds.sizes["element"],
            "steps": int(ds.attrs["n_steps"]),
            "stepping_s": float(ds.attrs["stepping_wall_time"]),
            "energy_error": float(ds.attrs["energy_balance_relative_error"]),
        }
        for key, var in (("max_error_K", "temperature"), ("bond_s", "contact_bond_time")):
            out[name][key] = float(np.nanmax(np.abs(ds[var].values - ref[var].values)))
        heal = np.abs(ds.contact_healing.values - ref.contact_healing.values)
        out[name]["healing"] = float(np.nanmax(heal))
    return out


def scaling(layers: int, rows: int, columns: int) -> dict:
    import gcode_dem as gd

    tp = gd.rectangle(layers, rows, columns)
    start = time.perf_counter()
    model = gd.build_model(tp)
    with tempfile.TemporaryDirectory() as tmp:
        ds = gd.run_model(model, output=f"{tmp}/r.nc")
        simulated = float(ds.attrs["end_time"])
        stepping = float(ds.attrs["stepping_wall_time"])
        ds.close()
    wall = time.perf_counter() - start
    n = layers * rows * columns
    return {
        "elements": n,
        "method": model.params.method,
        "print_s": float(model.schedule.print_end),
        "simulated_s": simulated,
        "stepping_s": stepping,
        "wall_s": wall,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "us_per_element_per_sim_s": stepping / n / simulated * 1e6,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--no-bonds", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--reader", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--stateful", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--reader-lines", type=int, default=1_000_000)
    ap.add_argument("--accuracy", help=argparse.SUPPRESS)
    ap.add_argument("--scaling", help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="skip the accuracy and scaling tables")
    ap.add_argument(
        "--sizes",
        default="10x10x10,10x15x20,20x20x25,20x35x35",
        help="rectangles (LAYERSxROWSxCOLUMNS, comma-separated) for the scaling table; "
        "50x50x50 is the issue's 125,000-element case (a few minutes)",
    )
    args = ap.parse_args()
    if args.accuracy:
        print(json.dumps(accuracy(args.accuracy)))
        return 0
    if args.scaling:
        print(json.dumps(scaling(*map(int, args.scaling.split("x")))))
        return 0
    if args.one:
        print(json.dumps(one(args.one, args.repeats, not args.no_bonds)))
        return 0
    if args.reader:
        print(json.dumps(reader(args.reader, args.repeats, args.stateful)))
        return 0
    print("paper datasets, default method, print + cooldown")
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
    for target, issue in ((1.0, "the spine"), (0.2, "fast at real scale")):
        print(
            f"target ({issue}): stepping at most {target:.1f} s per dataset -> "
            f"{'met' if worst <= target else 'NOT met'} (worst median {worst:.3f} s)"
        )
    print("\nbond tracking: stepping with and without it (track_bonds), median")
    worst_overhead = 0.0
    for d in (1, 2, 3):
        med = {}
        for flag in ([], ["--no-bonds"]):
            out = subprocess.run(
                [sys.executable, __file__, "--one", str(d), "--repeats", str(args.repeats), *flag],
                capture_output=True,
                text=True,
                check=True,
            )
            med[bool(flag)] = json.loads(out.stdout)["stepping_median_s"]
        overhead = med[False] / med[True] - 1
        worst_overhead = max(worst_overhead, overhead)
        print(f"dataset {d}: {med[True]:.3f} s without, {med[False]:.3f} s with: +{overhead:.0%}")
    print(
        f"target (bonds): at most +30% -> {'met' if worst_overhead <= 0.3 else 'NOT met'} "
        f"(worst +{worst_overhead:.0%})"
    )

    floor = 500_000
    for stateful, what in (
        (False, "PrusaSlicer-like"),
        (True, "stateful (arc, retract, M106 every 20 rows)"),
    ):
        cmd = [sys.executable, __file__, "--reader", str(args.reader_lines)]
        cmd += ["--repeats", str(args.repeats)] + (["--stateful"] if stateful else [])
        r = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)
        rate = r["lines"] / r["wall_median_s"]
        print(
            f"\nG-code reader, generated {what} file (median of {args.repeats}, fresh process)\n"
            f"{r['lines']:,} lines, {r['moves']:,} moves: median {r['wall_median_s']:.2f} s "
            f"(min {r['wall_min_s']:.2f} s) = {rate:,.0f} lines/s "
            f"(best {r['lines'] / r['wall_min_s']:,.0f}); peak RSS {r['peak_rss_mib']:.0f} MiB"
        )
        print(f"target: at least {floor:,} lines/s -> {'met' if rate >= floor else 'NOT met'}")
    if args.quick:
        return 0

    print("\naccuracy: worst |T - T_ref| over every saved frame and element, against the")
    print("paper's explicit Euler at 0.5 ms (bound 0.5 K); stepping wall time")
    root = Path(__file__).resolve().parents[1]
    cases = ["1", "2", "3"] + [
        str(root / "samples" / f)
        for f in (
            "prusa_box4x10x2.4_lh0.4_abs_rect100.gcode",
            "cura_box4x10x2.4_lh0.4_rel_lines100.gcode",
            "bambustudio1.9.7_printsim_square_ring_plate_1.gcode",
        )
    ]
    print(
        f"{'case':<34} {'method':<24} {'steps':>7} {'stepping':>9} {'max err':>8} "
        f"{'bond':>7} {'healing':>7} {'energy':>8}"
    )
    for case in cases:
        out = subprocess.run(
            [sys.executable, __file__, "--accuracy", case],
            capture_output=True,
            text=True,
            check=True,
        )
        label = f"dataset {case}" if case.isdigit() else Path(case).name[:34]
        for method, r in json.loads(out.stdout).items():
            print(
                f"{label:<34} {method:<24} {r['steps']:>7} {r['stepping_s']:>8.2f}s "
                f"{r['max_error_K']:>7.3f}K {r['bond_s']:>6.4f}s {r['healing']:>7.4f} "
                f"{r['energy_error']:>8.1e}"
            )

    print("\nscaling: solid rectangles, print + cooldown, default method, streamed to NetCDF")
    print(
        f"{'elements':>9} {'method':>12} {'print':>8} {'simulated':>10} {'stepping':>9} "
        f"{'wall':>8} {'peak RSS':>9} {'us/elem/sim-s':>14}"
    )
    for size in args.sizes.split(","):
        out = subprocess.run(
            [sys.executable, __file__, "--scaling", size],
            capture_output=True,
            text=True,
            check=True,
        )
        r = json.loads(out.stdout)
        print(
            f"{r['elements']:>9,} {r['method']:>12} {r['print_s']:>7.1f}s "
            f"{r['simulated_s']:>9.1f}s {r['stepping_s']:>8.2f}s {r['wall_s']:>7.2f}s "
            f"{r['peak_rss_mib']:>6.0f} MiB "
            f"{r['us_per_element_per_sim_s']:>14.3f}"
        )
    print("\ncheckpoints: time spent on them inside a run, and wall time with and without")
    for interval in ("60", "10"):  # (fresh processes: the measurement patches the module)
        cmd = [sys.executable, str(Path(__file__).with_name("checkpoint_work.py"))]
        print(
            subprocess.run(
                [*cmd, "dataset1", interval], capture_output=True, text=True, check=True
            ).stdout.strip()
        )
    import checkpoint_cost

    checkpoint_cost.main(["dataset1"], repeats=5)
    return 0


if __name__ == "__main__":
    sys.exit(main())
