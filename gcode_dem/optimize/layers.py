"""Per layer, what a simulated print did: layer times, interlayer healing, how hot each
layer was when the next one covered it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..toolpath import Toolpath


@dataclass(frozen=True)
class Spans:
    """Each layer's moves: from its first extruding move to the next layer's (the last
    layer: to its last extruding move), as indices into the toolpath's moves."""

    first: np.ndarray  # (n_layers,) first extruding move of each layer
    last: np.ndarray  # (n_layers,) last extruding move of each layer
    stop: np.ndarray  # (n_layers,) end (exclusive) of each layer's span

    @property
    def n_layers(self) -> int:
        return len(self.first)


def spans_of(toolpath: Toolpath) -> Spans:
    ext = np.flatnonzero(toolpath.extruding)
    layer = toolpath.layer[ext]
    n = int(layer.max())
    first = np.full(n, -1, np.int64)
    last = np.full(n, -1, np.int64)
    first[layer[::-1] - 1] = ext[::-1]  # (the earliest wins)
    last[layer - 1] = ext  # (the latest wins)
    stop = np.append(first[1:], last[-1] + 1)
    missing = first < 0
    if missing.any():  # (a layer number without extrusion: an empty span)
        first[missing] = last[missing] = np.maximum.accumulate(np.where(missing, 0, last))[missing]
    return Spans(first, last, np.maximum(stop, first))


def layer_start_times(toolpath: Toolpath, spans: Spans) -> np.ndarray:
    """When the nozzle starts each layer's first extrusion, s (after a dwell before it)."""
    return toolpath.time[spans.first] + toolpath.dwell[spans.first]


def layer_times(toolpath: Toolpath, spans: Spans) -> np.ndarray:
    """Each layer's time, s: from its first extrusion to the next layer's (the last
    layer: to the end of its last extrusion)."""
    start = layer_start_times(toolpath, spans)
    return np.append(np.diff(start), toolpath.time[spans.last[-1] + 1] - start[-1])


@dataclass(frozen=True)
class LayerMetrics:
    """Shape (n_layers,) each, layer ``l`` at index ``l - 1``."""

    layer_time: np.ndarray  # s, from its first extrusion to the next layer's
    healing_p5: np.ndarray  # 1, of its interlayer contacts to the layer below (NaN: none)
    healing_min: np.ndarray
    cover_temperature: np.ndarray  # K, the percentile asked for (NaN: never covered)
    cover_max: np.ndarray  # K
    fan: np.ndarray  # 0..1, mean over its span's time
    nozzle: np.ndarray  # K, mean deposition temperature of its elements
    elements: np.ndarray
    print_time: float  # s, first to last deposition

    @property
    def n_layers(self) -> int:
        return len(self.layer_time)


def layer_metrics(
    toolpath: Toolpath,
    element_layer: np.ndarray,
    deposition_temperature: np.ndarray,
    contacts: dict[str, np.ndarray],
    percentile: float,
) -> LayerMetrics:
    """The metrics of a simulated print; ``contacts``: ``first``, ``second``,
    ``interlayer`` (bool), ``healing``, ``cover_temperature``, one entry per contact."""
    spans = spans_of(toolpath)
    n = spans.n_layers
    start = layer_start_times(toolpath, spans)
    layer_time = layer_times(toolpath, spans)
    inter = contacts["interlayer"]
    first, second = contacts["first"][inter], contacts["second"][inter]
    healing, cover = contacts["healing"][inter], contacts["cover_temperature"][inter]
    upper = element_layer[second]
    p5, low = _by_layer(upper, healing, n, 5.0), _by_layer(upper, healing, n, 0.0)
    # each element's cover: its first interlayer contact with the layer above
    above = upper == element_layer[first] + 1
    f, c, t = first[above], cover[above], second[above]
    order = np.lexsort((t, f))
    f, c = f[order], c[order]
    head = np.concatenate([[True], f[1:] != f[:-1]]) if len(f) else np.zeros(0, bool)
    covered_layer, covered_at = element_layer[f[head]], c[head]
    cover_p = _by_layer(covered_layer, covered_at, n, percentile)
    cover_max = _by_layer(covered_layer, covered_at, n, 100.0)
    return LayerMetrics(
        layer_time=layer_time,
        healing_p5=p5,
        healing_min=low,
        cover_temperature=cover_p,
        cover_max=cover_max,
        fan=_span_fan(toolpath, spans),
        nozzle=_mean_by_layer(element_layer, deposition_temperature, n),
        elements=np.bincount(element_layer - 1, minlength=n)[:n],
        print_time=float(start[-1] + layer_time[-1] - start[0]),
    )


def _by_layer(layer: np.ndarray, values: np.ndarray, n: int, q: float) -> np.ndarray:
    """Percentile ``q`` of ``values`` per layer (1..n); NaN where a layer has none."""
    out = np.full(n, np.nan)
    ok = np.isfinite(values)
    layer, values = layer[ok], values[ok]
    order = np.lexsort((values, layer))
    layer, values = layer[order], values[order]
    bounds = np.searchsorted(layer, np.arange(1, n + 2))
    for k in np.flatnonzero(np.diff(bounds)):
        out[k] = np.percentile(values[bounds[k] : bounds[k + 1]], q)
    return out


def _mean_by_layer(layer: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    count = np.bincount(layer - 1, minlength=n)[:n]
    total = np.bincount(layer - 1, weights=values, minlength=n)[:n]
    with np.errstate(invalid="ignore", divide="ignore"):
        return total / count


def _span_fan(toolpath: Toolpath, spans: Spans) -> np.ndarray:
    duration = np.diff(toolpath.time)
    cum = np.concatenate([[0.0], np.cumsum(duration * toolpath.fan)])
    cum_t = np.concatenate([[0.0], np.cumsum(duration)])
    span_t = cum_t[spans.stop] - cum_t[spans.first]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (cum[spans.stop] - cum[spans.first]) / span_t
    return np.where(span_t > 0, mean, toolpath.fan[spans.first])
