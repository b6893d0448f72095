"""The worked example of docs/calibration.md: measurements made by the model itself.

Writes out/calibration/probe.csv: three thermocouples in dataset 1 (the first layer, the
middle, the top layer), a reading every second, from a run with a convection coefficient of
20 W/(m^2 K) and a contact area fraction of 0.25 (Table 1 says 13 and 1/6), plus 0.5 K of
Gaussian noise. Then fit it with:

    gcode-dem calibrate --dataset 1 --measured out/calibration/probe.csv \\
        --fit convection_coefficient,contact_area_fraction -o out/calibration/fit.toml
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

import gcode_dem as gd
from gcode_dem.calibration import Probe, model_histories

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    out = ROOT / "out" / "calibration"
    out.mkdir(parents=True, exist_ok=True)
    tp = gd.paper_dataset(1)
    model = gd.build_model(tp)
    end = float(model.schedule.end)
    n = len(model.elements)
    picks = [n // 12, n // 2, n - n // 12]
    times = np.arange(0.0, end, 1.0)
    probes = [
        Probe(tuple(np.round(model.elements.position[i] * 1e3, 3)), times, times, times)
        for i in picks
    ]
    truth = gd.Parameters(convection_coefficient=20.0, contact_area_fraction=0.25)
    rng = np.random.default_rng(1)
    with open(out / "probe.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["time", "x", "y", "z", "temperature"])
        for p, v in zip(probes, model_histories(tp, truth, probes, "example"), strict=True):
            for t, temp in zip(p.time, v, strict=True):
                if np.isfinite(temp):
                    w.writerow(
                        [
                            f"{t:g}",
                            *(f"{c:g}" for c in p.position_mm),
                            f"{temp + rng.normal(0, 0.5):.2f}",
                        ]
                    )
    print(f"-> {out / 'probe.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
