"""One self-contained HTML page of a result (plotly, imported only here).

The page: the part in 3D, coloured by temperature, with a time slider (and play button)
over the frames; buttons that switch to per-element results (time above Tg, reheat
peak) and per-contact results (healing, bond time, drawn at the contacts' midpoints);
beside it the temperature histories of five picked elements, marked in the 3D view, with
a cursor at the slider's time. plotly.js is embedded, so the page opens without a
network.

Big parts are decimated so that the page stays small enough for a browser: at most
``max_points`` elements (and as many contacts) are drawn, every k-th in deposition
order, and at most ``max_frames`` frames, evenly spread (the first, the paper's instants
and the last always among them), with at most ``max_values`` colour values in all. The
page says what it shows ("every 4th of 120,000 elements").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .errors import GcodeDemError, OutputError
from .export.result import QUANTITIES, Result

MM = 1e3
NOT_PRINTED = "#d9d9d9"


@dataclass(frozen=True)
class Budget:
    """How much of a result a page draws (see the module doc)."""

    max_points: int = 30_000
    max_frames: int = 150
    max_values: int = 3_000_000

    def __post_init__(self) -> None:
        for name in ("max_points", "max_frames", "max_values"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise GcodeDemError(f"{name} must be a positive whole number, got {value!r}")


def _plotly():
    try:
        import plotly.graph_objects as go
        from plotly.subplots import make_subplots
    except ImportError:
        raise GcodeDemError("the page needs plotly: pip install 'gcode-dem[view]'") from None
    return go, make_subplots


def _every(n: int, limit: int) -> int:
    return max(1, -(-n // limit))


def pick_frames(result: Result, budget: Budget, points: int) -> np.ndarray:
    """Frame indices to draw: evenly spread, with the first, the last and the paper's
    instants among them."""
    t = result.times
    limit = max(2, min(budget.max_frames, budget.max_values // max(points, 1)))
    if len(t) <= limit:
        return np.arange(len(t))
    instants = {
        int(np.argmin(np.abs(t - float(i))))
        for i in np.atleast_1d(result.ds.attrs.get("instant_times", []))
    }
    even = np.linspace(0, len(t) - 1, max(2, limit - len(instants))).round().astype(int)
    return np.array(sorted(instants | set(even.tolist())))[:limit]


def _picked(result: Result) -> dict[str, int]:
    from .plotting import telling_elements

    return telling_elements(result.ds)


def write_page(result: Result, output: Path, budget: Budget | None = None) -> dict:
    """Write the page to ``output``; returns what it shows (counts, decimation)."""
    go, make_subplots = _plotly()
    budget = budget or Budget()
    n, m = result.n_elements, result.n_contacts
    step = _every(n, budget.max_points)
    shown = np.arange(0, n, step)
    frames = pick_frames(result, budget, len(shown))
    xyz = result.centres[shown] * MM
    temps = np.array([result.frame(int(k))[shown] for k in frames])
    lo, hi = float(np.nanmin(temps)), float(np.nanmax(temps))
    span = hi - lo if hi > lo else 1.0
    below = lo - span / 20  # where not-yet-printed elements sit on the colour scale
    g = (lo - below) / (hi - below)  # (lo maps here: inferno from g on, grey below)
    scale = [[0.0, NOT_PRINTED], [g * (1 - 1e-6), NOT_PRINTED]]
    scale += [[g + (1 - g) * f, c] for f, c in _inferno()]
    start = int(np.searchsorted(frames, result.frame_index(None)))  # the print's end
    start = min(start, len(frames) - 1)

    fig = make_subplots(
        rows=1,
        cols=2,
        column_widths=[0.58, 0.42],
        specs=[[{"type": "scene"}, {"type": "xy"}]],
        horizontal_spacing=0.12,
    )

    def colours(k: int) -> np.ndarray:
        return np.where(np.isfinite(temps[k]), temps[k], below).round(2)

    hover = "x %{x:.2f} y %{y:.2f} z %{z:.2f} mm<br>%{marker.color:.1f}<extra></extra>"
    marker = {"size": 3, "cmin": below, "cmax": hi, "colorscale": scale}
    bar = {"title": {"text": "T (K)<br>grey: not<br>yet printed"}, "x": 0.52, "len": 0.8}
    fig.add_trace(
        go.Scatter3d(
            x=xyz[:, 0],
            y=xyz[:, 1],
            z=xyz[:, 2],
            mode="markers",
            name="temperature",
            marker={**marker, "color": colours(start), "colorbar": bar},
            showlegend=False,
            hovertemplate=hover,
        ),
        row=1,
        col=1,
    )
    statics = _static_traces(go, result, shown, budget)
    for trace in statics:
        fig.add_trace(trace, row=1, col=1)
    picked = _picked(result)
    _histories(go, fig, result, picked)
    cursor = len(fig.data)
    t_end = float(result.times[frames[start]])
    fig.add_trace(
        go.Scatter(
            x=[t_end, t_end],
            y=[lo, hi],
            mode="lines",
            name="slider time",
            line={"color": "black", "dash": "dot"},
            showlegend=False,
        ),
        row=1,
        col=2,
    )
    fig.frames = [
        go.Frame(
            name=str(i),
            data=[
                go.Scatter3d(marker={"color": colours(i)}),
                go.Scatter(x=[result.times[k]] * 2, y=[lo, hi]),
            ],
            traces=[0, cursor],
        )
        for i, k in enumerate(frames)
    ]
    counts = {
        "elements": n,
        "elements_shown": len(shown),
        "every": step,
        "frames": len(result.times),
        "frames_shown": len(frames),
        "contacts": m,
        "picked": picked,
    }
    _layout(fig, result, frames, statics, counts, start)
    html = fig.to_html(include_plotlyjs=True, full_html=True, auto_play=False, div_id="gcode-dem")
    with atomic_path(output) as tmp:
        try:
            tmp.write_text(html, encoding="utf-8")
        except OSError as exc:
            raise OutputError(f"{output}: cannot write ({exc.strerror or exc})") from None
    return counts


def _inferno() -> list[tuple[float, str]]:
    import plotly.colors

    return [(float(f), c) for f, c in plotly.colors.get_colorscale("Inferno")]


def _static_traces(go, result: Result, shown: np.ndarray, budget: Budget) -> list:  # noqa: ANN001
    """Hidden traces the buttons switch to: per-element and per-contact results."""
    traces = []
    xyz = result.centres[shown] * MM
    for name in ("time_above_tg", "reheat_peak_temperature"):
        q = QUANTITIES[name]
        if q.variable not in result.ds.variables:
            continue
        values = result.element_values(q)[shown]
        traces.append(_scatter(go, xyz, values, q, visible=False))
    if result.n_contacts and np.isfinite(result.values("contact_healing")).any():
        pairs = result.contact_pairs()
        every = _every(len(pairs), budget.max_points)
        pairs = pairs[::every]
        mid = (result.centres[pairs[:, 0]] + result.centres[pairs[:, 1]]) / 2 * MM
        for name in ("healing", "bond_time"):
            q = QUANTITIES[name]
            values = result.contact_values(q)[::every]
            traces.append(_scatter(go, mid, values, q, visible=False, contacts=True))
    return traces


def _scatter(go, xyz: np.ndarray, values: np.ndarray, q, *, visible: bool, contacts: bool = False):  # noqa: ANN001, ANN202
    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
    what = "contact" if contacts else "element"
    return go.Scatter3d(
        x=xyz[:, 0],
        y=xyz[:, 1],
        z=xyz[:, 2],
        mode="markers",
        name=f"{q.label} ({what})",
        visible=visible,
        showlegend=False,
        marker={
            "size": 2 if contacts else 3,
            "color": np.where(np.isfinite(values), values, lo),
            "cmin": lo,
            "cmax": hi,
            "colorscale": "Viridis",
            "colorbar": {"title": {"text": f"{q.label}<br>({q.units})"}, "x": 0.52, "len": 0.8},
        },
        hovertemplate=f"%{{marker.color:.3g}} {q.units}<extra>{q.label}</extra>",
    )


def _histories(go, fig, result: Result, picked: dict[str, int]) -> None:  # noqa: ANN001
    """The picked elements' temperature histories, and markers where they sit."""
    import plotly.colors

    palette = plotly.colors.qualitative.D3
    columns = np.asarray(result.ds["temperature"][:, list(picked.values())].values)
    for j, (label, idx) in enumerate(picked.items()):
        colour = palette[j % len(palette)]
        name = f"{label}: element {idx}"
        fig.add_trace(
            go.Scatter(
                x=result.times,
                y=columns[:, j],
                mode="lines",
                name=name,
                line={"color": colour, "width": 1.5},
                legendgroup=name,
            ),
            row=1,
            col=2,
        )
        p = result.centres[idx] * MM
        fig.add_trace(
            go.Scatter3d(
                x=[p[0]],
                y=[p[1]],
                z=[p[2]],
                mode="markers",
                name=name,
                showlegend=False,
                legendgroup=name,
                marker={"size": 7, "color": colour, "symbol": "diamond"},
            ),
            row=1,
            col=1,
        )


def _layout(
    fig, result: Result, frames: np.ndarray, statics: list, counts: dict, start: int
) -> None:  # noqa: ANN001
    n_traces = len(fig.data)
    first_static = 1
    static_names = [t.name for t in statics]

    def visible(which: int | None) -> list[bool]:
        v = [True] * n_traces
        v[0] = which is None
        for s in range(len(statics)):
            v[first_static + s] = which == s
        return v

    buttons = [
        {"label": "temperature (slider)", "method": "restyle", "args": ["visible", visible(None)]}
    ]
    for s, name in enumerate(static_names):
        buttons.append({"label": name, "method": "restyle", "args": ["visible", visible(s)]})
    steps = [
        {
            "label": f"{result.times[k]:.1f}",
            "method": "animate",
            "args": [
                [str(i)],
                {
                    "mode": "immediate",
                    "frame": {"duration": 0, "redraw": True},
                    "transition": {"duration": 0},
                },
            ],
        }
        for i, k in enumerate(frames)
    ]
    shown = (
        f"{counts['elements_shown']:,} of {counts['elements']:,} elements"
        + (f" (every {counts['every']}th)" if counts["every"] > 1 else "")
        + f", {counts['frames_shown']:,} of {counts['frames']:,} frames"
    )
    partial = "" if result.complete else " — partial result (the run has not ended)"
    fig.update_layout(
        title={
            "text": f"gcode-dem: {Path(str(result.ds.attrs.get('source', result.path))).name}"
            f" <span style='font-size:13px'>({shown}){partial}</span>",
            "y": 0.985,
        },
        height=760,
        margin={"l": 10, "r": 10, "t": 90, "b": 100},
        scene={
            "aspectmode": "data",
            "xaxis_title": "x (mm)",
            "yaxis_title": "y (mm)",
            "zaxis_title": "z (mm)",
        },
        xaxis={"title": "time (s)"},
        yaxis={"title": "temperature (K)"},
        legend={
            "x": 1.0,
            "y": 1.0,
            "xanchor": "right",
            "bgcolor": "rgba(255,255,255,0.75)",
            "font": {"size": 10},
        },
        updatemenus=[
            {
                "type": "buttons",
                "direction": "right",
                "x": 0.0,
                "y": 1.06,
                "xanchor": "left",
                "buttons": buttons,
                "showactive": True,
            },
            {
                "type": "buttons",
                "direction": "left",
                "x": 0.0,
                "y": -0.02,
                "xanchor": "left",
                "yanchor": "top",
                "buttons": [
                    {
                        "label": "play",
                        "method": "animate",
                        "args": [
                            None,
                            {
                                "frame": {"duration": 80, "redraw": True},
                                "fromcurrent": True,
                                "transition": {"duration": 0},
                            },
                        ],
                    },
                    {
                        "label": "pause",
                        "method": "animate",
                        "args": [
                            [None],
                            {"mode": "immediate", "frame": {"duration": 0, "redraw": False}},
                        ],
                    },
                ],
            },
        ],
        sliders=[
            {
                "active": start,
                "steps": steps,
                "x": 0.1,
                "len": 0.45,
                "y": -0.02,
                "currentvalue": {"prefix": "t = ", "suffix": " s", "font": {"color": "#444"}},
                "font": {"color": "rgba(0,0,0,0)"},  # (a label per frame is too many)
                "ticklen": 3,
            }
        ],
    )


def view(result: str | Path | Result, output: str | Path, budget: Budget | None = None) -> dict:
    """Write the page of the saved result ``result`` (a path or an open :class:`Result`)
    to ``output`` (.html); returns what the page shows (counts, decimation, picked
    elements)."""
    output = Path(output)
    if output.suffix.lower() not in (".html", ".htm"):
        raise GcodeDemError(f"{output}: the page is an .html file")
    if isinstance(result, Result):
        return write_page(result, output, budget)
    with Result(result) as r:
        return write_page(r, output, budget)
