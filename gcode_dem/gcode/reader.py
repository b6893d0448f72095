"""The reader's pipeline: text -> tokens -> commands -> modal walk -> moves -> Toolpath.

Each stage is a module of this package: :mod:`.source` (load, checks), :mod:`.tokens`,
:mod:`.codes`, :mod:`.modal` (the state walk as a table of handlers), :mod:`.arcs`,
:mod:`.timing`, :mod:`.layers`. This module runs them and checks what they give.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, TextIO

import numpy as np

from ..parameters import Parameters
from ..toolpath import Toolpath
from .arcs import expand_arcs
from .codes import (
    END_CODES,
    MOVE_CODES,
    Lines,
    command_counts,
    commands,
)
from .layers import layers_of
from .modal import Walk, walk
from .plausible import check_extrusion, check_layers, check_settings
from .source import GcodeError, check_text, line_text, load
from .timing import header_time, trapezoid_times
from .tokens import Tokens, tokenise

MM = 1e-3
#: Coordinates beyond this (mm, after unit conversion) imply wrong units: no printer is 10 m.
MAX_COORDINATE_MM = 10_000.0


@dataclass
class ReadReport:
    """What the reader saw (``gcode-dem inspect``)."""

    source: str
    lines: int = 0
    moves: int = 0
    extrusion_moves: int = 0
    arcs: int = 0
    commands: Counter = field(default_factory=Counter)
    ignored: Counter = field(default_factory=Counter)
    warnings: list[str] = field(default_factory=list)
    flavor: str = ""
    volumetric: bool = False
    filament_diameter: float = 0.0
    filament_diameter_source: str = ""
    header_time: float | None = None
    time_feedrate: float = 0.0
    time_acceleration: float = 0.0
    nozzle_temperatures: list[float] = field(default_factory=list)
    plate_temperatures: list[float] = field(default_factory=list)
    fan_commands: int = 0
    fan_max: float = 0.0
    #: (0-based line, value) of every part-fan (0..1) and nozzle (K) setting, in file order
    fan_events: list[tuple[int, float]] = field(default_factory=list)
    nozzle_events: list[tuple[int, float]] = field(default_factory=list)
    extents_mm: np.ndarray | None = None
    sequential: bool = False
    spiral: bool = False


@dataclass
class _File:
    """A loaded file: its bytes, name and settings; once walked, its lines' byte ranges
    and command codes (all a later stage needs of the text)."""

    buf: bytes
    name: str
    settings: dict[str, str]
    n_lines: int = 0
    line_start: np.ndarray | None = None  # (n_lines,) byte offsets
    line_end: np.ndarray | None = None
    code: np.ndarray | None = None  # (n_lines,) command codes

    def text(self, ln: int) -> str:
        return line_text(self.buf, self.line_start, self.line_end, ln)

    def error(self, message: str, ln: int) -> GcodeError:
        return GcodeError(self.name, message, ln + 1, self.text(ln))


@dataclass
class _Piece:
    """A piece of the file (whole lines), tokenised: its lines from ``first_line`` on."""

    f: _File
    buf: bytes
    first_line: int
    tok: Tokens
    lines: Lines

    def text(self, ln: int) -> str:
        return line_text(self.buf, self.tok.line_start, self.tok.line_end, ln)

    def error(self, message: str, ln: int) -> GcodeError:
        return GcodeError(self.f.name, message, self.first_line + ln + 1, self.text(ln))


@dataclass
class _Scan:
    """What the pieces' checks add up to (warnings with their first line and count)."""

    macros: Counter = field(default_factory=Counter)
    macro_lines: int = 0
    counts: dict[str, list[int]] = field(default_factory=dict)  # kind -> [count, first]
    cold_nozzle: str = ""

    def count(self, kind: str, n: int, first: int) -> None:
        if n:
            entry = self.counts.setdefault(kind, [0, first])
            entry[0] += n

    def warnings(self) -> list[str]:
        out = []
        if "axis_only" in self.counts:
            n, first = self.counts["axis_only"]
            out.append(
                f"{n} line(s) with words but no G/M command skipped (first: line {first + 1})"
            )
        if "bad" in self.counts:
            n, first = self.counts["bad"]
            out.append(
                f"{n} line(s) of ignored commands with unreadable words skipped "
                f"(first: line {first + 1})"
            )
        if self.cold_nozzle:
            n = self.counts["cold"][0]
            out.append(self.cold_nozzle + (f" ({n} such lines)" if n > 1 else ""))
        return out


def read_gcode(
    source: str | Path | BinaryIO | TextIO,
    params: Parameters | None = None,
) -> Toolpath:
    """Read a G-code file (path, or a binary/text stream) into a Toolpath.

    Raises :class:`GcodeError` (one line: file, line number, problem, text) on input that
    cannot be a print; recoverable oddities become ``Toolpath.warnings``.
    """
    params = params or Parameters()
    toolpath, _ = read_gcode_report(
        source, params, acceleration_time=params.timing == "acceleration"
    )
    return toolpath


def read_gcode_report(
    source: str | Path | BinaryIO | TextIO,
    params: Parameters | None = None,
    *,
    acceleration_time: bool = True,
) -> tuple[Toolpath, ReadReport]:
    """:func:`read_gcode` plus a :class:`ReadReport` of what was seen.

    ``acceleration_time``: also time the moves with trapezoidal profiles (always done when
    ``params.timing`` is ``"acceleration"``).
    """
    params = params or Parameters()
    f = _open(source)
    report = ReadReport(source=f.name)
    report.flavor = f.settings.get("flavor", "")
    report.volumetric = report.flavor.lower() == "ultigcode"
    w = _walk_pieces(f, report, params)
    report.lines = f.n_lines
    if not f.buf.endswith(b"\n"):
        last = f.text(f.n_lines - 1)
        report.warnings.insert(
            0,
            f"file does not end with a newline; last line may be truncated: {last.strip()[:60]!r}",
        )
    _walk_report(w, report)
    mv = _moves(f, w, report, params)
    extruding = (mv["de"] > 0) & (mv["length"] > 0)
    if not extruding.any():
        raise GcodeError(f.name, "no extrusion: no move adds material (net positive E with motion)")
    mv["extruding"] = extruding
    mv["volume_mm3"] = _volume(f, mv["de"], extruding, report, params)
    mv["feed"], mv["duration"], mv["dwell"] = _timing(f, mv, w, report, params, acceleration_time)
    return _toolpath(f, mv, w, report), report


def _open(source: str | Path | BinaryIO | TextIO) -> _File:
    buf, name = load(source)
    check_text(buf, name)
    return _File(buf, name, _settings(buf))


#: The tokeniser's working arrays take some 20 bytes per byte of text and the per-line
#: command table some 130 bytes a line: the reader takes the file in pieces of about this
#: many bytes (cut at line ends), checks and walks each, and keeps only its moves.
PIECE_BYTES = 2 << 20


def _walk_pieces(f: _File, report: ReadReport, params: Parameters) -> Walk:
    """Tokenise, check and walk ``f`` piece by piece; fills ``f``'s line tables."""
    buf, w, scan = f.buf, Walk(params), _Scan()
    starts, ends, codes = [], [], []
    start = first_line = 0
    while start < len(buf):
        end = buf.rfind(b"\n", start, start + PIECE_BYTES) + 1
        if end <= start or start + PIECE_BYTES >= len(buf):  # (a line longer than a piece)
            cut = buf.find(b"\n", start + PIECE_BYTES)
            end = len(buf) if cut < 0 or start + PIECE_BYTES >= len(buf) else cut + 1
        text = buf[start:end] if (start, end) != (0, len(buf)) else buf
        tok = tokenise(text, f.name)
        piece = _Piece(f, text, first_line, tok, commands(tok))
        _check_piece(piece, report, scan, params)
        walk(piece.lines, w, first_line)
        starts.append(tok.line_start + start)
        ends.append(tok.line_end + start)
        codes.append(piece.lines.code.astype(np.int32))
        start, first_line = end, first_line + tok.n_lines
    offset = np.int32 if len(buf) < 2**31 - 1 else np.int64
    f.line_start = np.concatenate(starts).astype(offset)
    f.line_end = np.concatenate(ends).astype(offset)
    f.code, f.n_lines = np.concatenate(codes), first_line
    for k, v in scan.macros.items():
        report.ignored[f"macro {k}"] += v
    report.warnings += scan.warnings()
    return w


def _check_piece(piece: _Piece, report: ReadReport, scan: _Scan, params: Parameters) -> None:
    """The piece's commands counted and checked; of its errors, the first in the file."""
    errors = []
    for check in (
        lambda: _classify(piece, report, scan),
        lambda: _plausible(piece, scan, params),
    ):
        try:
            check()
        except GcodeError as exc:
            errors.append(exc)
    if errors:
        raise min(errors, key=lambda e: e.line if e.line is not None else 0)


def _plausible(piece: _Piece, scan: _Scan, params: Parameters) -> None:
    cold = check_settings(
        piece.lines, piece.error, params.ambient_temperature, params.glass_transition_temperature
    )
    if cold is not None:
        line, message, n = cold
        scan.count("cold", n, piece.first_line + line)
        scan.cold_nozzle = scan.cold_nozzle or message.format(line=piece.first_line + line + 1)


def _classify(piece: _Piece, report: ReadReport, scan: _Scan) -> None:
    """Count commands (known and ignored, macros by name), warn of lines without a command,
    refuse malformed words and numbers on executed commands."""
    lines, tok, first = piece.lines, piece.tok, piece.first_line
    code = lines.code
    known = lines.is_move | lines.is_state
    has_cmd = lines.letter > 0
    report.commands += command_counts(code[has_cmd])
    report.ignored += command_counts(code[has_cmd & ~known])
    for ln in lines.name_lines[: max(0, 10000 - scan.macro_lines)]:
        text = piece.text(int(ln)).split(";")[0].split()
        scan.macros[text[0].upper() if text else "?"] += 1
    scan.macro_lines += len(lines.name_lines)
    axis_only = ~has_cmd & lines.has_words
    axis_only[lines.name_lines] = False
    if axis_only.any():
        scan.count("axis_only", int(axis_only.sum()), first + int(np.flatnonzero(axis_only)[0]))
    # names on executed commands ('G1 Xnan', 'G1 Xabc') are malformed words
    if len(tok.name_line):
        named = tok.name_line[known[tok.name_line]]
        if len(named):
            raise piece.error("malformed word (letters where a number belongs)", int(named.min()))
    # malformed numbers: fatal on the commands we execute, skipped elsewhere
    if tok.bad.any():
        bad_lines = tok.line[tok.bad]
        fatal = known[bad_lines]
        if fatal.any():
            i = int(np.flatnonzero(tok.bad)[np.argmax(fatal)])
            ln = int(tok.line[i])
            text = piece.text(ln)
            start = int(tok.offset[i] - tok.line_start[ln])
            word = text[start:].split()[0] if text[start:].split() else text[start:]
            raise piece.error(f"malformed, NaN or infinite number in {word!r}", ln)
        scan.count("bad", len(np.unique(bad_lines)), first + int(bad_lines.min()))


def _walk_report(w: Walk, report: ReadReport) -> None:
    report.nozzle_temperatures = w.nozzle_temperatures
    report.plate_temperatures = w.plate_temperatures
    report.fan_commands = w.fan_commands
    report.fan_max = w.fan_max
    report.fan_events, report.nozzle_events = w.fan_events, w.nozzle_events


def _moves(f: _File, w: Walk, report: ReadReport, params: Parameters) -> dict[str, np.ndarray]:
    """The walk's moves in one table, arcs as chords, coordinates checked; with each
    move's ``length``, mm."""
    if not w.chunks:
        raise GcodeError(f.name, "no moves (G0/G1/G2/G3) in the file")
    mv = {}
    for key in list(w.chunks[0]):  # (each key's pieces let go as soon as they are joined)
        mv[key] = np.concatenate([c.pop(key) for c in w.chunks])
    w.chunks.clear()
    report.arcs = int(mv["arc"].sum())
    if report.arcs:
        mv = expand_arcs(mv, w.arc_words, params.arc_tolerance / MM, f.error)
    end = mv["end"]
    if np.abs(end).max() > MAX_COORDINATE_MM:
        i = int(np.argmax(np.abs(end).max(axis=1) > MAX_COORDINATE_MM))
        raise f.error(
            f"coordinate beyond {MAX_COORDINATE_MM:g} mm: wrong units?", int(mv["line"][i])
        )
    mv["seg"] = end - mv["start"]
    mv["length"] = np.linalg.norm(mv["seg"], axis=1)
    return mv


def _volume(
    f: _File, de: np.ndarray, extruding: np.ndarray, report: ReadReport, params: Parameters
) -> np.ndarray:
    """Extruded volume of each move, mm^3 (E is filament length, or volume in UltiGCode)."""
    if report.volumetric:
        report.filament_diameter_source = "E is volume (UltiGCode)"
        return np.where(extruding, de, 0.0)
    if params.filament_diameter is not None:
        d = params.filament_diameter / MM
        report.filament_diameter_source = "parameter"
    elif "filament_diameter" in f.settings:
        d = float(f.settings["filament_diameter"].split(",")[0])
        report.filament_diameter_source = "file settings"
    else:
        d = params.default_filament_diameter / MM
        report.filament_diameter_source = "default (not in file)"
        report.warnings.append(f"filament diameter not found in the file; using {d:g} mm")
    report.filament_diameter = d
    return np.where(extruding, de * math.pi * (d / 2) ** 2, 0.0)


def _timing(
    f: _File,
    mv: dict[str, np.ndarray],
    w: Walk,
    report: ReadReport,
    params: Parameters,
    acceleration_time: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Feed rate (mm/s), duration (s, dwells included) and dwell (s) of each move."""
    feed, length, extruding = mv["feed"], mv["length"], mv["extruding"]
    if np.isnan(feed).any():
        n_missing = int(np.isnan(feed).sum())
        report.warnings.append(
            f"{n_missing} move(s) before any F word: timed at extruder_speed "
            f"{params.extruder_speed * 1e3:g} mm/s"
        )
        feed = np.where(np.isnan(feed), params.extruder_speed / MM, feed)
    feed = np.maximum(feed, 1e-6)
    t_feed = length / feed
    if acceleration_time or params.timing == "acceleration":
        accel = np.where(extruding, w.accel["print"], w.accel["travel"])
        t_acc = trapezoid_times(mv["seg"], length, feed, accel, w.jerk)
    else:
        t_acc = np.full(len(length), np.nan)
    # dwells: zero-length pauses inserted before the move that follows them
    dwell_time = np.zeros(len(length))
    if w.dwell:
        dl = np.array([d[0] for d in w.dwell])
        ds = np.array([d[1] for d in w.dwell])
        at = np.minimum(np.searchsorted(mv["line"], dl), len(length) - 1)
        np.add.at(dwell_time, at, ds)
    report.time_feedrate = float(t_feed.sum() + dwell_time.sum())
    report.time_acceleration = float(t_acc.sum() + dwell_time.sum())
    report.header_time = header_time(f.settings)
    motion = t_acc if params.timing == "acceleration" else t_feed
    return feed, motion + dwell_time, dwell_time


def _toolpath(f: _File, mv: dict[str, np.ndarray], w: Walk, report: ReadReport) -> Toolpath:
    """Layers, temperatures, fan and features per move; one continuous polyline."""
    for done in ("seg", "de", "arc", "cw", "scale"):  # (let go: 43 bytes a move)
        mv.pop(done, None)
    start, end, extruding = mv["start"], mv["end"], mv["extruding"]
    volume_mm3, feed, duration, dwell = mv["volume_mm3"], mv["feed"], mv["duration"], mv["dwell"]
    layer, layer_height, spiral, sequential = layers_of(
        end[:, 2], start[:, 2], extruding, mv["length"], f.settings
    )
    report.spiral, report.sequential = spiral, sequential
    _check_geometry(f, mv, layer, layer_height, spiral, report)
    line = mv["line"].astype(np.int64)
    nozzle = _events_to_moves(w.nozzle_events, mv["line"], np.nan)
    fan = _events_to_moves(w.fan_events, mv["line"], 0.0)
    feature_names, feature = _features(f.buf, f.line_end, mv["line"])
    report.moves = len(mv["length"])
    report.extrusion_moves = int(extruding.sum())
    ext = np.flatnonzero(extruding)
    report.extents_mm = np.array(
        [
            [min(start[ext, i].min(), end[ext, i].min()) for i in range(3)],
            [max(start[ext, i].max(), end[ext, i].max()) for i in range(3)],
        ]
    )
    _check_cut_off(report, f.code, mv["line"], extruding, f.n_lines)
    # where a move does not start at the last end (G28 homing) a zero-time travel joins them
    jump = np.flatnonzero(np.any(start[1:] != end[:-1], axis=1)) + 1
    if len(jump):

        def join(values, fill):
            return np.insert(values, jump, fill, axis=0)

        end = join(end, start[jump])
        duration = join(duration, 0.0)
        dwell = join(dwell, 0.0)
        feed = join(feed, feed[jump])
        volume_mm3 = join(volume_mm3, 0.0)
        layer = join(layer, 0)
        nozzle = join(nozzle, np.nan)
        fan = join(fan, fan[jump])
        feature = join(feature, -1)
        line = join(line, -1)
    metadata = {
        "flavor": report.flavor,
        "filament_diameter_mm": report.filament_diameter,
        "header_time_s": report.header_time if report.header_time is not None else -1.0,
        "time_feedrate_s": report.time_feedrate,
        "time_acceleration_s": report.time_acceleration,
        "plate_temperature_K": w.plate_print if w.plate_print == w.plate_print else -1.0,
        "fan_max": report.fan_max,
    }
    return Toolpath(
        vertices=np.concatenate([start[:1], end]) * MM,
        time=np.concatenate([[0.0], np.cumsum(duration)]),
        feed_rate=feed * MM,
        volume=volume_mm3 * MM**3,
        layer=layer,
        layer_height=layer_height * MM,
        deposition_temperature=nozzle,
        feature=feature,
        feature_names=feature_names,
        source=Path(f.name).name if f.name != "<stream>" else f.name,
        warnings=tuple(report.warnings),
        metadata=metadata,
        fan=fan,
        dwell=dwell,
        line=line,
    )


def _check_geometry(
    f: _File,
    mv: dict[str, np.ndarray],
    layer: np.ndarray,
    layer_height: np.ndarray,
    spiral: bool,
    report: ReadReport,
) -> None:
    """Refuse layers too thin to print; warn of layers far above the one below and of
    extrusions far beyond a bead."""
    ext = np.flatnonzero(mv["extruding"])
    lay = layer[ext] - 1
    _, first = np.unique(lay, return_index=True)
    first_move = ext[first]
    levels = mv["end"][first_move, 2]
    if spiral:  # (one nominal height: only the lowest level can be too thin)
        check_layers(np.minimum(layer_height, levels[:1]), levels, mv["line"][first_move], f.error)
    else:
        report.warnings += check_layers(layer_height, levels, mv["line"][first_move], f.error)
    report.warnings += check_extrusion(
        mv["volume_mm3"][ext], mv["length"][ext], layer_height[lay], mv["line"][ext]
    )


#: Setting -> (words one of which each match holds, its pattern).
_SETTINGS = {
    "flavor": ((b"FLAVOR:",), rb";\s*FLAVOR:\s*([A-Za-z0-9_-]+)"),
    "filament_diameter": (
        (b"filament_diameter", b"material_diameter", b"fiber_dia_mm"),
        rb"(?:filament_diameter|material_diameter|fiber_dia_mm)\s*[=:]\s*([0-9.]+)",
    ),
    "prusa_time": (
        (b"; estimated printing time (normal mode) = ",),
        rb"; estimated printing time \(normal mode\) = ([^\r\n]+)",
    ),
    "cura_time": ((b";TIME:",), rb";TIME:([0-9.]+)"),
    "kiss_time": ((b"; Estimated Build Time:",), rb"; Estimated Build Time:\s*([0-9.]+) minutes"),
    "layer_height": ((b"layer_height",), rb"(?:^|\n);?\s*layer_height\s*=\s*([0-9.]+)"),
}


def _settings_text(buf: bytes) -> bytes:
    """Where the settings are looked for: the header (Cura, Bambu, KISSlicer) and the end
    (PrusaSlicer), 2 MB each."""
    span = 2 << 20
    return buf if len(buf) <= 2 * span else buf[:span] + b"\n" + buf[-span:]


def _settings(buf: bytes) -> dict[str, str]:
    """Slicer settings and header lines the reader uses (comments)."""
    found: dict[str, str] = {}
    text = _settings_text(buf)
    for key, (words, pat) in _SETTINGS.items():
        # (a word every match holds, looked for first: most keys are not in a file, and
        # a byte search is ~50 times faster than a regex's scan of the 4 MB)
        m = re.search(pat, text) if any(word in text for word in words) else None
        if m:
            found[key] = m.group(1).decode("ascii", "replace").strip()
    return found


def _events_to_moves(
    events: list[tuple[int, float]], move_line: np.ndarray, initial: float
) -> np.ndarray:
    """Value in force at each move from (line, value) events before it."""
    if not events:
        return np.full(len(move_line), initial)
    ev_line = np.array([e[0] for e in events])
    ev_val = np.array([e[1] for e in events])
    k = np.searchsorted(ev_line, move_line, side="right") - 1
    return np.where(k >= 0, ev_val[np.maximum(k, 0)], initial)


def _features(
    buf: bytes, line_end: np.ndarray, move_line: np.ndarray
) -> tuple[tuple[str, ...], np.ndarray]:
    tags = [
        (m.start(), m.group(1).decode("utf-8", "replace").strip())
        for m in re.finditer(rb";\s*(?:TYPE|FEATURE):\s*([^\r\n]*)", buf)
    ]
    if not tags:
        return (), np.full(len(move_line), -1, np.int16)
    pos = np.array([t[0] for t in tags])
    tag_line = np.searchsorted(line_end, pos)
    names = sorted({t[1] for t in tags})
    codes = np.array([names.index(t[1]) for t in tags], np.int16)
    k = np.searchsorted(tag_line, move_line, side="right") - 1
    return tuple(names), np.where(k >= 0, codes[np.maximum(k, 0)], -1).astype(np.int16)


def _check_cut_off(
    report: ReadReport,
    code: np.ndarray,
    move_line: np.ndarray,
    extruding: np.ndarray,
    n_lines: int,
) -> None:
    """Warn when the file ends during printing (no end code after the last extrusion)."""
    last_ext = int(move_line[np.flatnonzero(extruding)[-1]])
    after = code[last_ext + 1 :]
    moves_after = np.isin(after, MOVE_CODES[:2]).sum()  # G0, G1
    if not np.isin(after, END_CODES).any() and moves_after == 0:
        report.warnings.append(
            f"the file ends right after an extrusion (line {last_ext + 1} of {n_lines}): "
            "print cut off mid-way?"
        )
