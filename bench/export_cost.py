"""What exporting costs at 10^4 to 10^6 elements: `make bench-export` (a few minutes).

A result of the size asked is written as a run writes it (NetCDFSink: chunked, zlib),
with smooth made-up temperatures (the physics does not change what an export costs) on
a block of bead boxes with its contacts. Then, each in a fresh process: the XDMF export,
VTK's XDMF reader loading a frame (what ParaView does at each step of its time slider),
the PLY mesh, the glb point cloud and the HTML page; wall time, peak resident memory and
the files' sizes.

usage: python bench/export_cost.py [--sizes 10000,100000,1000000] [--frames 100]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def synthetic_result(path: Path, n: int, frames: int) -> None:
    from gcode_dem.dataset import NetCDFSink

    side = round(n ** (1 / 3))
    layers, rows = side, side
    cols = n // (layers * rows)
    n = layers * rows * cols
    h = 4e-4
    k, j, i = np.unravel_index(np.arange(n), (layers, rows, cols))
    x, y, z = i * h, j * h, (k + 0.5) * h
    deposition = np.arange(n) * 0.01
    coords = {
        "x": (x, "m", ""),
        "y": (y, "m", ""),
        "z": (z, "m", ""),
        "layer": ((k + 1).astype(np.int32), "1", ""),
        "deposition_time": (deposition, "s", ""),
        "road": ((k * rows + j).astype(np.int64), "1", ""),
        "deposition_temperature": (np.full(n, 493.0), "K", ""),
        "feature": (np.array(["Solid infill"] * n, dtype=object), "1", ""),
    }
    sink = NetCDFSink(path, coords)
    times = np.linspace(0, deposition[-1] * 1.2, frames)
    for t in times:
        age = t - deposition
        sink.write(
            float(t),
            np.where(age >= 0, 300 + 190 * np.exp(-np.maximum(age, 0) / 30), np.nan),
            333.0,
        )
    idx = np.arange(n)
    along = idx[i < cols - 1]
    up = idx[k < layers - 1]
    first = np.concatenate([along, up])
    second = np.concatenate([along + 1, up + rows * cols])
    m = len(first)
    kinds = np.array(["intrafilament"] * len(along) + ["interlayer"] * len(up), dtype=object)
    contact = {
        "contact_first": (first, "1", ""),
        "contact_second": (second, "1", ""),
        "contact_kind": (kinds, "1", ""),
        "contact_bond_time": (np.linspace(1, 30, m), "s", ""),
        "contact_healing": (np.linspace(0.3, 1, m), "1", ""),
    }
    per_element = {
        "time_above_tg": (np.linspace(1, 40, n), "s", ""),
        "reheat_peak_temperature": (np.linspace(340, 420, n), "K", ""),
        "bead_length": (np.full(n, h), "m", ""),
        "bead_width": (np.full(n, h), "m", ""),
        "bead_height": (np.full(n, h), "m", ""),
        "direction_x": (np.ones(n), "1", ""),
        "direction_y": (np.zeros(n), "1", ""),
        "direction_z": (np.zeros(n), "1", ""),
    }
    attrs = {"print_end_time": float(deposition[-1]), "layer_height": h, "complete": 1}
    sink.finish(per_element, attrs, contact)


def one(kind: str, result: str, out: str) -> dict:
    import gcode_dem as gd

    start = time.perf_counter()
    if kind == "xdmf":
        gd.export(result, out)
    elif kind == "vtk-frame":
        from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline
        from vtkmodules.vtkIOXdmf2 import vtkXdmfReader

        reader = vtkXdmfReader()
        reader.SetFileName(out)
        reader.UpdateInformation()
        steps = reader.GetOutputInformation(0).Get(vtkStreamingDemandDrivenPipeline.TIME_STEPS())
        reader.UpdateTimeStep(steps[len(steps) // 2])
        first = time.perf_counter() - start
        again = time.perf_counter()
        reader.UpdateTimeStep(steps[len(steps) // 2 + 1])
        return {
            "wall_s": first,
            "next_frame_s": time.perf_counter() - again,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        }
    elif kind == "ply":
        gd.export(result, out, quantity="healing")
    elif kind == "glb-points":
        gd.export(result, out, points=True)
    elif kind == "html":
        gd.view(result, out)
    return {
        "wall_s": time.perf_counter() - start,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def _size(*paths: Path) -> float:
    return sum(p.stat().st_size for p in paths if p.exists()) / 2**20


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="10000,100000,1000000")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--one", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(*args.one)))
        return 0
    print(f"export costs, {args.frames} frames (wall, peak RSS of the exporting process, size)")
    print(f"{'elements':>9} {'export':<12} {'wall':>8} {'peak RSS':>9} {'size':>10}  notes")
    for n in map(int, args.sizes.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            result = work / "r.nc"
            start = time.perf_counter()
            synthetic_result(result, n, args.frames)
            print(
                f"{n:>9} {'(result)':<12} {time.perf_counter() - start:>7.1f}s {'':>9} "
                f"{_size(result):>7.0f} MiB"
            )
            jobs = [  # (what, output, files whose sizes count)
                ("xdmf", work / "p.xdmf", (work / "p.xdmf", work / "p.h5")),
                ("vtk-frame", work / "p.xdmf", ()),
                ("ply", work / "p.ply", (work / "p.ply",)),
                ("glb-points", work / "p.glb", (work / "p.glb",)),
                ("html", work / "p.html", (work / "p.html",)),
            ]
            for kind, out, files in jobs:
                run = subprocess.run(
                    [sys.executable, __file__, "--one", kind, str(result), str(out)],
                    capture_output=True,
                    text=True,
                )
                if run.returncode:
                    print(f"{n:>9} {kind:<12} failed: {run.stderr.strip().splitlines()[-1]}")
                    continue
                r = json.loads(run.stdout.strip().splitlines()[-1])
                note = f"next frame {r['next_frame_s']:.2f} s" if "next_frame_s" in r else ""
                size = f"{_size(*files):>7.1f} MiB" if files else ""
                print(
                    f"{n:>9} {kind:<12} {r['wall_s']:>7.2f}s {r['peak_rss_mib']:>5.0f} MiB "
                    f"{size:>10}  {note}"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
