"""A slow, independent G-code reader for the tests: one line at a time, plain Python.

It shares no code with ``gcode_dem.gcode``. Arc lengths are exact (r * sweep), not chords.
It returns the extrusion moves as (length_mm, z_end_mm) pairs and the extrusion extents.
"""

from __future__ import annotations

import math
import re


def strip(line: str) -> str:
    line = line.split(";", 1)[0].split("*", 1)[0]
    return re.sub(r"\([^)]*\)", " ", line).strip().upper()


def words(code: str) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for tok in code.split():
        if not tok[0].isalpha() or (len(tok) > 1 and tok[1].isalpha()):
            continue
        try:
            out[tok[0]] = float(tok[1:]) if len(tok) > 1 else None
        except ValueError:
            out[tok[0]] = None
    return out


def read(path: str) -> tuple[list[tuple[float, float]], list[list[float]]]:
    pos = [0.0, 0.0, 0.0]
    off = [0.0, 0.0, 0.0]
    e = 0.0
    abs_xyz = abs_e = True
    scale = 1.0
    moves: list[tuple[float, float]] = []
    pts: list[list[float]] = []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for raw in fh:
            code = strip(raw)
            if not code or code[0] not in "GMT" or (len(code) > 1 and code[1].isalpha()):
                continue
            head = code.split()[0]
            w = words(code[len(head) :])
            if head in ("G0", "G00", "G1", "G01", "G2", "G02", "G3", "G03"):
                new = list(pos)
                for i, ax in enumerate("XYZ"):
                    v = w.get(ax)
                    if v is not None:
                        new[i] = v * scale + off[i] if abs_xyz else pos[i] + v * scale
                de = 0.0
                if w.get("E") is not None:
                    if abs_e:
                        de = (w["E"] - e) * scale
                        e = w["E"]
                    else:
                        de = w["E"] * scale
                        e += w["E"]
                if head in ("G0", "G00", "G1", "G01"):
                    length = math.dist(pos, new)
                    samples = [pos, new]
                else:
                    length, samples = arc_length(pos, new, w, head in ("G2", "G02"), scale)
                if de > 0 and length > 0:
                    moves.append((length, new[2]))
                    pts.extend(list(p) for p in samples)
                pos = new
            elif head == "G90":
                abs_xyz = abs_e = True
            elif head == "G91":
                abs_xyz = abs_e = False
            elif head == "M82":
                abs_e = True
            elif head == "M83":
                abs_e = False
            elif head == "G20":
                scale = 25.4
            elif head == "G21":
                scale = 1.0
            elif head == "G92":
                axes = [a for a in "XYZE" if a in w]
                for i, ax in enumerate("XYZ"):
                    if ax in w or not axes:
                        off[i] = pos[i] - (w.get(ax) or 0.0) * scale
                if "E" in w or not axes:
                    e = w.get("E") or 0.0
            elif head == "G28":
                axes = [a for a in "XYZ" if a in w]
                for i, ax in enumerate("XYZ"):
                    if ax in w or not axes:
                        pos[i] = 0.0
                        off[i] = 0.0
    return moves, pts


def arc_length(p0, p1, w, clockwise: bool, scale: float):
    """Length of a G2/G3 arc and points along it (for its extents)."""
    i = (w.get("I") or 0.0) * scale
    j = (w.get("J") or 0.0) * scale
    if w.get("R") is not None and i == 0 and j == 0:
        r = abs(w["R"] * scale)
        chord = math.dist(p0[:2], p1[:2])
        sweep = 2 * math.asin(min(1.0, chord / (2 * r)))
        if w["R"] < 0:
            sweep = 2 * math.pi - sweep
        return math.hypot(r * sweep, p1[2] - p0[2]), [p0, p1]
    else:
        cx, cy = p0[0] + i, p0[1] + j
        r = math.hypot(p0[0] - cx, p0[1] - cy)
        a0 = math.atan2(p0[1] - cy, p0[0] - cx)
        a1 = math.atan2(p1[1] - cy, p1[0] - cx)
        sweep = (a0 - a1) if clockwise else (a1 - a0)
        sweep %= 2 * math.pi
        if sweep < 1e-12:
            sweep = 2 * math.pi
        sign = -1 if clockwise else 1
        samples = [
            (
                cx + r * math.cos(a0 + sign * sweep * k / 256),
                cy + r * math.sin(a0 + sign * sweep * k / 256),
                p1[2],
            )
            for k in range(257)
        ]
    return math.hypot(r * sweep, p1[2] - p0[2]), [p0, *samples, p1]


def expected_elements(path: str) -> tuple[float, int, list[list[float]]]:
    """Extrusion length over layer height, summed; the number of Z levels; the points."""
    moves, pts = read(path)
    levels = sorted({round(z, 4) for _, z in moves})
    steps = sorted(b - a for a, b in zip([0.0, *levels], levels, strict=False))
    typical = steps[len(steps) // 2]
    # a level rests on the highest level at least half a typical layer below it, or the plate
    height = {}
    for z in levels:
        lower = [y for y in levels if z - y >= 0.5 * typical]
        height[z] = z - (max(lower) if lower else 0.0)
    total = sum(length / height[round(z, 4)] for length, z in moves)
    return total, len(levels), pts
