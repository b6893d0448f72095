"""Figures of a result (matplotlib, imported only here)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .atomic import atomic_path
from .errors import GcodeDemError, OutputError

if TYPE_CHECKING:
    import xarray as xr


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise GcodeDemError("plotting needs matplotlib: pip install 'gcode-dem[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def instants(ds: xr.Dataset) -> list[tuple[str, float]]:
    """The paper's six instants saved in ``ds`` as (name, time) pairs."""
    names = str(ds.attrs.get("instant_names", "")).split("; ")
    times = np.atleast_1d(ds.attrs.get("instant_times", []))
    if len(names) != len(times) or not len(times):
        raise GcodeDemError("result has no instant_times attribute; not a gcode-dem result?")
    return list(zip(names, (float(t) for t in times), strict=True))


def telling_elements(ds: xr.Dataset) -> dict[str, int]:
    """First, middle and last element, and an edge and an interior one of the middle layer."""
    n = ds.sizes["element"]
    layer = ds["layer"].values
    x, y = ds["x"].values, ds["y"].values
    mid_layer = int(np.median(layer))
    in_layer = np.flatnonzero(layer == mid_layer)
    # distance to the layer's bounding box: 0 on its edge, largest deep inside
    xs, ys = x[in_layer], y[in_layer]
    depth = np.minimum.reduce([xs - xs.min(), xs.max() - xs, ys - ys.min(), ys.max() - ys])
    on_edge = in_layer[depth <= depth.min() + 1e-12]
    return {
        "first": 0,
        "middle": (n + 1) // 2 - 1,
        "last": n - 1,
        f"edge (layer {mid_layer})": int(on_edge[len(on_edge) // 2]),
        f"interior (layer {mid_layer})": int(in_layer[np.argmax(depth)]),
    }


def plot_result(ds: xr.Dataset, directory: Path) -> list[Path]:
    """Write ``profiles.png``, ``map3d.png``, ``histories.png`` and, with bond results,
    ``bonds.png`` and ``bonds_map3d.png`` into ``directory``."""
    plt = _pyplot()
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{directory}: cannot create directory ({exc.strerror})") from None
    figures = {
        "profiles.png": _profiles(plt, ds),
        "map3d.png": _maps(plt, ds),
        "histories.png": _histories(plt, ds),
    }
    if "contact_bond_time" in ds and np.isfinite(ds["contact_bond_time"].values).any():
        figures["bonds.png"] = _bonds(plt, ds)
        figures["bonds_map3d.png"] = _weakest_map(plt, ds)
    paths = []
    for name, fig in figures.items():
        path = directory / name
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
        plt.close(fig)
        paths.append(path)
    return paths


def _frame(ds: xr.Dataset, t: float) -> np.ndarray:
    return ds["temperature"].sel(time=t, method="nearest").values


def _profiles(plt, ds: xr.Dataset):
    """Temperature against element number at the six instants (paper Figs. 4-9)."""
    number = ds["element"].values + 1
    fig, axes = plt.subplots(2, 3, figsize=(15, 8), constrained_layout=True)
    for ax, (name, t) in zip(axes.flat, instants(ds), strict=True):
        temp = _frame(ds, t)
        printed = np.isfinite(temp)
        ax.plot(number[printed], temp[printed], ".", ms=2, color="tab:red", label="printed")
        if (~printed).any():
            ax.axvspan(
                number[~printed].min() - 0.5,
                number[~printed].max() + 0.5,
                color="0.85",
                label="not yet printed",
            )
        span = np.nanmax(temp) - np.nanmin(temp)
        ax.set_title(f"{name}: t = {t:.2f} s, span {span:.2f} K")
        ax.set_xlabel("element number (deposition order)")
        ax.set_ylabel("temperature (K)")
        ax.set_xlim(0.5, number[-1] + 0.5)
        ax.legend(loc="best", fontsize="small")
    fig.suptitle(f"Element temperatures — {ds.attrs.get('source', '')}")
    return fig


def _maps(plt, ds: xr.Dataset):
    """3D scatter of element centres coloured by temperature at the six instants."""
    mm = 1e3
    x, y, z = (ds[c].values * mm for c in ("x", "y", "z"))
    fig = plt.figure(figsize=(16, 9), constrained_layout=True)
    for k, (name, t) in enumerate(instants(ds)):
        ax = fig.add_subplot(2, 3, k + 1, projection="3d")
        temp = _frame(ds, t)
        printed = np.isfinite(temp)
        ax.scatter(x[~printed], y[~printed], z[~printed], s=2, c="0.75", alpha=0.5)
        sc = ax.scatter(x[printed], y[printed], z[printed], s=6, c=temp[printed], cmap="inferno")
        fig.colorbar(sc, ax=ax, shrink=0.6, label="temperature (K)")
        ax.set_title(f"{name}: t = {t:.2f} s")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        for setter, v in ((ax.set_xlim, x), (ax.set_ylim, y), (ax.set_zlim, z)):
            setter(v.min(), v.max() if np.ptp(v) else v.min() + 1)
        ax.set_box_aspect((np.ptp(x) or 1, np.ptp(y) or 1, np.ptp(z) or 1))
    fig.suptitle("Element centres coloured by temperature (grey: not yet printed)")
    return fig


def _histories(plt, ds: xr.Dataset):
    """Temperature histories of a few telling elements, whole run and printing phase."""
    picks = telling_elements(ds)
    time = ds["time"].values
    print_end = float(ds.attrs["print_end_time"])
    # read only the histories plotted (a big result does not fit in memory whole)
    chosen = sorted(set(picks.values()))
    columns = ds["temperature"].isel(element=chosen).values  # one pass through the file
    histories = {e: columns[:, k] for k, e in enumerate(chosen)}
    fig, (ax_all, ax_print) = plt.subplots(1, 2, figsize=(14, 5), constrained_layout=True)
    for ax, until in ((ax_all, time[-1]), (ax_print, print_end)):
        sel = time <= until + 1e-9
        for label, e in picks.items():
            # start each history at its deposition, which may fall between saved frames
            t0 = float(ds["deposition_time"].values[e])
            after = sel & (time > t0)
            ax.plot(
                np.concatenate([[t0], time[after]]),
                np.concatenate([[ds["deposition_temperature"].values[e]], histories[e][after]]),
                label=f"{label}: #{e + 1}",
            )
        ax.plot(time[sel], ds["plate_temperature"].values[sel], "k--", label="plate")
        ax.axvline(print_end, color="0.5", lw=0.8)
        ax.set_xlabel("time since first deposition (s)")
        ax.set_ylabel("temperature (K)")
    ax_all.set_title("whole run (vertical line: print end)")
    ax_print.set_title("while printing")
    ax_print.legend(fontsize="small")
    return fig


_KIND_COLOURS = {"intrafilament": "tab:blue", "intralayer": "tab:orange", "interlayer": "tab:green"}


def _bonds(plt, ds: xr.Dataset):
    """Bond time and healing per contact kind (histograms), and both against layer."""
    kind = ds["contact_kind"].values.astype(str)
    bond = ds["contact_bond_time"].values
    heal = ds["contact_healing"].values
    layer = ds["layer"].values[ds["contact_second"].values]
    fig, axes = plt.subplots(2, 2, figsize=(13, 9), constrained_layout=True)
    thr = float(ds.attrs.get("bond_threshold", np.nan))
    for k, colour in _KIND_COLOURS.items():
        sel = (kind == k) & np.isfinite(bond)
        if not sel.any():
            continue
        label = f"{k} ({sel.sum()})"
        axes[0, 0].hist(bond[sel], bins=40, histtype="step", color=colour, label=label)
        axes[0, 1].hist(
            heal[sel], bins=40, range=(0, 1), histtype="step", color=colour, label=label
        )
        layers = np.unique(layer[sel])
        for ax, values in ((axes[1, 0], bond), (axes[1, 1], heal)):
            med = [np.median(values[sel & (layer == L)]) for L in layers]
            p5 = [np.percentile(values[sel & (layer == L)], 5) for L in layers]
            ax.plot(layers, med, "o-", color=colour, label=f"{k}: median")
            ax.plot(layers, p5, "v--", color=colour, alpha=0.6, label=f"{k}: 5th percentile")
    axes[0, 0].set_xlabel(f"bond time: time above {thr:.1f} K (s)")
    axes[0, 1].set_xlabel("degree of healing")
    for ax in axes[0]:
        ax.set_ylabel("contacts")
        ax.legend(fontsize="small")
    axes[1, 0].set_ylabel("bond time (s)")
    axes[1, 1].set_ylabel("degree of healing")
    for ax in axes[1]:
        ax.set_xlabel("layer (of the later element)")
        ax.legend(fontsize="x-small")
    fig.suptitle(f"Bonds per contact kind — {ds.attrs.get('source', '')}")
    return fig


def _weakest_map(plt, ds: xr.Dataset, fraction: float = 0.05):
    """Interfaces in 3D: all contacts faint, the least healed ``fraction`` coloured."""
    mm = 1e3
    a, b = ds["contact_first"].values, ds["contact_second"].values
    x, y, z = ((ds[c].values[a] + ds[c].values[b]) / 2 * mm for c in ("x", "y", "z"))
    heal = ds["contact_healing"].values
    bond = ds["contact_bond_time"].values
    ok = np.isfinite(heal)
    order = np.lexsort((bond, heal))
    order = order[ok[order]]
    weak = order[: max(1, int(fraction * ok.sum()))]
    fig = plt.figure(figsize=(11, 8), constrained_layout=True)
    ax = fig.add_subplot(projection="3d")
    ax.scatter(x[ok], y[ok], z[ok], s=1, c="0.8", alpha=0.3)
    sc = ax.scatter(x[weak], y[weak], z[weak], s=12, c=heal[weak], cmap="viridis_r")
    fig.colorbar(sc, ax=ax, shrink=0.6, label="degree of healing")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_box_aspect((np.ptp(x) or 1, np.ptp(y) or 1, np.ptp(z) or 1))
    ax.set_title(f"The {len(weak)} least healed contacts ({fraction:.0%}); grey: all contacts")
    return fig


# --------------------------------------------------------------------------- sweeps
SWEEP_SUMMARIES = ("healing_p5", "healed_fraction")


def plot_sweep(
    ds: xr.Dataset, directory: Path, summary: str | None = None, kind: str = "interlayer"
) -> list[Path]:
    """The process window of a sweep: ``window_<summary>.png`` for ``summary`` (by
    default the interlayer healing's 5th percentile and the healed fraction), a heat map
    over the first two varied parameters, small multiples over a third (and fourth), the
    healing threshold's contour, failed runs crossed out."""
    plt = _pyplot()
    names = [summary] if summary else list(SWEEP_SUMMARIES)
    for name in names:
        if name not in ds.data_vars or name == "error":
            known = ", ".join(v for v in ds.data_vars if v != "error")
            raise GcodeDemError(f"unknown summary {name!r}; choose one of {known}")
    if kind not in ds["kind"].values:
        raise GcodeDemError(
            f"unknown contact kind {kind!r}; choose one of {list(ds['kind'].values)}"
        )
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{directory}: cannot create directory ({exc.strerror})") from None
    paths = []
    for name in names:
        var = ds[name].sel(kind=kind) if "kind" in ds[name].dims else ds[name]
        fig = _window(plt, ds, var, name, kind)
        path = directory / f"window_{name}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, format="png")
        plt.close(fig)
        paths.append(path)
    return paths


def _window(plt, ds: xr.Dataset, var, name: str, kind: str):
    failed = ds["error"].astype(str) != ""
    dims = list(var.dims)
    label = f"{name} ({kind})" if "kind" in ds[name].dims else name
    units = var.attrs.get("units", "")
    if dims == ["run"] or len(dims) == 1:
        fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
        x = ds[dims[0]].values if dims != ["run"] else np.arange(var.sizes["run"])
        ax.plot(x, var.values, "o-")
        ax.plot(x[failed.values], np.zeros(int(failed.sum())), "rx", label="failed")
        _threshold_line(ax, ds, name)
        ax.set_xlabel(dims[0])
        ax.set_ylabel(f"{label} ({units})")
        ax.set_title(f"process window: {label}")
        return fig
    x_dim, y_dim, *rest = dims
    panels = [{}]
    for d in rest[:2]:  # small multiples over a third and a fourth parameter
        panels = [{**p, d: v} for p in panels for v in ds[d].values]
    fixed = {d: ds[d].values[0] for d in rest[2:]}
    cols = min(len(panels), 4)
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(
        rows,
        cols,
        figsize=(4.6 * cols + 1, 3.8 * rows + 0.6),
        squeeze=False,
        constrained_layout=True,
    )
    finite = var.values[np.isfinite(var.values)]
    lo, hi = (finite.min(), finite.max()) if len(finite) else (0.0, 1.0)
    for ax, panel in zip(axes.flat, panels, strict=False):
        sel = {**panel, **fixed}
        z = var.sel(sel).transpose(y_dim, x_dim)
        bad = failed.sel(sel).transpose(y_dim, x_dim).values
        xs, ys = ds[x_dim].values, ds[y_dim].values
        mesh = ax.pcolormesh(_edges(xs), _edges(ys), z.values, cmap="viridis", vmin=lo, vmax=hi)
        for (j, i), value in np.ndenumerate(z.values):
            text = "failed" if bad[j, i] else f"{value:.3g}"
            bright = np.isfinite(value) and (value - lo) > 0.6 * (hi - lo)  # (viridis's yellow)
            colour = "red" if bad[j, i] else ("black" if bright else "white")
            ax.text(xs[i], ys[j], text, ha="center", va="center", fontsize=8, color=colour)
        threshold = _threshold(ds, name)
        if threshold is not None and len(xs) > 1 and len(ys) > 1 and np.isfinite(z.values).any():
            ax.contour(xs, ys, z.values, levels=[threshold], colors="red", linewidths=1.5)
        ax.set_xlabel(f"{x_dim} ({ds[x_dim].attrs.get('units', '')})")
        ax.set_ylabel(f"{y_dim} ({ds[y_dim].attrs.get('units', '')})")
        ax.set_title(", ".join(f"{k} = {v:g}" for k, v in sel.items()) or label, fontsize=9)
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    fig.colorbar(mesh, ax=axes, label=f"{label} ({units})", shrink=0.8)
    note = f"; red line: {_threshold(ds, name):g}" if _threshold(ds, name) is not None else ""
    fig.suptitle(f"process window: {label}{note}\n{ds.attrs.get('source', '')}", fontsize=10)
    return fig


def _threshold(ds: xr.Dataset, name: str) -> float | None:
    """The healing threshold where the summary is a healing: its contour."""
    return float(ds.attrs.get("healed", 0.9)) if name.startswith("healing_") else None


def _threshold_line(ax, ds: xr.Dataset, name: str) -> None:
    threshold = _threshold(ds, name)
    if threshold is not None:
        ax.axhline(threshold, color="red", lw=1, ls="--", label=f"healed = {threshold:g}")
        ax.legend()


def _edges(values: np.ndarray) -> np.ndarray:
    """Cell edges around the values (for a heat map over uneven parameter values)."""
    values = np.asarray(values, dtype=float)
    if len(values) == 1:
        return np.array([values[0] - 0.5, values[0] + 0.5])
    mid = (values[1:] + values[:-1]) / 2
    return np.concatenate([[2 * values[0] - mid[0]], mid, [2 * values[-1] - mid[-1]]])


# --------------------------------------------------------------------------- calibrations
def plot_calibration(ds: xr.Dataset, directory: Path) -> list[Path]:
    """``calibration.png``: per probe the measured temperatures against the model's with
    the starting and the fitted parameters."""
    plt = _pyplot()
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{directory}: cannot create directory ({exc.strerror})") from None
    n = ds.sizes["probe"]
    cols = min(n, 3)
    rows = -(-n // cols)
    fig, axes = plt.subplots(
        rows, cols, figsize=(5 * cols, 3.6 * rows), squeeze=False, constrained_layout=True
    )
    owner = ds["sample_probe"].values
    for k, ax in enumerate(axes.flat):
        if k >= n:
            ax.set_visible(False)
            continue
        mine = owner == k
        t = ds["time"].values[mine]
        ax.plot(t, ds["measured"].values[mine], ".", ms=3, color="k", label="measured")
        ax.plot(t, ds["initial"].values[mine], "--", color="tab:blue", label="start")
        ax.plot(t, ds["fitted"].values[mine], "-", color="tab:red", label="fitted")
        x, y, z = (float(ds[f"probe_{c}"].values[k]) for c in "xyz")
        ax.set_title(
            f"probe ({x:g}, {y:g}, {z:g}) mm: RMS {float(ds['residual_rms'].values[k]):.2f} K",
            fontsize=9,
        )
        ax.set_xlabel("time (s)")
        ax.set_ylabel("temperature (K)")
    axes.flat[0].legend(fontsize="small")
    fitted = ", ".join(
        f"{p} = {v:.4g}"
        for p, v in zip(ds["parameter"].values, ds["fitted_value"].values, strict=True)
    )
    fig.suptitle(f"calibration: {fitted}", fontsize=10)
    path = directory / "calibration.png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return [path]


def plot_optimization(ds: xr.Dataset, directory: Path) -> list[Path]:
    """``optimization.png``: per layer, before and after the optimizer, the layer time, the
    interlayer healing's 5th percentile and the temperature at cover with their bounds,
    and the levers it set."""
    plt = _pyplot()
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{directory}: cannot create directory ({exc.strerror})") from None
    layer = ds["layer"].values
    fig, axes = plt.subplots(4, 1, figsize=(8, 10), sharex=True, constrained_layout=True)
    a = ds.attrs
    rows = (
        ("layer_time", "layer time (s)", None, 1.0, 0.0),
        ("healing_p5", "interlayer healing p5", float(a["min_healing"]), 1.0, 0.0),
        ("cover_temperature", "at cover (C)", float(a["max_cover_temperature"]), 1.0, -273.15),
    )
    for ax, (name, label, bound, scale, shift) in zip(axes, rows, strict=False):
        for when, style in (("before", "o--"), ("after", "s-")):
            ax.plot(layer, ds[f"{name}_{when}"].values * scale + shift, style, ms=3, label=when)
        if bound is not None:
            ax.axhline(bound + shift, color="k", lw=0.8, ls=":", label="bound")
        ax.set_ylabel(label)
        first, last = int(a["first_layer"]), int(a["last_layer"])
        ax.axvspan(first - 0.5, last + 0.5, color="0.93", zorder=-1)
    axes[0].legend(fontsize="small", ncols=3)
    ax = axes[3]
    ax.bar(layer, ds["dwell"].values, color="tab:gray", label="dwell after (s)")
    ax.set_ylabel("dwell (s)")
    twin = ax.twinx()
    twin.plot(layer, ds["speed_factor"].values, "^-", ms=3, color="tab:green", label="feed factor")
    nozzle = ds["nozzle_after"].values - ds["nozzle_before"].values
    twin.plot(layer, nozzle / 10.0, "v-", ms=3, color="tab:red", label="nozzle +10 K")
    twin.plot(layer, ds["fan_after"].values, "x-", ms=3, color="tab:blue", label="fan")
    twin.set_ylabel("feed factor, fan, nozzle / 10 K")
    lines = ax.get_legend_handles_labels()
    more = twin.get_legend_handles_labels()
    ax.legend(
        lines[0] + more[0],
        lines[1] + more[1],
        fontsize="small",
        ncols=4,
        loc="lower left",
        bbox_to_anchor=(0.0, 1.0),
        frameon=False,
    )
    ax.set_xlabel("layer")
    t0, t1 = float(a["print_time_before"]), float(a["print_time_after"])
    fig.suptitle(
        f"optimize {Path(str(a['source'])).name}: print {t0:.0f} s -> {t1:.0f} s, "
        f"{int(a['simulations'])} simulations"
        + ("" if int(a["met"]) else " (bounds NOT met everywhere)"),
        fontsize=10,
    )
    path = directory / "optimization.png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return [path]
