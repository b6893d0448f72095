"""Memory of reading big files (`make bench-memory`): peak RSS of `gd.read_gcode` on
generated PrusaSlicer-like files of 1, 5 and 10 million lines, and of the model build
(elements, contacts, network) on one of 100,000 lines (about a million elements: the
million-line file would be ten million), each in a fresh process."""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def measure(path: str, build: bool) -> dict:
    import gcode_dem as gd

    start = time.perf_counter()
    tp = gd.read_gcode(path)
    out = {"read_s": time.perf_counter() - start, "moves": tp.n_moves}
    out["read_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if build:
        start = time.perf_counter()
        model = gd.build_model(tp)
        out.update(
            build_s=time.perf_counter() - start,
            elements=len(model.elements),
            contacts=len(model.contacts),
            build_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        )
    return out


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--one":
        print(json.dumps(measure(sys.argv[2], sys.argv[3] == "1")))
        return 0
    from prusa_like import write

    sizes = [int(a) for a in sys.argv[1:]] or [100_000, 1_000_000, 5_000_000, 10_000_000]
    print("| lines | file | moves | read | peak RSS reading | elements | build | peak RSS built |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            path = f"{tmp}/big{n}.gcode"
            write(path, n)
            size = Path(path).stat().st_size / 2**20
            build = n <= 100_000
            cmd = [sys.executable, __file__, "--one", path, "1" if build else "0"]
            r = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)
            built = (
                f"{r['elements']:,} | {r['build_s']:.1f} s | {r['build_rss_mib']:,.0f} MiB"
                if build
                else "- | - | -"
            )
            print(
                f"| {n:,} | {size:,.0f} MiB | {r['moves']:,} | {r['read_s']:.1f} s | "
                f"{r['read_rss_mib']:,.0f} MiB | {built} |",
                flush=True,
            )
            Path(path).unlink()
    return 0


if __name__ == "__main__":
    sys.exit(main())
