"""Layers from the Z of extrusion moves (spiral vases and sequential prints told apart)."""

from __future__ import annotations

import numpy as np

#: A Z level less than this fraction of a typical layer above another is not stacked on it.
THIN_LEVEL_FRACTION = 0.5


def layers_of(z_end, z_start, extruding, length, settings):
    """Layer index per move (0 for non-extruding) and layer heights (mm)."""
    z = z_end[extruding]
    dz = np.abs(z_end - z_start)[extruding]
    spiral_len = length[extruding][dz > 1e-6].sum()
    spiral = spiral_len > 0.2 * length[extruding].sum()
    if spiral:
        nominal = float(settings.get("layer_height", 0) or 0)
        if nominal <= 0:
            zs = np.unique(np.round(z, 4))
            steps = np.diff(zs)
            nominal = float(np.median(steps[steps > 1e-4])) if (steps > 1e-4).any() else 0.2
        level = np.maximum(1, np.ceil(np.round(z / nominal, 6))).astype(np.int64)
        uniq = np.unique(level)
        heights = np.full(len(uniq), nominal)
        idx = np.searchsorted(uniq, level)
    else:
        zr = np.round(z, 4)
        uniq, idx = np.unique(zr, return_inverse=True)
        heights = _level_heights(uniq)
    layer = np.zeros(len(z_end), np.int32)
    layer[extruding] = idx + 1
    ext_z = z_end[extruding]
    sequential = bool(np.any(np.diff(ext_z) < -1e-3)) and not spiral
    return layer, heights, spiral, sequential


def _level_heights(levels: np.ndarray) -> np.ndarray:
    """Height of each Z level (mm, sorted): down to the highest level below it that is at
    least half a typical layer lower, else to the plate.

    A level only a sliver above another (a purge line at Z 0.28 beside a first layer at
    0.30) is not stacked on it: both lie on the plate.
    """
    steps = np.diff(np.concatenate([[0.0], levels]))
    typical = float(np.median(steps))
    heights = np.empty(len(levels))
    below = 0  # levels [0, below) are at least half a layer lower than the current one
    for k, z in enumerate(levels):
        while below < k and z - levels[below] >= THIN_LEVEL_FRACTION * typical:
            below += 1
        heights[k] = z - (levels[below - 1] if below else 0.0)
    return heights
