"""Where a multirate run's stepping goes: timers around each part of it.

``python bench/parts.py LAYERS ROWS COLUMNS`` simulates ``gd.rectangle(LAYERS, ROWS,
COLUMNS)`` in memory with multirate's parts wrapped in timers and prints the stepping time
and each part's total (nested parts are inside their callers': the slow set's conjugate
gradients inside its TR-BDF2 step, everything inside the macro steps but the cooldown).
docs/performance.md has the figures.
"""

from __future__ import annotations

import collections
import sys
import time

import gcode_dem as gd
from gcode_dem import records
from gcode_dem.stepping import cooldown, multirate

spent: collections.Counter = collections.Counter()


def timed(owner: object, name: str, label: str) -> None:
    inner = getattr(owner, name)

    def wrapper(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        start = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            spent[label] += time.perf_counter() - start

    setattr(owner, name, wrapper)


PARTS = [
    (multirate._Multirate, "macro_step", "macro steps"),
    (multirate._FastSet, "run", "fast set's runs"),
    (multirate._FastSet, "__init__", "building the fast sets"),
    (multirate._FastSet, "record_events", "depositions"),
    (multirate._Multirate, "slow_step", "slow set's TR-BDF2"),
    (multirate, "jacobi_cg", "slow set's conjugate gradients"),
    (multirate._Multirate, "flux", "flux at each macro step"),
    (multirate._Multirate, "_prediction", "prediction"),
    (records.ElementRecord, "take", "sub-record's take"),
    (records.ElementRecord, "put", "sub-record's put"),
    (records.ElementRecord, "step", "whole record's steps (and the cooldown's)"),
    (cooldown.Cooldown, "run", "cooldown"),
]


def main(argv: list[str]) -> int:
    layers, rows, columns = (int(x) for x in argv[:3])
    for owner, name, label in PARTS:
        timed(owner, name, label)
    ds = gd.simulate(gd.rectangle(layers, rows, columns))
    print(f"{ds.sizes['element']:,} elements: stepping {ds.attrs['stepping_wall_time']:.2f} s")
    for label, seconds in spent.most_common():
        print(f"  {label:45s} {seconds:7.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
