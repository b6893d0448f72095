"""The optimizer's report: the header of the written file, the text the CLI prints, the
NetCDF Dataset ``gcode-dem plot`` draws."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .._version import __version__

if TYPE_CHECKING:
    import xarray as xr

    from . import Optimized


def _minutes(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    return f"{m}m {s:02d}s"


def _bounds_text(r: Optimized) -> str:
    h, c = r.bounds
    return (
        f"interlayer healing p5 >= {h:g}, temperature at cover (p{r.goal.cover_percentile:g}) "
        f"<= {c - 273.15:.1f} C, layers {r.layer_range[0]}..{r.layer_range[1]}, "
        f"priority {r.goal.priority}, levers {','.join(r.goal.levers)}"
    )


def header(r: Optimized) -> list[str]:
    """Comment lines put at the top of the written file: what was changed."""
    changed = np.flatnonzero(r.plan.changed())
    lines = [
        f"gcode-dem {__version__} optimize: rewritten from {r.source}",
        f"gcode-dem optimize: bounds {_bounds_text(r)}",
        f"gcode-dem optimize: simulated print time {_minutes(r.before.print_time)} -> "
        f"{_minutes(r.after.print_time)}; "
        + ("every layer meets the bounds" if r.verdict_after.ok else "NOT every layer meets them"),
        "gcode-dem optimize: only F words and G4/M106/M104 lines differ from the input; "
        f"{len(changed)} layer(s) changed" + (":" if len(changed) else ""),
    ]
    lines += [f"gcode-dem optimize: layer {k + 1}: {r.plan.describe(k + 1)}" for k in changed]
    return lines


def summary(r: Optimized) -> str:
    """Per layer, before -> after: layer time, healing p5, temperature at cover, levers."""
    b, a, p = r.before, r.after, r.plan
    out = [
        f"optimize {r.source}: {_bounds_text(r)}",
        f"{'layer':>5} {'time (s)':>16} {'healing p5':>15} {'cover (C)':>15}  levers",
    ]
    show = p.changed() | r.verdict_before.cover | r.verdict_before.healing
    show |= r.verdict_after.cover | r.verdict_after.healing
    rows = np.flatnonzero(show)
    if len(rows) > 60:  # (a long file: the changed layers and the first and last)
        rows = np.unique(np.concatenate([rows[:30], rows[-30:]]))
    for k in rows:
        flag = " *" if (r.verdict_after.cover[k] or r.verdict_after.healing[k]) else ""
        out.append(
            f"{k + 1:>5} {b.layer_time[k]:>7.1f} -> {a.layer_time[k]:>5.1f} "
            f"{_num(b.healing_p5[k], 3)} -> {_num(a.healing_p5[k], 3)} "
            f"{_num(b.cover_temperature[k] - 273.15, 1)} -> "
            f"{_num(a.cover_temperature[k] - 273.15, 1)}"
            f"  {p.describe(k + 1)}{flag}"
        )
    if not len(rows):
        out.append("  (every layer met the bounds as sliced: nothing to change)")
    out.append(
        f"print time {_minutes(b.print_time)} -> {_minutes(a.print_time)} "
        f"({100 * (a.print_time / b.print_time - 1):+.1f} %); {r.simulations} simulations, "
        f"wall {r.wall_time:.1f} s"
    )
    unfixed = r.unfixed()
    if unfixed:
        out.append(f"{len(unfixed)} layer(s) miss a bound (* above); what ran out:")
        out += [f"  layer {layer}: {'; '.join(why)}" for layer, why in unfixed.items()]
    else:
        out.append("every layer meets the bounds")
    if r.verified is not None:
        out.append(
            f"check: {r.output} read back and simulated: "
            + ("meets the bounds" if r.verified else "DOES NOT meet the bounds")
        )
    return "\n".join(out)


def _num(value: float, decimals: int) -> str:
    return f"{value:>6.{decimals}f}" if np.isfinite(value) else f"{'-':>6}"


def to_dataset(r: Optimized) -> xr.Dataset:
    """Per layer before/after metrics and the levers (dimension ``layer``)."""
    import xarray as xr

    n = r.before.n_layers
    data = {}
    for name, unit, long in (
        ("layer_time", "s", "from the layer's first extrusion to the next layer's"),
        ("healing_p5", "1", "5th percentile of the layer's interlayer healing"),
        ("healing_min", "1", "least healed interlayer contact of the layer"),
        ("cover_temperature", "K", "the layer's temperature when covered (the percentile)"),
        ("cover_max", "K", "hottest element of the layer when covered"),
        ("fan", "1", "part fan in force while the layer prints, 0..1"),
        ("nozzle", "K", "mean deposition temperature of the layer"),
    ):
        for when, m in (("before", r.before), ("after", r.after)):
            data[f"{name}_{when}"] = (
                "layer",
                getattr(m, name),
                {"units": unit, "long_name": f"{long} ({when})"},
            )
    for name, field, unit, long in (
        ("speed_factor", "speed", "1", "factor on the layer's extrusion feed rates"),
        ("dwell", "dwell", "s", "G4 dwell inserted after the layer"),
        ("fan_set", "fan", "1", "fan set for the layer (NaN: the file's)"),
        ("nozzle_set", "nozzle", "K", "nozzle set for the layer (NaN: the file's)"),
    ):
        data[name] = ("layer", getattr(r.plan, field), {"units": unit, "long_name": long})
    unfixed = r.unfixed()
    data["unfixed"] = (
        "layer",
        np.array(["; ".join(unfixed.get(k + 1, [])) for k in range(n)], dtype=object),
        {"long_name": "what the layer misses after, and the levers that ran out"},
    )
    h, c = r.bounds
    attrs = {
        "gcode_dem_result": "optimization",
        "gcode_dem_version": __version__,
        "source": r.source,
        "output": str(r.output) if r.output is not None else "",
        "min_healing": h,
        "max_cover_temperature": c,
        "max_cover_temperature_units": "K",
        "cover_percentile": r.goal.cover_percentile,
        "priority": r.goal.priority,
        "levers": ",".join(r.goal.levers),
        "first_layer": r.layer_range[0],
        "last_layer": r.layer_range[1],
        "print_time_before": r.before.print_time,
        "print_time_after": r.after.print_time,
        "print_time_units": "s",
        "simulations": r.simulations,
        "wall_time": r.wall_time,
        "met": int(r.met),
        "verified": -1 if r.verified is None else int(r.verified),
    }
    return xr.Dataset(data, coords={"layer": np.arange(1, n + 1)}, attrs=attrs)
