"""The long cases (`make bench-large`, about 30 minutes): the 24,500-element block's accuracy
against a fine explicit reference at every frame, the same for thin layers (0.2 and 0.1 mm;
alone: `python bench/large.py --thin`), the scaling rows of the 24,500- and 125,000-element
blocks, each in a fresh process, and the time checkpoints take in both."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent / "bench.py"


def against(ds, ref) -> str:  # noqa: ANN001 - xarray Datasets
    """How far ``ds`` is from the reference run ``ref``: frames, bonds, energy, time."""
    import numpy as np

    err = np.nanmax(np.abs(ds.temperature.values - ref.temperature.values), axis=1)
    bond = np.abs(ds.contact_bond_time.values - ref.contact_bond_time.values)
    heal = np.abs(ds.contact_healing.values - ref.contact_healing.values)
    above = np.abs(ds.time_above_tg.values - ref.time_above_tg.values)
    return (
        f"{ds.attrs['method']}: worst {err.max():.3f} K over {len(err)} frames "
        f"({(err > 0.5).sum()} over 0.5 K), bond time worst {np.nanmax(bond):.3f} s "
        f"(p99 {np.nanpercentile(bond, 99):.3f} s, {(bond > 0.05).sum()} contacts over "
        f"0.05 s), time above Tg worst {np.nanmax(above):.3f} s, "
        f"healing worst {np.nanmax(heal):.4f}, "
        f"energy {ds.attrs['energy_balance_relative_error']:.1e}; stepping "
        f"{ds.attrs['stepping_wall_time']:.1f} s"
    )


def block_accuracy(layers: int = 20, rows: int = 35, columns: int = 35) -> None:
    """The default method against Heun at a fortieth of the stability limit (the issue's
    acceptable reference where Euler at 0.5 ms would take too long)."""
    import gcode_dem as gd

    tp = gd.rectangle(layers, rows, columns)
    model = gd.build_model(tp)
    fine = gd.Parameters(
        method="heun+trbdf2",
        time_step=model.problem.stability_limit / 40,
        output_interval_printing=model.params.output_interval_printing,
        output_interval_cooling=model.params.output_interval_cooling,
    )
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        ref = gd.simulate(tp, fine, output=f"{tmp}/ref.nc")
        ref_wall = time.perf_counter() - start
        ds = gd.simulate(tp, output=f"{tmp}/fast.nc")
        print(
            f"{layers}x{rows}x{columns} ({layers * rows * columns:,} elements), "
            f"{against(ds, ref)}, reference {ref_wall:.0f} s"
        )
        ds.close()
        ref.close()


def thin_layers(layers: int = 10, rows: int = 20, columns: int = 20) -> None:
    """Blocks of 0.2 and 0.1 mm layers: the methods against Heun at a fortieth of the
    stability limit, at every frame (the limit scales with the element size squared)."""
    import dataclasses

    import gcode_dem as gd

    for height in (0.2e-3, 0.1e-3):
        base = gd.Parameters(layer_height=height)
        tp = gd.rectangle(layers, rows, columns, base)
        limit = gd.build_model(tp, base).problem.stability_limit
        fine = dataclasses.replace(base, method="heun+trbdf2", time_step=limit / 40)
        start = time.perf_counter()
        ref = gd.simulate(tp, fine)
        ref_wall = time.perf_counter() - start
        for method in ("heun+trbdf2", "rk3+trbdf2", "multirate"):
            ds = gd.simulate(tp, dataclasses.replace(base, method=method))
            print(
                f"{height * 1e3:.1f} mm layers ({layers * rows * columns:,} elements, "
                f"limit {limit * 1e3:.2f} ms), {against(ds, ref)}, reference {ref_wall:.0f} s"
            )


def main() -> int:
    if "--thin" in sys.argv:
        thin_layers()
        return 0
    print("accuracy at mid size: the default method against the fine reference")
    block_accuracy()
    print("\nthin layers: both methods against the fine reference")
    thin_layers()
    print("\nscaling: solid rectangles, print + cooldown, default method, streamed to NetCDF")
    for size in ("20x35x35", "50x50x50"):
        cmd = [sys.executable, str(BENCH), "--scaling", size]
        r = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)
        print(
            f"{r['elements']:>9,} {r['method']:>10} print {r['print_s']:.0f} s, simulated "
            f"{r['simulated_s']:.0f} s: stepping {r['stepping_s']:.1f} s, "
            f"wall {r['wall_s']:.1f} s, "
            f"peak RSS {r['peak_rss_mib']:.0f} MiB, {r['us_per_element_per_sim_s']:.3f} us per "
            "element per simulated s"
        )
    print("\ncheckpoints: time spent on them inside a run (docs/reliability.md)")
    for case in ("20x35x35", "50x50x50"):
        cmd = [sys.executable, str(BENCH.with_name("checkpoint_work.py")), case, "60"]
        print(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
