"""G-code reader: a slicer's file becomes a :class:`~gcode_dem.toolpath.Toolpath`.

Written against the Marlin, RepRapFirmware and Klipper documentation (pygcode was
evaluated and rejected: it raises on ``G1 ... E`` moves, rejects standard PrusaSlicer and
Klipper lines, executes ``G92 X0`` as a move, ignores G20 and parses 15k lines/s).

How it works, a module per stage: the file is loaded and checked (:mod:`.source`) and
tokenised at once with numpy (:mod:`.tokens`: comments, ``N`` line numbers and ``*``
checksums removed, words split into a letter and a number); every line's command becomes
one integer code (:mod:`.codes`); the modal state (G90/G91, M82/M83, G92 offsets,
G20/G21, feed rate) changes only on a few lines, so the moves between two such lines are
computed together, vectorised (:mod:`.modal`, a table of command handlers). Arcs (G2/G3,
I/J or R form) are split into chords no farther than ``arc_tolerance`` from the true arc
(:mod:`.arcs`); moves are timed (:mod:`.timing`) and sorted into layers (:mod:`.layers`);
:mod:`.reader` runs the stages.

Recognised: G0 G1 G2 G3 G4 G10 G11 G20 G21 G28 G90 G91 G92 M82 M83 M104 M109 M140 M190
M106 M107 M201 M203 M204 M205 and T; every other command (Klipper macros included) is
counted and skipped. Only moves that add material (net positive E with XY or Z motion) are
extrusion; retractions, wipes (E < 0 while moving), travels and E-only moves are not.
"""

from __future__ import annotations

from .reader import ReadReport, read_gcode, read_gcode_report
from .source import GcodeError

__all__ = ["GcodeError", "ReadReport", "read_gcode", "read_gcode_report"]
