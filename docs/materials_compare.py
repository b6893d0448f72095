"""What changes between materials: docs/materials.md's table and docs/images/materials.png.

Dataset 1 and the Prusa sample simulated with every built-in material (a sweep over
`material`), the nozzle and bed temperatures the material sets (the sample's own M104/M140
are overridden, so that each material prints at its own); per contact kind the mean bond
time (time above the bonding threshold) and the median and 5th percentile of healing.

usage: python docs/materials_compare.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import gcode_dem as gd
from gcode_dem.materials import MATERIALS

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "samples" / "prusa_box4x10x2.4_lh0.4_abs_rect100.gcode"


def main() -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(MATERIALS)
    base = gd.Parameters(
        deposition_temperature_from_file=False, plate_temperature_from_file=False, cooldown=120.0
    )
    parts = {"dataset 1": gd.paper_dataset(1), "Prusa sample": gd.read_gcode(SAMPLE)}
    windows = {
        label: gd.sweep(tp, {"material": names}, base, workers=2, progress=False)
        for label, tp in parts.items()
    }
    kinds = ["intrafilament", "intralayer", "interlayer"]
    print(
        "| part | material | Tg (K) | nozzle (K) | "
        + " | ".join(f"{k}: bond time (s) / healing median / p5" for k in kinds)
        + " |"
    )
    print("|---|---|---|---|" + "---|" * len(kinds))
    for label, w in windows.items():
        for m in names:
            cells = []
            for k in kinds:
                sel = {"material": m, "kind": k}
                cells.append(
                    f"{float(w.bond_time_mean.sel(sel)):.1f} / "
                    f"{float(w.healing_median.sel(sel)):.2f} / {float(w.healing_p5.sel(sel)):.2f}"
                )
            p = gd.Parameters.for_material(m)
            print(
                f"| {label} | {m} | {p.bond_threshold():.0f} | {p.deposition_temperature:.0f} | "
                + " | ".join(cells)
                + " |"
            )
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), constrained_layout=True)
    x = np.arange(len(names))
    for ax, (label, w) in zip(axes, windows.items(), strict=True):
        for j, k in enumerate(kinds):
            ax.bar(x + (j - 1) * 0.27, w.healing_p5.sel(kind=k).values, 0.27, label=k)
        ax.set_xticks(x, names)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("5th percentile of healing")
        ax.set_title(label)
    axes[1].legend(loc="upper right", fontsize="small")
    fig.suptitle("Weakest bonds by material (each at its own nozzle and bed temperature)")
    out = ROOT / "docs" / "images" / "materials.png"
    fig.savefig(out, dpi=110)
    print(f"\n-> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
