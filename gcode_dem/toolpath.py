"""The toolpath: what the nozzle does, in time order, as one continuous polyline.

Both sources of parts produce a :class:`Toolpath`: the G-code reader and the paper's
rectangular zig-zag generator (:func:`rectangle`, :func:`paper_dataset`). Elements are
always placed from a toolpath (:mod:`gcode_dem.elements`), never by a generator directly.

Vertices are nozzle positions, so Z is the *top* of the bead being laid; element centres
sit half a layer height below.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from .errors import GcodeDemError, ParameterError
from .parameters import Parameters

#: Table 2 of the paper: (layers, rows, columns) of the three test parts.
PAPER_DATASETS: dict[int, tuple[int, int, int]] = {1: (6, 25, 10), 2: (6, 16, 16), 3: (10, 10, 25)}


@dataclass(frozen=True, eq=False)
class Toolpath:
    """Nozzle moves in time order.

    Attributes
    ----------
    vertices : ndarray, shape (n_moves + 1, 3)
        Nozzle positions, m. Move ``k`` goes from ``vertices[k]`` to ``vertices[k + 1]``.
    time : ndarray, shape (n_moves + 1,)
        Time at which the nozzle is at each vertex, s (non-decreasing).
    feed_rate : ndarray, shape (n_moves,)
        Commanded speed of each move, m/s.
    volume : ndarray, shape (n_moves,)
        Plastic laid by each move, m^3; 0 for travels, retractions and the like.
    layer : ndarray of int, shape (n_moves,)
        1-based layer of each extruding move (1 lies on the plate); 0 for the others.
    layer_height : ndarray, shape (n_layers,)
        Height of each layer, m (``layer_height[l - 1]`` for layer ``l``).
    deposition_temperature : ndarray, shape (n_moves,)
        Temperature of the plastic each move lays, K; NaN where the source does not say
        (the parameter then applies).
    feature : ndarray of int, shape (n_moves,)
        Index into ``feature_names`` of each move's slicer feature tag, -1 when untagged.
    feature_names : tuple of str
    source : str
        Where the toolpath came from (file name or generator call).
    warnings : tuple of str
        What the reader skipped or repaired.
    """

    vertices: np.ndarray
    time: np.ndarray
    feed_rate: np.ndarray
    volume: np.ndarray
    layer: np.ndarray
    layer_height: np.ndarray
    deposition_temperature: np.ndarray | None = None
    feature: np.ndarray | None = None
    feature_names: tuple[str, ...] = ()
    source: str = ""
    warnings: tuple[str, ...] = ()
    metadata: dict = field(default_factory=dict)
    fan: np.ndarray | None = None
    """Part-cooling fan in force during each move, 0..1 (M106/M107)."""
    dwell: np.ndarray | None = None
    """Pause (G4) included in each move's duration, s, taken before its motion; not a
    motion, so a speed factor leaves it alone."""
    line: np.ndarray | None = None
    """0-based line of the source file each move comes from, -1 where none does (moves the
    reader adds to join jumps, generated toolpaths)."""

    def __post_init__(self) -> None:
        n = len(self.vertices) - 1
        if n < 0 or self.vertices.shape[1:] != (3,):
            raise ValueError("vertices must have shape (n_moves + 1, 3)")
        for name in ("feed_rate", "volume", "layer"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} must have one entry per move")
        if len(self.time) != n + 1:
            raise ValueError("time must have one entry per vertex")
        if self.deposition_temperature is None:
            object.__setattr__(self, "deposition_temperature", np.full(n, np.nan))
        if self.feature is None:
            object.__setattr__(self, "feature", np.full(n, -1, dtype=np.int16))
        if self.fan is None:
            object.__setattr__(self, "fan", np.zeros(n))
        if self.dwell is None:
            object.__setattr__(self, "dwell", np.zeros(n))
        if self.line is None:
            object.__setattr__(self, "line", np.full(n, -1, dtype=np.int64))

    def at_speed(self, factor: float) -> Toolpath:
        """The same toolpath run ``factor`` times as fast: every feed rate scaled, every
        motion's duration divided by ``factor`` (dwells kept), as if the printer's speed
        override were set to ``factor`` x 100 %."""
        if not (factor > 0 and np.isfinite(factor)):
            raise ParameterError("speed_factor", f"must be a positive number, got {factor!r}")
        if factor == 1.0:
            return self
        duration = np.diff(self.time)
        motion = np.maximum(duration - self.dwell, 0.0)
        step = motion / factor + self.dwell
        time = np.concatenate([[self.time[0]], self.time[0] + np.cumsum(step)])
        return dataclasses.replace(self, time=time, feed_rate=self.feed_rate * factor)

    @property
    def n_moves(self) -> int:
        return len(self.vertices) - 1

    @property
    def extruding(self) -> np.ndarray:
        """Moves that lay plastic along a path, shape (n_moves,) bool."""
        return (self.volume > 0) & (self.move_length > 0)

    @property
    def move_length(self) -> np.ndarray:
        """Length of each move, m, shape (n_moves,)."""
        return np.linalg.norm(np.diff(self.vertices, axis=0), axis=1)

    @property
    def road(self) -> np.ndarray:
        """Index of the continuous extrusion each move belongs to, -1 for the others.

        A road is a maximal run of consecutive extruding moves on one layer.
        """
        ext = self.extruding
        starts = ext.copy()
        starts[1:] &= ~ext[:-1] | (self.layer[1:] != self.layer[:-1])
        road = np.cumsum(starts) - 1
        return np.where(ext, road, -1)

    @property
    def n_layers(self) -> int:
        return len(self.layer_height)

    @property
    def print_time(self) -> float:
        """Duration of the whole program, s."""
        return float(self.time[-1] - self.time[0])


def _serpentine(
    n_lines: int, line_length: int, start_line: int, start_pos: int
) -> list[tuple[int, int]]:
    """(line, position) of each element of one zig-zag layer, in deposition order."""
    line_step = 1 if start_line == 0 else -1
    forward = start_pos == 0
    cells = []
    for k in range(n_lines):
        line = start_line + line_step * k
        positions = range(line_length) if forward else range(line_length - 1, -1, -1)
        cells.extend((line, p) for p in positions)
        forward = not forward
    return cells


def rectangle(layers: int, rows: int, columns: int, params: Parameters | None = None) -> Toolpath:
    """Toolpath of the paper's solid rectangular part (Fig. 2).

    One continuous zig-zag filament per layer. Odd layers run along the rows direction
    (+/-y; each line is ``rows`` elements long, ``columns`` lines); even layers run
    orthogonally (+/-x; lines ``columns`` long). Each layer starts directly above the
    element where the previous layer ended and zig-zags away from it; the nozzle moves
    up to it at the extrusion speed without extruding. Element ``(column c, row r,
    layer l)`` is centred at ``((c + 1/2) h, (r + 1/2) h, (l - 1/2) h)``.

    Each road starts half a spacing before its first element centre and ends half a
    spacing after its last, so that placing elements every layer height along it lands
    them exactly on the grid.

    Parameters
    ----------
    layers, rows, columns : int
        Size of the block in elements (Table 2 names them so).
    params : Parameters, optional
        ``layer_height`` and ``extruder_speed`` are used.
    """
    params = params or Parameters()
    for name, value in (("layers", layers), ("rows", rows), ("columns", columns)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ParameterError(name, f"must be a positive whole number, got {value!r}")
    h = params.layer_height
    speed = params.extruder_speed
    # bead cross-section chosen so that each element's extruded volume equals its sphere
    bead_area = (4.0 / 3.0 * math.pi * (h / 2) ** 3) / h

    vertices: list[np.ndarray] = []
    extrude: list[bool] = []
    layer_of: list[int] = []
    end_cell: tuple[int, int] | None = None  # (column, row) where the last layer ended
    for layer in range(1, layers + 1):
        odd = layer % 2 == 1
        # lines of an odd layer are columns (run along y); of an even layer rows (along x)
        n_lines, line_len = (columns, rows) if odd else (rows, columns)
        if end_cell is None:
            start_line, start_pos = 0, 0
        else:
            c, r = end_cell
            start_line, start_pos = (c, r) if odd else (r, c)
            start_line = 0 if start_line == 0 else n_lines - 1
            start_pos = 0 if start_pos == 0 else line_len - 1
        cells = _serpentine(n_lines, line_len, start_line, start_pos)
        to_cr = (lambda lp: (lp[0], lp[1])) if odd else (lambda lp: (lp[1], lp[0]))
        centres = np.array(
            [((c + 0.5) * h, (r + 0.5) * h, layer * h) for c, r in map(to_cr, cells)]
        )
        pts = _road_polyline(centres, h)
        if vertices:
            extrude.append(False)  # layer change: travel up to the next start
            layer_of.append(0)
        vertices.extend(pts)
        extrude.extend([True] * (len(pts) - 1))
        layer_of.extend([layer] * (len(pts) - 1))
        end_cell = to_cr(cells[-1])

    verts = np.array(vertices)
    lengths = np.linalg.norm(np.diff(verts, axis=0), axis=1)
    time = np.concatenate([[0.0], np.cumsum(lengths / speed)])
    extrude_arr = np.array(extrude)
    return Toolpath(
        vertices=verts,
        time=time,
        feed_rate=np.full(len(lengths), speed),
        volume=np.where(extrude_arr, lengths * bead_area, 0.0),
        layer=np.array(layer_of, dtype=np.int32),
        layer_height=np.full(layers, h),
        source=f"rectangle(layers={layers}, rows={rows}, columns={columns})",
        metadata={"layers": layers, "rows": rows, "columns": columns},
    )


def _road_polyline(centres: np.ndarray, spacing: float) -> list[np.ndarray]:
    """Vertices of a road through ``centres`` extended by half a spacing at both ends.

    Only corners are kept as vertices; collinear centres are passed straight through.
    """
    if len(centres) == 1:
        # a lone element: a road of one spacing along +x
        half = np.array([spacing / 2, 0.0, 0.0])
        return [centres[0] - half, centres[0] + half]
    d_first = centres[1] - centres[0]
    d_last = centres[-1] - centres[-2]
    steps = np.diff(centres, axis=0)
    corner = ~np.isclose(steps[:-1], steps[1:]).all(axis=1)  # (np.allclose's test, per centre)
    return [centres[0] - 0.5 * d_first, *centres[1:-1][corner], centres[-1] + 0.5 * d_last]


def paper_dataset(number: int, params: Parameters | None = None) -> Toolpath:
    """Toolpath of one of the paper's three test parts (Table 2)."""
    if number not in PAPER_DATASETS:
        raise ParameterError("dataset", f"must be 1, 2 or 3 (Table 2), got {number!r}")
    layers, rows, columns = PAPER_DATASETS[number]
    tp = rectangle(layers, rows, columns, params)
    return dataclasses.replace(tp, source=f"paper dataset {number}: {tp.source}")


def write_gcode(
    toolpath: Toolpath,
    destination: str | Path | TextIO,
    params: Parameters | None = None,
) -> None:
    """Write a toolpath as Marlin-flavoured G-code (mm, absolute coordinates and E).

    E is filament length: extruded volume over the cross-section of a filament of
    ``params.filament_diameter``. Temperatures are set from the toolpath (or the
    parameters) with M104/M109 and M140/M190.
    """
    params = params or Parameters()
    if isinstance(destination, str | Path):
        from .atomic import atomic_path

        with atomic_path(Path(destination)) as tmp, open(tmp, "w", encoding="ascii") as fh:
            _write_gcode(toolpath, fh, params)
        return
    _write_gcode(toolpath, destination, params)


def _write_gcode(toolpath: Toolpath, fh: TextIO, params: Parameters) -> None:
    mm = 1e3
    diameter = params.filament_diameter or params.default_filament_diameter
    filament_area = math.pi * (diameter * mm / 2) ** 2
    dep = toolpath.deposition_temperature
    nozzle = float(np.nanmax(dep)) if np.isfinite(dep).any() else params.deposition_temperature
    fh.write(f"; generated by gcode-dem from {toolpath.source}\n")
    fh.write(f"; filament_diameter = {diameter * mm:.4f}\n")
    fh.write("G21 ; millimetres\nG90 ; absolute coordinates\nM82 ; absolute E\n")
    fh.write(f"M140 S{params.plate_temperature - 273.15:.2f}\n")
    fh.write(f"M104 S{nozzle - 273.15:.2f}\n")
    fh.write(f"M190 S{params.plate_temperature - 273.15:.2f}\n")
    fh.write(f"M109 S{nozzle - 273.15:.2f}\n")
    fh.write("G92 E0\n")
    v = toolpath.vertices * mm
    fh.write(
        f"G0 X{v[0, 0]:.6f} Y{v[0, 1]:.6f} Z{v[0, 2]:.6f} F{toolpath.feed_rate[0] * 60e3:.4f}\n"
    )
    e = 0.0
    layer = 0
    for k in range(toolpath.n_moves):
        if toolpath.layer[k] and toolpath.layer[k] != layer:
            layer = int(toolpath.layer[k])
            fh.write(f";LAYER:{layer - 1}\n")
        x, y, z = v[k + 1]
        feed = toolpath.feed_rate[k] * 60e3
        if toolpath.volume[k] > 0:
            e += toolpath.volume[k] * mm**3 / filament_area
            fh.write(f"G1 X{x:.6f} Y{y:.6f} Z{z:.6f} E{e:.8f} F{feed:.4f}\n")
        else:
            fh.write(f"G0 X{x:.6f} Y{y:.6f} Z{z:.6f} F{feed:.4f}\n")
    fh.write("M104 S0\nM140 S0\n")


def check_toolpath(toolpath: Toolpath) -> None:
    """Raise :class:`GcodeDemError` if a toolpath has nothing to simulate."""
    if not toolpath.extruding.any():
        raise GcodeDemError(f"{toolpath.source or 'toolpath'}: no extrusion to simulate")
    if np.any(np.diff(toolpath.time) < 0):
        raise GcodeDemError(f"{toolpath.source or 'toolpath'}: time runs backwards")
