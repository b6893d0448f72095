"""The million-element cases of issue 10 (`make bench-million`): input to closed NetCDF,
bonds on, each at most ``--minutes`` of wall time (5 by default: the target).

- a generated 100 x 100 x 100 rectangle (``gcode-dem rectangle``);
- the Cura UltiGCode tensile plate of ``../shared/gcode`` (0.2 mm layers), if it is there;
- a PrusaSlicer-like 40 x 40 x 12 mm box, 100 % rectilinear infill, 0.2 mm layers
  (``prusa_like.box``, about a million elements).

Each runs in a process of its own through the CLI, as a user would run it. A case that has
not finished when its time is up is stopped by SIGTERM (it writes its checkpoint and says
how to resume); the line printed then is where it got to, from its progress log, and the
time it said was left. The peak RSS is the process's (``wait4``).
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PLATE = "cura5.0.0_ultigcode_fwretract_volumetricE_pyGCodeDecode_UM2_0_platte_klein.gcode"
PROGRESS = re.compile(
    r"t = ([\d.]+) of ([\d.]+) s simulated, (\d+) of (\d+) elements deposited"
    r"(?:.*?about (\d+) s of the print left)?"
)


def cases(tmp: Path, shared: Path) -> list[tuple[str, list[str]]]:
    sys.path.insert(0, str(HERE))
    from prusa_like import box

    box_path = tmp / "box40x40x12.gcode"
    box(str(box_path), 12.0)
    out = []
    out.append(
        (
            "100 x 100 x 100 block",
            ["rectangle", "--layers", "100", "--rows", "100", "--columns", "100"],
        )
    )
    plate = shared / "gcode" / PLATE
    if plate.is_file():
        out.append(("Cura UltiGCode tensile plate", ["simulate", str(plate)]))
    else:
        print(f"(no {plate}: the tensile plate is skipped)")
    out.append(("PrusaSlicer-like 40 x 40 x 12 mm box", ["simulate", str(box_path)]))
    return out


def run(args: list[str], output: Path, minutes: float) -> dict:
    """One case through the CLI, stopped by SIGTERM after ``minutes``."""
    cmd = [sys.executable, "-m", "gcode_dem", *args, "-o", str(output)]
    start = time.perf_counter()
    summary = output.with_suffix(".stdout")
    with open(summary, "w") as out:  # (a file: a pipe nobody reads could fill and block it)
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.PIPE, text=True)
    last: list[str] = []
    said: list[str] = [""]  # its last line of another kind (an error, if it fails)

    def follow() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            if PROGRESS.search(line):
                last[:] = [line]
            elif line.strip():
                said[0] = line.strip()

    reader = threading.Thread(target=follow, daemon=True)
    reader.start()
    stopped = False
    while True:  # (wait4, not Popen.wait: the child's own peak RSS comes with it)
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        if time.perf_counter() - start > 60 * minutes and not stopped:
            proc.send_signal(signal.SIGTERM)
            stopped = True
        time.sleep(0.5)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - start
    reader.join(timeout=5)
    stdout = summary.read_text()
    result = {
        "wall_s": wall,
        "peak_rss_mb": usage.ru_maxrss / 1024,
        "finished": not stopped,
        "code": proc.returncode,
        "said": said[0],
    }
    if last:
        m = PROGRESS.search(last[0])
        assert m is not None
        result.update(
            reached_s=float(m[1]),
            simulated_s=float(m[2]),
            deposited=int(m[3]),
            elements=int(m[4]),
            left_s=float(m[5]) if m[5] else None,
        )
    m = re.search(r"([\d,]+) elements", stdout)
    if m and "elements" not in result:
        result["elements"] = int(m[1].replace(",", ""))
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=5.0, help="wall time per case (target 5)")
    ap.add_argument("--shared", type=Path, default=HERE.parent.parent / "shared")
    a = ap.parse_args(argv)
    print(f"million-element cases, bonds on, at most {a.minutes:g} min each (targets: 5 min, 3 GB)")
    with tempfile.TemporaryDirectory() as tmp:
        for label, args in cases(Path(tmp), a.shared):
            r = run(args, Path(tmp) / "result.nc", a.minutes)
            rss = f"peak RSS {r['peak_rss_mb']:,.0f} MB"
            if r["finished"] and r["code"] == 0:
                met = r["wall_s"] <= 300 and r["peak_rss_mb"] <= 3000
                print(
                    f"{label}: {r.get('elements', 0):,} elements, done in {r['wall_s']:.0f} s, "
                    f"{rss}: {'met' if met else 'not met'}"
                )
            elif r["finished"]:
                print(f"{label}: failed (exit {r['code']}) after {r['wall_s']:.0f} s: {r['said']}")
            elif "reached_s" in r:
                left = f", about {r['left_s']:,.0f} s of the print left" if r["left_s"] else ""
                print(
                    f"{label}: {r['elements']:,} elements, stopped after {r['wall_s']:.0f} s "
                    f"at t = {r['reached_s']:,.0f} of {r['simulated_s']:,.0f} s simulated, "
                    f"{r['deposited']:,} elements deposited{left}, {rss}: not met"
                )
            else:
                print(
                    f"{label}: stopped after {r['wall_s']:.0f} s before its first progress "
                    f"line (building the model), {rss}: not met"
                )
            for leftover in Path(tmp).glob("result.*"):
                _remove(leftover)
    return 0


def _remove(path: Path) -> None:
    import shutil

    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


if __name__ == "__main__":
    sys.exit(main())
