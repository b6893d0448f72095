"""What no printer does is an error; what a printer can do but a slicer would not write is
a warning with its line. The bounds (docs/reliability.md):

* nozzle (M104/M109 S, degC): 0 to :data:`NOZZLE_MAX_C`; below 0 or above, an error. Set
  above ambient but below the glass transition: a warning (the beads cannot weld);
* plate (M140/M190 S, degC): 0 to :data:`PLATE_MAX_C`, else an error;
* feed rate (F on a move): above 0, else an error;
* layer height (of an extrusion's level above the one below, or the plate): at least
  :data:`MIN_LAYER_MM`, else an error (an extrusion at Z = 0 has no height);
* a layer more than :data:`LAYER_JUMP` typical layers above the level below it: a warning
  (its elements are that high);
* an extrusion whose cross-section (volume over length) is more than
  :data:`CROSS_SECTION_MAX` times the square of its layer's height (a bead 4 layers high
  and 5 wide; a typical one is 2-3 layers wide): a warning, counted, with the first line.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .codes import MOVE_CODES, Lines, codes_of
from .source import GcodeError

#: Hottest nozzle any FDM printer reaches, degC (PEEK and PEI hotends: 450-500 degC).
NOZZLE_MAX_C = 500.0
#: Hottest build plate any FDM printer reaches, degC (high-temperature beds: 150-200 degC).
PLATE_MAX_C = 200.0
#: Thinnest layer an FDM printer lays, mm (the thinnest in use are 0.04-0.05 mm).
MIN_LAYER_MM = 0.01
#: A layer this many typical layer heights above the level below it is suspicious.
LAYER_JUMP = 4.0
#: Extruded cross-section over the layer height squared above which a move is suspicious.
CROSS_SECTION_MAX = 20.0

NOZZLE_CODES, PLATE_CODES = codes_of("M104 M109"), codes_of("M140 M190")
ZERO_C = 273.15

Error = Callable[[str, int], GcodeError]  # (message, 0-based line) -> the error to raise


def check_settings(
    lines: Lines, error: Error, ambient: float, tg: float
) -> tuple[int, str, int] | None:
    """Temperatures and feed rates as written: raises on what cannot be; returns a nozzle
    set below Tg as (its first line, the warning with ``{line}`` for its number, how many
    such lines), or None."""
    code, S, F = lines.code, lines.words["S"], lines.words["F"]
    bounds = ((NOZZLE_CODES, "nozzle", NOZZLE_MAX_C), (PLATE_CODES, "plate", PLATE_MAX_C))
    first_bad: list[tuple[int, str]] = []
    for codes, what, high in bounds:
        rows = np.flatnonzero(np.isin(code, codes) & ~np.isnan(S))
        bad = rows[(S[rows] < 0) | (S[rows] > high)]
        if len(bad):
            value = float(S[bad[0]])
            message = (
                f"{what} temperature {value:g} degC: no printer reaches it (0 to {high:g} degC)"
            )
            first_bad.append((int(bad[0]), message))
    moving = np.isin(code, MOVE_CODES)
    bad = np.flatnonzero(moving & (F <= 0))
    if len(bad):
        first_bad.append((int(bad[0]), f"feed rate F{float(F[bad[0]]):g}: zero or negative"))
    if first_bad:
        line, message = min(first_bad)
        raise error(message, line)
    rows = np.flatnonzero(np.isin(code, NOZZLE_CODES) & ~np.isnan(S))
    kelvin = S[rows] + ZERO_C
    cold = rows[(kelvin > ambient) & (kelvin < tg)]
    if not len(cold):
        return None
    message = (
        f"line {{line}}: nozzle at {float(S[cold[0]]):g} degC, below the glass transition "
        f"({tg - ZERO_C:g} degC): beads deposited at it cannot weld"
    )
    return int(cold[0]), message, len(cold)


def check_layers(
    heights_mm: np.ndarray, levels_mm: np.ndarray, first_line: np.ndarray, error: Error
) -> list[str]:
    """Layers too thin to print (an error) or much higher than the typical one (warnings);
    ``first_line``: 0-based line of each layer's first extrusion."""
    thin = np.flatnonzero(heights_mm < MIN_LAYER_MM)
    if len(thin):
        k = thin[0]
        raise error(
            f"extrusion at Z = {levels_mm[k]:g} mm, {heights_mm[k]:g} mm above the level "
            f"below it or the plate: no layer is thinner than {MIN_LAYER_MM:g} mm",
            int(first_line[k]),
        )
    if len(heights_mm) < 2:
        return []
    typical = float(np.median(heights_mm))
    tall = np.flatnonzero(heights_mm > LAYER_JUMP * typical)
    return [
        f"line {first_line[k] + 1}: layer {k + 1} at Z = {levels_mm[k]:g} mm is "
        f"{heights_mm[k]:g} mm above the level below it (layers are typically {typical:g} mm): "
        "its elements are that high"
        for k in tall[:5]
    ] + ([f"... and {len(tall) - 5} more such layers"] if len(tall) > 5 else [])


def check_extrusion(
    volume_mm3: np.ndarray, length_mm: np.ndarray, height_mm: np.ndarray, line: np.ndarray
) -> list[str]:
    """Extruding moves (arrays of them only) whose cross-section is far beyond a bead's."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = volume_mm3 / length_mm / height_mm**2
    heavy = np.flatnonzero(ratio > CROSS_SECTION_MAX)
    if not len(heavy):
        return []
    k = heavy[0]
    return [
        f"line {line[k] + 1}: {len(heavy)} extrusion move(s) lay more than "
        f"{CROSS_SECTION_MAX:g} layer heights squared of cross-section (the first "
        f"{volume_mm3[k] / length_mm[k]:.3g} mm^2 over {length_mm[k]:.3g} mm in a "
        f"{height_mm[k]:g} mm layer): over-extrusion, or E in the wrong units?"
    ]
