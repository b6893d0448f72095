"""Time a run spends on checkpointing, measured inside it: the raw copy of the frames, the
checkpoints themselves (with the skeleton), the fingerprint, the clean-up. Less noisy than
the wall times with and without (`checkpoint_cost.py`): this machine's speed drifts by 10-15 %
between runs of the same case.

    python bench/checkpoint_work.py CASE INTERVAL   (CASE: dataset1 or LxRxC)
"""

from __future__ import annotations

import sys
import tempfile
import time


def main(case: str, interval: float) -> str:
    import gcode_dem as gd
    from gcode_dem import checkpoint as ck

    spent: dict[str, float] = {}

    def timed(owner, name: str, label: str) -> None:  # noqa: ANN001 - a class or module
        f = getattr(owner, name)

        def g(*a, **k):  # noqa: ANN002, ANN003, ANN202
            t = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                spent[label] = spent.get(label, 0.0) + time.perf_counter() - t

        setattr(owner, name, g)

    timed(ck.FrameFile, "write", "raw frames")
    timed(ck.Checkpointer, "save", "checkpoints")
    timed(ck, "fingerprint", "fingerprint")
    timed(ck, "remove_partial", "clean-up")
    tp = gd.paper_dataset(1) if case == "dataset1" else gd.rectangle(*map(int, case.split("x")))
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        ds = gd.simulate(tp, gd.Parameters(checkpoint_interval=interval), output=f"{tmp}/r.nc")
        wall = time.perf_counter() - start
        frames = ds.sizes["time"]
        ds.close()
    total = sum(spent.values())
    parts = ", ".join(f"{k} {v:.3f} s" for k, v in spent.items())
    return (
        f"{case}, checkpoint_interval = {interval:g} s: run {wall:.2f} s, {frames} frames; "
        f"checkpointing {total:.3f} s = {100 * total / wall:.1f} % ({parts})"
    )


if __name__ == "__main__":
    print(main(sys.argv[1], float(sys.argv[2])))
