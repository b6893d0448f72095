"""The modal state walk: the state lines (G90/G91, M82/M83, G92, G20/G21, temperatures,
fan, accelerations, ...) in file order, each handled by its entry in :data:`HANDLERS`;
the moves between two state lines share one state and are computed together, vectorised.

A new command is one more handler: a function ``(walk, words, present, line)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..parameters import Parameters
from .codes import AXES, STATE_COMMANDS, Lines, codes_of

#: The commands that change how coordinates are read (units, absolute or relative, offsets,
#: homing): the moves on either side of one are computed apart. (A ``G92`` of E alone,
#: which slicers write at every layer, is a reset inside the moves' E instead.)
POSITIONAL = ("G20", "G21", "G28", "G90", "G91", "G92", "M82", "M83")
POSITIONAL_CODES = codes_of(" ".join(POSITIONAL))
_G92 = int(codes_of("G92")[0])
_E = AXES.index("E")  # (E's column of the state lines' words)


@dataclass
class ModalState:
    """The machine's modal state between two state lines."""

    pos: np.ndarray  # machine position, mm
    offset: np.ndarray  # G92 offsets, mm (machine = logical * scale + offset)
    e_logical: float = 0.0
    abs_xyz: bool = True
    abs_e: bool = True
    scale: float = 1.0
    feed: float = float("nan")  # mm/s
    nozzle: float = float("nan")  # K
    plate: float = float("nan")  # K
    fan: float = 0.0  # 0..1


@dataclass
class Walk:
    """What the walk found: the moves, and the (line, value) events between them."""

    params: Parameters
    st: ModalState = field(default_factory=lambda: ModalState(np.zeros(3), np.zeros(3)))
    chunks: list[dict[str, np.ndarray]] = field(default_factory=list)
    fan_events: list[tuple[int, float]] = field(default_factory=list)
    nozzle_events: list[tuple[int, float]] = field(default_factory=list)
    dwell: list[tuple[int, float]] = field(default_factory=list)
    nozzle_temperatures: list[float] = field(default_factory=list)  # as written, C
    plate_temperatures: list[float] = field(default_factory=list)  # as written, C
    fan_commands: int = 0
    fan_max: float = 0.0
    accel: dict[str, float] = field(default_factory=dict)  # mm/s^2, "print" and "travel"
    jerk: float = 0.0  # mm/s
    plate_events: list[tuple[int, float]] = field(default_factory=list)
    first_extrusion_line: int | None = None
    #: (lines, I, J, R) of the arcs, a tuple of arrays per chunk that has any
    arc_words: list[tuple[np.ndarray, ...]] = field(default_factory=list)

    def __post_init__(self) -> None:
        a = self.params.acceleration * 1e3
        self.accel = {"print": a, "travel": a}
        self.jerk = self.params.junction_speed * 1e3

    def moves(
        self, idx: np.ndarray, lines: Lines, first_line: int = 0, resets: tuple | list = ()
    ) -> None:
        """The moves on lines ``idx`` of ``lines``, the piece of the file that starts at
        line ``first_line``; ``resets``, ``(k, e)`` of E-only ``G92`` lines before the
        ``k``-th of them (:func:`_moves`)."""
        chunk = _moves(idx, self.st, lines, resets)
        chunk["line"] = idx + first_line
        self.chunks.append(chunk)
        if chunk["arc"].any():
            rows = idx[chunk["arc"]]
            words = (lines.words[ch][rows] for ch in "IJR")
            self.arc_words.append((rows + first_line, *words))
        if self.first_extrusion_line is None:
            # (as the reader's extrusion: material and motion; a full circle ends where it began)
            moved = np.any(chunk["end"] != chunk["start"], axis=1) | chunk["arc"]
            ext = (chunk["de"] > 0) & moved
            if ext.any():
                self.first_extrusion_line = int(chunk["line"][np.argmax(ext)])

    @property
    def plate_print(self) -> float:
        """The bed temperature in force at the first extrusion, K (NaN if none was set)."""
        before = [v for line, v in self.plate_events if line < (self.first_extrusion_line or 0)]
        return before[-1] if before else float("nan")


def walk(lines: Lines, w: Walk, first_line: int = 0) -> Walk:
    """Walk every state line of ``lines`` in order, the moves between them at once, going
    on from where ``w`` is (``lines`` is the piece of the file from line ``first_line``).

    Only the commands that move the coordinate frame (:data:`POSITIONAL`) cut the moves
    into segments: temperatures, fan, dwells and accelerations are events by line, so a
    file that switches its fan every few rows is still read in long vectorised runs.
    """
    code = lines.code
    events = np.flatnonzero(lines.is_state)
    at = {ch: lines.present[ch][events] for ch in "XYZE"}
    e_reset = (code[events] == _G92) & at["E"] & ~(at["X"] | at["Y"] | at["Z"])
    cuts = np.isin(code[events], POSITIONAL_CODES) & ~e_reset
    move_lines = np.flatnonzero(lines.is_move)
    position = np.searchsorted(move_lines, events)  # the moves before each state line
    # (the state lines' words at once: indexing a dozen arrays per line was most of a line)
    words_of = np.column_stack([lines.words[ch][events] for ch in AXES]).tolist()
    present_of = np.column_stack([at[ch] for ch in "XYZE"]).tolist()
    skip = lines.letter[events] == ord("T")
    prev, resets = 0, []
    for k, ev in enumerate(events.tolist()):
        b = int(position[k])
        if cuts[k] and b > prev:
            w.moves(move_lines[prev:b], lines, first_line, resets)
            prev, resets = b, []
        if e_reset[k] and b > prev:  # (moves before it wait for the segment: a reset in it)
            e = words_of[k][_E]
            resets.append((b - prev, 0.0 if math.isnan(e) else e))
            continue
        handler = None if skip[k] else HANDLERS.get(STATE_COMMANDS[int(code[ev])])
        if handler is not None:
            words = dict(zip(AXES, words_of[k], strict=True))
            present = dict(zip("XYZE", present_of[k], strict=True))
            handler(w, words, present, ev + first_line)
    if len(move_lines) > prev:
        w.moves(move_lines[prev:], lines, first_line, resets)
    return w


Handler = Callable[[Walk, dict[str, float], dict[str, bool], int], None]


def _positioning(absolute: bool) -> Handler:
    def handle(w: Walk, words: dict, present: dict, line: int) -> None:
        w.st.abs_xyz = absolute
        if w.params.positioning_sets_extruder:
            w.st.abs_e = absolute

    return handle


def _extruder(absolute: bool) -> Handler:
    def handle(w: Walk, words: dict, present: dict, line: int) -> None:
        w.st.abs_e = absolute

    return handle


def _units(scale: float) -> Handler:
    def handle(w: Walk, words: dict, present: dict, line: int) -> None:
        w.st.scale = scale

    return handle


def _set_position(w: Walk, words: dict, present: dict, line: int) -> None:  # G92
    st = w.st
    any_axis = any(present.values())
    for i, ch in enumerate("XYZ"):
        if present[ch] or not any_axis:
            v = 0.0 if math.isnan(words[ch]) else words[ch]
            st.offset[i] = st.pos[i] - v * st.scale
    if present["E"] or not any_axis:
        st.e_logical = 0.0 if math.isnan(words["E"]) else words["E"]


def _home(w: Walk, words: dict, present: dict, line: int) -> None:  # G28
    any_axis = any(present[ch] for ch in "XYZ")
    for i, ch in enumerate("XYZ"):
        if present[ch] or not any_axis:
            w.st.pos[i] = 0.0
            w.st.offset[i] = 0.0


def _dwell(w: Walk, words: dict, present: dict, line: int) -> None:  # G4
    seconds = (words["P"] / 1e3 if not math.isnan(words["P"]) else 0.0) + (
        words["S"] if not math.isnan(words["S"]) else 0.0
    )
    if seconds > 0:
        w.dwell.append((line, seconds))


def _nozzle(w: Walk, words: dict, present: dict, line: int) -> None:  # M104, M109
    s = words["S"]
    if not math.isnan(s) and s + 273.15 > w.params.ambient_temperature:
        w.st.nozzle = s + 273.15
        w.nozzle_events.append((line, w.st.nozzle))
        w.nozzle_temperatures.append(s)


def _bed(w: Walk, words: dict, present: dict, line: int) -> None:  # M140, M190
    if not math.isnan(words["S"]):
        w.st.plate = words["S"] + 273.15
        w.plate_events.append((line, w.st.plate))
        w.plate_temperatures.append(words["S"])


#: ``M106 P<n>``/``M107 P<n>`` from this index on drive other fans than the part's
#: (Bambu and others: P2 auxiliary, P3 chamber; P0/P1 or none: the part fan).
OTHER_FAN_INDEX = 2


def _fan(on: bool) -> Handler:  # M106, M107
    def handle(w: Walk, words: dict, present: dict, line: int) -> None:
        if words["P"] >= OTHER_FAN_INDEX:  # (NaN, no P: the part fan)
            return
        if on:
            s = 255.0 if math.isnan(words["S"]) else words["S"]
            w.st.fan = min(max(s / 255.0 if s > 1.0 else s, 0.0), 1.0)
        else:
            w.st.fan = 0.0
        w.fan_commands += 1
        w.fan_max = max(w.fan_max, w.st.fan)
        w.fan_events.append((line, w.st.fan))

    return handle


def _acceleration(w: Walk, words: dict, present: dict, line: int) -> None:  # M204
    for key in ("P", "S"):
        if not math.isnan(words[key]) and words[key] > 0:
            w.accel["print"] = words[key]
    if not math.isnan(words["T"]) and words["T"] > 0:
        w.accel["travel"] = words["T"]


def _max_acceleration(w: Walk, words: dict, present: dict, line: int) -> None:  # M201
    vals = [words[ch] for ch in "XY" if not math.isnan(words[ch]) and words[ch] > 0]
    if vals:
        w.accel["print"] = min(w.accel["print"], min(vals))
        w.accel["travel"] = min(w.accel["travel"], min(vals))


def _jerk(w: Walk, words: dict, present: dict, line: int) -> None:  # M205
    vals = [words[ch] for ch in "XY" if not math.isnan(words[ch]) and words[ch] > 0]
    if vals:
        w.jerk = min(vals)


#: Command word -> handler; state commands without one (G10/G11 firmware retraction, E
#: only; M203) change nothing the reader follows.
HANDLERS: dict[str, Handler] = {
    "G4": _dwell,
    "G20": _units(25.4),
    "G21": _units(1.0),
    "G28": _home,
    "G90": _positioning(True),
    "G91": _positioning(False),
    "G92": _set_position,
    "M82": _extruder(True),
    "M83": _extruder(False),
    "M104": _nozzle,
    "M109": _nozzle,
    "M140": _bed,
    "M190": _bed,
    "M106": _fan(True),
    "M107": _fan(False),
    "M201": _max_acceleration,
    "M204": _acceleration,
    "M205": _jerk,
}


def _ffill(values: np.ndarray, initial: float) -> np.ndarray:
    """Forward-fill NaNs, starting from ``initial``."""
    valid = ~np.isnan(values)
    idx = np.where(valid, np.arange(len(values)), -1)
    np.maximum.accumulate(idx, out=idx)
    return np.where(idx >= 0, values[np.maximum(idx, 0)], initial)


def _moves(
    idx: np.ndarray, st: ModalState, lines: Lines, resets: tuple | list
) -> dict[str, np.ndarray]:
    """Moves on lines ``idx`` (same modal state), updating ``st``; ``resets`` are E-only
    ``G92`` lines, ``(k, e)``: the logical E is ``e`` from the ``k``-th move on."""
    X, Y, Z, E, F = (lines.words[c] for c in "XYZEF")
    n = len(idx)
    end = np.empty((n, 3))
    for i, vals in enumerate((X[idx], Y[idx], Z[idx])):
        if st.abs_xyz:
            end[:, i] = _ffill(vals * st.scale + st.offset[i], st.pos[i])
        else:
            end[:, i] = st.pos[i] + np.cumsum(np.nan_to_num(vals) * st.scale)
    start = np.concatenate([st.pos[None, :], end[:-1]])
    ev = E[idx]
    if st.abs_e:
        # each reset as a value of its own in the E column, dropped after the differences
        at = np.array([k for k, _ in resets], np.int64)
        col = np.insert(ev, at, [e for _, e in resets])
        e_log = _ffill(col, st.e_logical)
        de = np.diff(np.concatenate([[st.e_logical], e_log])) * st.scale
        de = np.delete(de, at + np.arange(len(at)))
        st.e_logical = float(e_log[-1])
    else:
        de = np.nan_to_num(ev) * st.scale
        if resets:  # (the position G90/M82 continue from)
            k, e = resets[-1]
            st.e_logical = e + float(np.nansum(ev[k:]))
        else:
            st.e_logical += float(np.nansum(ev))
    feed = _ffill(F[idx] * st.scale / 60.0, st.feed)
    st.feed = float(feed[-1])
    st.pos = end[-1].copy()
    num = lines.number[idx]
    arc = (num == 2) | (num == 3)
    return {
        "line": idx,
        "start": start,
        "end": end,
        "de": de,
        "feed": feed,
        "arc": arc,
        "cw": num == 2,
        "scale": np.full(n, st.scale),
    }
