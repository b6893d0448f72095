"""Elements: spheres placed along the toolpath's roads at layer-height spacing.

Each road (continuous extrusion on one layer) of length ``L`` and layer height ``h``
gets ``M = max(1, round(L / h))`` elements, evenly spaced at ``L / M`` (which is ``h``
whenever the road is a whole number of layer heights, as for the paper's parts) and
centred in their share of the road: element ``m`` sits at arc length ``(m + 1/2) L / M``.
Arc length is measured along the whole road, so the remainder of one move carries over
into the next and spacing stays uniform across move boundaries. Each element represents
the plastic extruded over its share of the road and is deposited when the nozzle passes
its centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .toolpath import Toolpath

# Relative arc-length slack for deciding that an element sits on a vertex; it then takes
# the direction of the move arriving there.
_VERTEX_SNAP = 1e-9


@dataclass(frozen=True, eq=False)
class Elements:
    """Elements in deposition order.

    Attributes
    ----------
    position : ndarray, shape (n, 3)
        Centres, m (half a layer height below the nozzle).
    deposition_time : ndarray, shape (n,)
        Toolpath time at which each element is laid, s (non-decreasing).
    layer : ndarray of int, shape (n,)
        1-based layer.
    road : ndarray of int, shape (n,)
        Index of the road (continuous extrusion) each element belongs to.
    tangent : ndarray, shape (n, 3)
        Unit direction of the road at the element.
    height : ndarray, shape (n,)
        Layer height of the element's layer, m (the sphere's diameter).
    spacing : ndarray, shape (n,)
        Distance to the next element along the road, m.
    volume : ndarray, shape (n,)
        Extruded volume the element represents, m^3.
    deposition_temperature : ndarray, shape (n,)
        K; NaN where the toolpath does not say.
    feature : ndarray of int, shape (n,)
        Index into the toolpath's ``feature_names``, -1 when untagged.
    first_in_road, last_in_road : ndarray of bool, shape (n,)
    """

    position: np.ndarray
    deposition_time: np.ndarray
    layer: np.ndarray
    road: np.ndarray
    tangent: np.ndarray
    height: np.ndarray
    spacing: np.ndarray
    volume: np.ndarray
    deposition_temperature: np.ndarray
    feature: np.ndarray
    first_in_road: np.ndarray
    last_in_road: np.ndarray

    def __len__(self) -> int:
        return len(self.deposition_time)


def place_elements(toolpath: Toolpath) -> Elements:
    """Place elements along every road of ``toolpath``.

    Parameters
    ----------
    toolpath : Toolpath

    Returns
    -------
    Elements
        In deposition (toolpath) order.
    """
    ext = np.flatnonzero(toolpath.extruding)
    road_of_move = toolpath.road[ext]
    seg = np.diff(toolpath.vertices, axis=0)[ext]
    length = np.linalg.norm(seg, axis=1)
    n_roads = int(road_of_move[-1]) + 1 if len(ext) else 0
    road_length = np.bincount(road_of_move, weights=length, minlength=n_roads)
    first_move = np.searchsorted(road_of_move, np.arange(n_roads))
    road_height = toolpath.layer_height[toolpath.layer[ext[first_move]] - 1]
    n_per_road = np.maximum(1, np.floor(road_length / road_height + 0.5)).astype(np.int64)
    road_spacing = road_length / n_per_road

    # arc length along the concatenation of all roads
    cum_end = np.cumsum(length)
    cum_start = cum_end - length
    road_offset = cum_start[first_move]

    road = np.repeat(np.arange(n_roads), n_per_road)
    first_elem = np.concatenate([[0], np.cumsum(n_per_road)[:-1]])
    index_in_road = np.arange(len(road)) - np.repeat(first_elem, n_per_road)
    arc = road_offset[road] + (index_in_road + 0.5) * road_spacing[road]

    # the move holding each element; on a vertex, the move arriving there
    snap = _VERTEX_SNAP * road_spacing[road]
    k = np.searchsorted(cum_end, arc - snap, side="left")
    k = np.clip(k, first_move[road], np.append(first_move[1:], len(ext))[road] - 1)
    frac = np.clip((arc - cum_start[k]) / length[k], 0.0, 1.0)
    move = ext[k]
    start = toolpath.vertices[move]
    position = start + frac[:, None] * seg[k]
    # (a dwell before the move passes before the nozzle moves)
    t0 = toolpath.time[move] + toolpath.dwell[move]
    deposition_time = t0 + frac * (toolpath.time[move + 1] - t0)
    tangent = seg[k] / length[k][:, None]

    # volume: cumulative extruded volume at each element's share boundaries
    vol = toolpath.volume[ext]
    cum_vol_end = np.cumsum(vol)
    bounds = road_offset[road] + index_in_road * road_spacing[road]
    lower = np.interp(
        bounds, np.concatenate([[0.0], cum_end]), np.concatenate([[0.0], cum_vol_end])
    )
    upper_arc = bounds + road_spacing[road]
    upper = np.interp(
        upper_arc, np.concatenate([[0.0], cum_end]), np.concatenate([[0.0], cum_vol_end])
    )
    volume = upper - lower

    height = road_height[road]
    position[:, 2] -= height / 2
    layer = toolpath.layer[move].astype(np.int32)
    first_in_road = index_in_road == 0
    last_in_road = index_in_road == n_per_road[road] - 1
    return Elements(
        position=position,
        deposition_time=deposition_time,
        layer=layer,
        road=road.astype(np.int64),
        tangent=tangent,
        height=height,
        spacing=road_spacing[road],
        volume=volume,
        deposition_temperature=toolpath.deposition_temperature[move],
        feature=toolpath.feature[move],
        first_in_road=first_in_road,
        last_in_road=last_in_road,
    )


def bead_width(elements: Elements) -> np.ndarray:
    """Bead width of each element, m: extruded cross-section over layer height.

    At least the layer height (the paper's sphere, whose width is its height) and at most
    four layer heights (a blob of over-extrusion is not a wider road).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        width = elements.volume / (elements.spacing * elements.height)
    width = np.where(np.isfinite(width), width, elements.height)
    return np.clip(width, elements.height, 4 * elements.height)
