"""G-code reader: a slicer's file becomes a :class:`~gcode_dem.toolpath.Toolpath`.

Written against the Marlin, RepRapFirmware and Klipper documentation (pygcode was
evaluated and rejected: it raises on ``G1 ... E`` moves, rejects standard PrusaSlicer and
Klipper lines, executes ``G92 X0`` as a move, ignores G20 and parses 15k lines/s).

How it works: the file is tokenised at once with numpy (comments, ``N`` line numbers and
``*`` checksums removed, words split into a letter and a number); the modal state
(G90/G91, M82/M83, G92 offsets, G20/G21, feed rate) changes only on a few lines, so the
moves between two such lines are computed together, vectorised. Arcs (G2/G3, I/J or R form)
are split into chords no farther than ``arc_tolerance`` from the true arc.

Recognised: G0 G1 G2 G3 G4 G10 G11 G20 G21 G28 G90 G91 G92 M82 M83 M104 M109 M140 M190
M106 M107 M201 M203 M204 M205 and T; every other command (Klipper macros included) is
counted and skipped. Only moves that add material (net positive E with XY or Z motion) are
extrusion; retractions, wipes (E < 0 while moving), travels and E-only moves are not.
"""

from __future__ import annotations

import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, TextIO

import numpy as np

from .errors import GcodeDemError
from .parameters import Parameters
from .toolpath import Toolpath

MM = 1e-3
#: Coordinates beyond this (mm, after unit conversion) imply wrong units: no printer is 10 m.
MAX_COORDINATE_MM = 10_000.0
_MAX_NUMBER_CHARS = 12  # longer numbers take the (slow, exact) Python path
_LETTERS = b"ABCDEFGHIJKLMNOPQRSTUVWXYZ"
_AXES = "XYZEFIJRSPT"  # words whose values the reader keeps (T: M104 T<n>)
#: A Z level less than this fraction of a typical layer above another is not stacked on it.
THIN_LEVEL_FRACTION = 0.5
_INVALID_NUMBER = 99999  # tenths: command numbers of 10000 and more, or negative


class GcodeError(GcodeDemError):
    """A G-code file that cannot be read; names the file, line and offending text."""

    def __init__(self, source: str, message: str, line: int | None = None, text: str = ""):
        where = f"{source}:{line}" if line is not None else source
        snippet = f": {text.strip()[:80]!r}" if text else ""
        super().__init__(f"{where}: {message}{snippet}")
        self.source = source
        self.line = line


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
    extents_mm: np.ndarray | None = None
    sequential: bool = False
    spiral: bool = False


# --------------------------------------------------------------------------- loading
def _load(source: str | Path | BinaryIO | TextIO) -> tuple[bytes, str]:
    if isinstance(source, str | Path):
        name = str(source)
        path = Path(source)
        try:
            return path.read_bytes(), name
        except FileNotFoundError:
            raise GcodeError(name, "no such file") from None
        except IsADirectoryError:
            raise GcodeError(name, "is a directory, not a G-code file") from None
        except PermissionError:
            raise GcodeError(name, "permission denied") from None
        except OSError as exc:
            raise GcodeError(name, f"cannot read ({exc.strerror})") from None
    name = str(getattr(source, "name", "<stream>"))
    data = source.read()
    if isinstance(data, str):
        data = data.encode("utf-8", errors="replace")
    if not isinstance(data, bytes | bytearray):
        raise GcodeError(name, "stream gave neither text nor bytes")
    return bytes(data), name


def _check_text(buf: bytes, name: str) -> None:
    if not buf.strip():
        raise GcodeError(name, "empty file")
    head = buf[:65536]
    if head.startswith(b"GCDE"):
        raise GcodeError(name, "binary G-code (.bgcode) is not supported; export plain text G-code")
    if b"\x00" in head:
        raise GcodeError(name, "binary file, not G-code (NUL bytes)")
    controls = sum(head.count(bytes([c])) for c in range(1, 32) if c not in (9, 10, 13))
    if controls > 0.01 * len(head):
        raise GcodeError(name, "binary file, not G-code (control bytes)")


# --------------------------------------------------------------------------- tokeniser
@dataclass
class _Tokens:
    line: np.ndarray  # (k,) 0-based line of each word
    letter: np.ndarray  # (k,) uint8 upper-case letter
    value: np.ndarray  # (k,) float64, NaN where the word has no number
    n_lines: int
    line_start: np.ndarray  # (n_lines,) byte offset
    line_end: np.ndarray  # (n_lines,) byte offset of the newline (or end)
    bad: np.ndarray  # (k,) bool: malformed, NaN or infinite number
    offset: np.ndarray  # (k,) byte offset of each word's letter
    name_line: np.ndarray  # line of each name (letters glued together)


_IS_NUMBER_CHAR = np.zeros(256, bool)
_IS_NUMBER_CHAR[np.frombuffer(b"0123456789.+-", np.uint8)] = True
_NUMBER = re.compile(rb"[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?")


def _number_chars(window: np.ndarray) -> np.ndarray:
    """Digits, '.', '+' and '-' (arithmetic: faster than a table lookup)."""
    return ((window - np.uint8(48)) < 10) | (window == 46) | (window == 45) | (window == 43)


_SEPARATORS = np.frombuffer(b" \t\r\n;*(", np.uint8)
_IS_LETTER = np.zeros(256, bool)
_IS_LETTER[np.frombuffer(_LETTERS + _LETTERS.lower(), np.uint8)] = True


def _tokenise(buf: bytes, name: str) -> _Tokens:
    width = _MAX_NUMBER_CHARS
    # padded so that windows after the last letter stay inside the array
    a = np.frombuffer(buf + b" " * (width + 2), np.uint8)
    size = len(buf)
    nl = np.flatnonzero(a[:size] == 10)
    ends = nl if (size and buf[-1] == 10) else np.append(nl, size)
    starts = np.concatenate([[0], ends[:-1] + 1])
    n_lines = len(ends)

    # code ends at the first ';' or '*' (checksum) of a line
    stops = np.flatnonzero((a[:size] == 59) | (a[:size] == 42))
    code_end = ends.copy()
    if len(stops):
        stop_line = np.searchsorted(ends, stops)
        first = np.concatenate([[True], stop_line[1:] != stop_line[:-1]])
        code_end[stop_line[first]] = stops[first]
    marks = np.zeros(len(a) + 1, np.int8)
    marks[starts] = 1  # starts and code ends are each unique; a line may be all comment
    marks[code_end] -= 1
    in_code = np.cumsum(marks[:-1], dtype=np.int8).view(bool)

    # words: letters inside the code part of their line
    letters = np.flatnonzero((((a | np.uint8(32)) - np.uint8(97)) < 26) & in_code)
    lline = np.searchsorted(ends, letters)
    # ( ... ) comments inside the code part: rare, masked line by line
    paren_lines = np.unique(np.searchsorted(ends, np.flatnonzero((a == 40) & in_code)))
    if len(paren_lines):
        keep = np.ones(len(letters), bool)
        for ln in paren_lines:
            text = buf[starts[ln] : code_end[ln]]
            inside = np.zeros(len(text), bool)
            depth = 0
            for i, ch in enumerate(text):
                if ch == 40:
                    depth += 1
                inside[i] = depth > 0
                if ch == 41 and depth:
                    depth -= 1
            sel = np.flatnonzero(lline == ln)
            keep[sel] = ~inside[letters[sel] - starts[ln]]
        letters, lline = letters[keep], lline[keep]

    # a letter next to another letter is part of a name (M117 text, Klipper macros,
    # NAME=value), not a word; an 'e'/'E' inside a number is its exponent
    if len(letters):
        last = size - 1
        prev = a[np.maximum(letters - 1, 0)]
        nxt = a[np.minimum(letters + 1, last)]
        at_start = letters == starts[lline]
        glued = (_IS_LETTER[prev] & ~at_start) | (_IS_LETTER[nxt] & (letters < last))
        isdigit = lambda x: (x >= 48) & (x <= 57)  # noqa: E731
        nxt2 = a[np.minimum(letters + 2, last)]
        exp = (
            ((a[letters] | 32) == 101)
            & ~at_start
            & (isdigit(prev) | (prev == 46))
            & (isdigit(nxt) | (((nxt == 43) | (nxt == 45)) & isdigit(nxt2)))
        )
        word = ~glued & ~exp
        # first letters of names, to refuse garbage like 'Xnan' on executed commands
        name_start = glued & ~exp & ~(_IS_LETTER[prev] & ~at_start)
        name_line = lline[name_start]
        letters, lline = letters[word], lline[word]
    else:
        name_line = lline

    # the number after each letter: a fixed-width window, cut at the first non-number byte
    k = len(letters)
    window = np.lib.stride_tricks.sliding_window_view(a, width)[letters + 1]
    # (the byte at a line's code end is ';', '*', a newline or padding: never a number)
    is_num = _number_chars(window)
    run = np.argmin(is_num, axis=1)
    too_long = (run == 0) & is_num[:, 0]  # argmin of an all-number row is 0 too
    run[too_long] = width
    # what follows the number must end the word: a separator or the next word's letter;
    # an exponent ('1.5e-3') is left to the slow path
    after = np.take_along_axis(window, np.minimum(run, width - 1)[:, None], axis=1)[:, 0]
    slow = too_long | (((after | 32) == 101) & (run > 0))
    trailing_junk = ~slow & ~_IS_LETTER[after] & ~np.isin(after, _SEPARATORS)
    value = np.full(k, np.nan)
    bad = trailing_junk.copy()
    has = (run > 0) & ~slow
    # small whole numbers (G1, M104, F1800, S255: a third of all words) by arithmetic
    digits = window[:, :4] - np.uint8(48)
    small = has & (run <= 4)
    for j in range(4):
        small &= (digits[:, j] < 10) | (j >= run)
    idx = np.flatnonzero(small)
    d, r = digits[idx].astype(np.float64), run[idx]
    whole = d[:, 0]
    for j in range(1, 4):
        whole = np.where(j < r, whole * 10 + d[:, j], whole)
    value[idx] = whole
    rest = np.flatnonzero(has & ~small)
    if len(rest):
        sub = window[rest]
        sub *= np.arange(width)[None, :] < run[rest, None]
        strings = sub.view(f"S{width}").ravel()
        try:
            value[rest] = strings.astype(np.float64)
        except ValueError:
            for i, text in zip(rest, strings, strict=True):
                try:
                    value[i] = float(text)
                except ValueError:
                    bad[i] = True
    for i in np.flatnonzero(slow):
        end = int(code_end[lline[i]])
        text = buf[letters[i] + 1 : end].split(maxsplit=1)
        m = _NUMBER.match(text[0] if text else b"")
        if m and m.end() == len(text[0]) or (m and _IS_LETTER[text[0][m.end()]]):
            value[i] = float(m.group(0))
        else:
            bad[i] = True
    bad |= (run > 0) & ~np.isfinite(value) & ~slow | (slow & ~np.isfinite(value))
    value[bad] = np.nan
    letter_codes = a[letters] & 0xDF  # upper case
    return _Tokens(
        lline.astype(np.int64), letter_codes, value, n_lines, starts, ends, bad, letters, name_line
    )


def _line_text(buf: bytes, starts: np.ndarray, ends: np.ndarray, ln: int) -> str:
    return buf[starts[ln] : ends[ln]].decode("utf-8", "replace")


# --------------------------------------------------------------------------- commands
@dataclass
class _Lines:
    """Per-line command and word values."""

    letter: np.ndarray  # (n,) uint8 command letter (G, M, T) or 0
    number: np.ndarray  # (n,) float command number
    words: dict[str, np.ndarray]  # letter -> (n,) float, NaN when absent
    present: dict[str, np.ndarray]  # letter -> (n,) bool, word present (with or without value)
    name_lines: np.ndarray  # lines starting with a name (macro), not a command word


def _commands(tok: _Tokens, buf: bytes) -> _Lines:
    n = tok.n_lines
    letter = np.zeros(n, np.uint8)
    number = np.full(n, np.nan)
    # the command word is the first G/M/T word of a line (after an optional N)
    is_n = tok.letter == ord("N")
    cand = ~is_n
    first_idx = np.full(n, -1)
    ci = np.flatnonzero(cand)
    if len(ci):
        lc = tok.line[ci]  # sorted
        head = np.concatenate([[True], lc[1:] != lc[:-1]])
        first_idx[lc[head]] = ci[head]
    has_first = first_idx >= 0
    fl = tok.letter[first_idx[has_first]]
    cmd_ok = np.isin(fl, np.frombuffer(b"GMT", np.uint8)) & np.isfinite(
        tok.value[first_idx[has_first]]
    )
    lines_with = np.flatnonzero(has_first)
    letter[lines_with[cmd_ok]] = fl[cmd_ok]
    number[lines_with[cmd_ok]] = tok.value[first_idx[has_first]][cmd_ok]
    # a line whose first word is a letter glued to more letters is a name (macro)
    # lines of names without a command word: Klipper macros and the like
    name_lines = np.unique(tok.name_line)
    name_lines = name_lines[letter[name_lines] == 0]

    is_cmd_tok = np.zeros(len(tok.line), bool)
    is_cmd_tok[first_idx[has_first][cmd_ok]] = True
    # every kept word in one scatter: a (line, letter) table
    column = np.full(256, -1, np.int64)
    column[np.frombuffer(_AXES.encode(), np.uint8)] = np.arange(len(_AXES))
    col = column[tok.letter]
    sel = (col >= 0) & ~is_cmd_tok
    table = np.full((n, len(_AXES)), np.nan)
    seen = np.zeros((n, len(_AXES)), bool)
    table[tok.line[sel], col[sel]] = tok.value[sel]  # a repeated word: the last one wins
    seen[tok.line[sel], col[sel]] = True
    words = {ch: table[:, i] for i, ch in enumerate(_AXES)}
    present = {ch: seen[:, i] for i, ch in enumerate(_AXES)}
    return _Lines(letter, number, words, present, name_lines)


def _ffill(values: np.ndarray, initial: float) -> np.ndarray:
    """Forward-fill NaNs, starting from ``initial``."""
    valid = ~np.isnan(values)
    idx = np.where(valid, np.arange(len(values)), -1)
    np.maximum.accumulate(idx, out=idx)
    return np.where(idx >= 0, values[np.maximum(idx, 0)], initial)


# --------------------------------------------------------------------------- reader
@dataclass
class _State:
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


def _settings(buf: bytes) -> dict[str, str]:
    """Slicer settings and header lines the reader uses (comments)."""
    found: dict[str, str] = {}
    patterns = {
        "flavor": rb";\s*FLAVOR:\s*([A-Za-z0-9_-]+)",
        "filament_diameter": (
            rb"(?:filament_diameter|material_diameter|fiber_dia_mm)\s*[=:]\s*([0-9.]+)"
        ),
        "prusa_time": rb"; estimated printing time \(normal mode\) = ([^\r\n]+)",
        "cura_time": rb";TIME:([0-9.]+)",
        "kiss_time": rb"; Estimated Build Time:\s*([0-9.]+) minutes",
        "layer_height": rb"(?:^|\n);?\s*layer_height\s*=\s*([0-9.]+)",
    }
    # settings live in the header (Cura, Bambu, KISSlicer) or at the end (PrusaSlicer)
    span = 2 << 20
    text = buf if len(buf) <= 2 * span else buf[:span] + b"\n" + buf[-span:]
    for key, pat in patterns.items():
        m = re.search(pat, text)
        if m:
            found[key] = m.group(1).decode("ascii", "replace").strip()
    return found


def _parse_duration(text: str) -> float | None:
    """'1d 2h 3m 4s' -> seconds."""
    units = {"d": 86400, "h": 3600, "m": 60, "s": 1}
    parts = re.findall(r"([0-9.]+)\s*([dhms])", text)
    if not parts:
        return None
    return sum(float(v) * units[u] for v, u in parts)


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
    buf, name = _load(source)
    _check_text(buf, name)
    report = ReadReport(source=name)
    tok = _tokenise(buf, name)
    lines = _commands(tok, buf)
    report.lines = tok.n_lines
    settings = _settings(buf)
    report.flavor = settings.get("flavor", "")
    report.volumetric = report.flavor.lower() == "ultigcode"

    if not buf.endswith(b"\n"):
        last = _line_text(buf, tok.line_start, tok.line_end, tok.n_lines - 1)
        report.warnings.append(
            f"file does not end with a newline; last line may be truncated: {last.strip()[:60]!r}"
        )

    # ---- classify lines
    letter, number = lines.letter, lines.number
    # code = letter * 100000 + 10 * number; numbers outside 0..9999.9 share one bucket
    tenths = np.round(np.nan_to_num(number) * 10)
    tenths = np.where((tenths >= 0) & (tenths < _INVALID_NUMBER), tenths, _INVALID_NUMBER)
    code = np.where(letter > 0, letter.astype(np.int64) * 100000 + tenths.astype(np.int64), -1)
    G = ord("G") * 100000
    M = ord("M") * 100000
    move_codes = np.array([G, G + 10, G + 20, G + 30])
    state_codes = {
        G + 40: "G4",
        G + 100: "G10",
        G + 110: "G11",
        G + 200: "G20",
        G + 210: "G21",
        G + 280: "G28",
        G + 900: "G90",
        G + 910: "G91",
        G + 920: "G92",
        M + 820: "M82",
        M + 830: "M83",
        M + 1040: "M104",
        M + 1090: "M109",
        M + 1400: "M140",
        M + 1900: "M190",
        M + 1060: "M106",
        M + 1070: "M107",
        M + 2010: "M201",
        M + 2030: "M203",
        M + 2040: "M204",
        M + 2050: "M205",
    }
    is_move = np.isin(code, move_codes)
    is_tool = letter == ord("T")
    is_state = np.isin(code, np.array(list(state_codes))) | is_tool
    known = is_move | is_state
    # counts by command word
    has_cmd = letter > 0
    report.commands = _command_counts(code[has_cmd])
    report.ignored = _command_counts(code[has_cmd & ~known])
    if len(lines.name_lines):
        macro = Counter()
        for ln in lines.name_lines[:10000]:
            text = _line_text(buf, tok.line_start, tok.line_end, int(ln)).split(";")[0].split()
            macro[text[0].upper() if text else "?"] += 1
        for k, v in macro.items():
            report.ignored[f"macro {k}"] += v
    has_words = np.zeros(tok.n_lines, bool)
    has_words[tok.line] = True
    axis_only = ~has_cmd & has_words
    axis_only[lines.name_lines] = False
    if axis_only.any():
        n_ax = int(axis_only.sum())
        first = int(np.flatnonzero(axis_only)[0])
        report.warnings.append(
            f"{n_ax} line(s) with words but no G/M command skipped (first: line {first + 1})"
        )

    # ---- names on executed commands ('G1 Xnan', 'G1 Xabc') are malformed words
    if len(tok.name_line):
        named = tok.name_line[known[tok.name_line]]
        if len(named):
            ln = int(named.min())
            raise GcodeError(
                name,
                "malformed word (letters where a number belongs)",
                ln + 1,
                _line_text(buf, tok.line_start, tok.line_end, ln),
            )

    # ---- malformed numbers: fatal on the commands we execute, skipped elsewhere
    if tok.bad.any():
        bad_lines = tok.line[tok.bad]
        fatal = known[bad_lines]
        if fatal.any():
            i = int(np.flatnonzero(tok.bad)[np.argmax(fatal)])
            ln = int(tok.line[i])
            text = _line_text(buf, tok.line_start, tok.line_end, ln)
            start = int(tok.offset[i] - tok.line_start[ln])
            word = text[start:].split()[0] if text[start:].split() else text[start:]
            raise GcodeError(name, f"malformed, NaN or infinite number in {word!r}", ln + 1, text)
        report.warnings.append(
            f"{len(np.unique(bad_lines))} line(s) of ignored commands with unreadable words "
            f"skipped (first: line {int(bad_lines.min()) + 1})"
        )

    # ---- walk the state lines, computing the moves between them vectorised
    X, Y, Z, E, F = (lines.words[c] for c in "XYZEF")
    st = _State(pos=np.zeros(3), offset=np.zeros(3))
    plate_print = float("nan")
    e_rel_with_g91 = params.positioning_sets_extruder
    chunks: list[dict[str, np.ndarray]] = []
    events = np.flatnonzero(is_state)
    move_lines = np.flatnonzero(is_move)
    bounds = np.searchsorted(move_lines, events)
    prev = 0
    accel = {"print": params.acceleration * 1e3, "travel": params.acceleration * 1e3}
    jerk = params.junction_speed * 1e3
    fan_events: list[tuple[int, float]] = []
    nozzle_events: list[tuple[int, float]] = []
    dwell: list[tuple[int, float]] = []
    first_extrusion_line = None
    for ev, b in zip(np.append(events, -1), np.append(bounds, len(move_lines)), strict=True):
        if b > prev:
            chunk = _moves(move_lines[prev:b], st, lines, X, Y, Z, E, F, e_rel_with_g91)
            chunks.append(chunk)
            if first_extrusion_line is None:
                ext = chunk["de"] > 0
                if ext.any():
                    first_extrusion_line = int(chunk["line"][np.argmax(ext)])
                    plate_print = st.plate
            prev = b
        if ev < 0:
            break
        c = int(code[ev])
        w = {ch: lines.words[ch][ev] for ch in _AXES}
        p = {ch: lines.present[ch][ev] for ch in "XYZE"}
        if is_tool[ev]:
            continue
        kind = state_codes.get(c)
        if kind == "G90":
            st.abs_xyz = True
            if e_rel_with_g91:
                st.abs_e = True
        elif kind == "G91":
            st.abs_xyz = False
            if e_rel_with_g91:
                st.abs_e = False
        elif kind == "M82":
            st.abs_e = True
        elif kind == "M83":
            st.abs_e = False
        elif kind == "G20":
            st.scale = 25.4
        elif kind == "G21":
            st.scale = 1.0
        elif kind == "G92":
            any_axis = any(p.values())
            for i, ch in enumerate("XYZ"):
                if p[ch] or not any_axis:
                    v = 0.0 if math.isnan(w[ch]) else w[ch]
                    st.offset[i] = st.pos[i] - v * st.scale
            if p["E"] or not any_axis:
                st.e_logical = 0.0 if math.isnan(w["E"]) else w["E"]
        elif kind == "G28":
            any_axis = any(p[ch] for ch in "XYZ")
            for i, ch in enumerate("XYZ"):
                if p[ch] or not any_axis:
                    st.pos[i] = 0.0
                    st.offset[i] = 0.0
        elif kind == "G4":
            seconds = (w["P"] / 1e3 if not math.isnan(w["P"]) else 0.0) + (
                w["S"] if not math.isnan(w["S"]) else 0.0
            )
            if seconds > 0:
                dwell.append((int(ev), seconds))
        elif kind in ("G10", "G11"):
            pass  # firmware retraction: E only, never extrusion along a path
        elif kind in ("M104", "M109"):
            if not math.isnan(w["S"]):
                if w["S"] + 273.15 > params.ambient_temperature:
                    st.nozzle = w["S"] + 273.15
                    nozzle_events.append((int(ev), st.nozzle))
                    report.nozzle_temperatures.append(w["S"])
        elif kind in ("M140", "M190"):
            if not math.isnan(w["S"]):
                st.plate = w["S"] + 273.15
                report.plate_temperatures.append(w["S"])
        elif kind in ("M106", "M107"):
            if kind == "M107":
                st.fan = 0.0
            else:
                s = 255.0 if math.isnan(w["S"]) else w["S"]
                st.fan = min(max(s / 255.0 if s > 1.0 else s, 0.0), 1.0)
            report.fan_commands += 1
            report.fan_max = max(report.fan_max, st.fan)
            fan_events.append((int(ev), st.fan))
        elif kind == "M204":
            for key in ("P", "S"):
                if not math.isnan(w[key]) and w[key] > 0:
                    accel["print"] = w[key]
            if not math.isnan(w["T"]) and w["T"] > 0:
                accel["travel"] = w["T"]
        elif kind == "M201":
            vals = [w[ch] for ch in "XY" if not math.isnan(w[ch]) and w[ch] > 0]
            if vals:
                accel["print"] = min(accel["print"], min(vals))
                accel["travel"] = min(accel["travel"], min(vals))
        elif kind == "M205":
            vals = [w[ch] for ch in "XY" if not math.isnan(w[ch]) and w[ch] > 0]
            if vals:
                jerk = min(vals)
    if not chunks:
        raise GcodeError(name, "no moves (G0/G1/G2/G3) in the file")
    mv = {key: np.concatenate([c[key] for c in chunks]) for key in chunks[0]}

    # ---- arcs into chords
    report.arcs = int(mv["arc"].sum())
    if report.arcs:
        mv = _expand_arcs(mv, lines, params.arc_tolerance / MM, name, buf, tok)

    start, end = mv["start"], mv["end"]
    if np.abs(end).max() > MAX_COORDINATE_MM:
        i = int(np.argmax(np.abs(end).max(axis=1) > MAX_COORDINATE_MM))
        ln = int(mv["line"][i])
        raise GcodeError(
            name,
            f"coordinate beyond {MAX_COORDINATE_MM:g} mm: wrong units?",
            ln + 1,
            _line_text(buf, tok.line_start, tok.line_end, ln),
        )
    seg = end - start
    length = np.linalg.norm(seg, axis=1)
    de = mv["de"]
    extruding = (de > 0) & (length > 0)
    if not extruding.any():
        raise GcodeError(name, "no extrusion: no move adds material (net positive E with motion)")

    # ---- volume
    if report.volumetric:
        volume_mm3 = np.where(extruding, de, 0.0)
        report.filament_diameter_source = "E is volume (UltiGCode)"
    else:
        if params.filament_diameter is not None:
            d = params.filament_diameter / MM
            report.filament_diameter_source = "parameter"
        elif "filament_diameter" in settings:
            d = float(settings["filament_diameter"].split(",")[0])
            report.filament_diameter_source = "file settings"
        else:
            d = params.default_filament_diameter / MM
            report.filament_diameter_source = "default (not in file)"
            report.warnings.append(f"filament diameter not found in the file; using {d:g} mm")
        report.filament_diameter = d
        volume_mm3 = np.where(extruding, de * math.pi * (d / 2) ** 2, 0.0)

    # ---- feed and time
    feed = mv["feed"]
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
        t_acc = _trapezoid_times(
            seg, length, feed, np.where(extruding, accel["print"], accel["travel"]), jerk
        )
    else:
        t_acc = np.full(len(length), np.nan)
    # dwells: zero-length pauses inserted before the move that follows them
    dwell_time = np.zeros(len(length))
    if dwell:
        dl = np.array([d[0] for d in dwell])
        ds = np.array([d[1] for d in dwell])
        at = np.minimum(np.searchsorted(mv["line"], dl), len(length) - 1)
        np.add.at(dwell_time, at, ds)
    report.time_feedrate = float(t_feed.sum() + dwell_time.sum())
    report.time_acceleration = float(t_acc.sum() + dwell_time.sum())
    duration = (t_acc if params.timing == "acceleration" else t_feed) + dwell_time
    report.header_time = _header_time(settings)

    # ---- layers from the Z of extrusion moves
    layer, layer_height, spiral, sequential = _layers(
        end[:, 2], start[:, 2], extruding, length, settings
    )
    report.spiral, report.sequential = spiral, sequential

    # ---- per-move temperatures, fan, features
    nozzle = _events_to_moves(nozzle_events, mv["line"], np.nan)
    fan = _events_to_moves(fan_events, mv["line"], 0.0)
    feature_names, feature = _features(buf, tok, mv["line"])

    report.moves = len(length)
    report.extrusion_moves = int(extruding.sum())
    cols = [np.concatenate([start[extruding, i], end[extruding, i]]) for i in range(3)]
    report.extents_mm = np.array([[c.min() for c in cols], [c.max() for c in cols]])
    _check_cut_off(report, code, mv["line"], extruding, tok.n_lines)

    # ---- one continuous polyline: where a move does not start at the last end (G28 homing)
    # a zero-time travel joins them
    jump = np.flatnonzero(np.any(start[1:] != end[:-1], axis=1)) + 1
    if len(jump):

        def join(values, fill):
            return np.insert(values, jump, fill, axis=0)

        end = join(end, start[jump])
        duration = join(duration, 0.0)
        feed = join(feed, feed[jump])
        volume_mm3 = join(volume_mm3, 0.0)
        layer = join(layer, 0)
        nozzle = join(nozzle, np.nan)
        fan = join(fan, fan[jump])
        feature = join(feature, -1)
    vertices = np.concatenate([start[:1], end]) * MM
    time = np.concatenate([[0.0], np.cumsum(duration)])
    warnings = tuple(report.warnings)
    metadata = {
        "flavor": report.flavor,
        "filament_diameter_mm": report.filament_diameter,
        "header_time_s": report.header_time if report.header_time is not None else -1.0,
        "time_feedrate_s": report.time_feedrate,
        "time_acceleration_s": report.time_acceleration,
        "plate_temperature_K": plate_print if plate_print == plate_print else -1.0,
        "fan_max": report.fan_max,
    }
    tp = Toolpath(
        vertices=vertices,
        time=time,
        feed_rate=feed * MM,
        volume=volume_mm3 * MM**3,
        layer=layer,
        layer_height=layer_height * MM,
        deposition_temperature=nozzle,
        feature=feature,
        feature_names=feature_names,
        source=Path(name).name if name != "<stream>" else name,
        warnings=warnings,
        metadata=metadata,
        fan=fan,
    )
    return tp, report


def _command_counts(code: np.ndarray) -> Counter:
    """Counter of command words ('G1', 'M104', ...) from codes letter * 100000 + 10 * number."""
    values, counts = np.unique(code, return_counts=True)
    out: Counter = Counter()
    for v, c in zip(values.tolist(), counts.tolist(), strict=True):
        letter, tenths = divmod(v, 100000)
        if tenths == _INVALID_NUMBER:
            out[f"{chr(letter)}<number out of range>"] += c
            continue
        number = tenths // 10 if tenths % 10 == 0 else tenths / 10
        out[f"{chr(letter)}{number}"] += c
    return out


def _moves(idx, st: _State, lines: _Lines, X, Y, Z, E, F, e_rel_with_g91) -> dict[str, np.ndarray]:
    """Moves on lines ``idx`` (same modal state), updating ``st``."""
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
        e_log = _ffill(ev, st.e_logical)
        de = np.diff(np.concatenate([[st.e_logical], e_log])) * st.scale
        st.e_logical = float(e_log[-1])
    else:
        de = np.nan_to_num(ev) * st.scale
        st.e_logical += float(np.nansum(ev))  # the position G90/M82 continue from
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


def _expand_arcs(
    mv: dict, lines: _Lines, tol_mm: float, name: str, buf: bytes, tok: _Tokens
) -> dict:
    """Replace each G2/G3 move by chords within ``tol_mm`` of the arc."""
    arc = mv["arc"]
    a_idx = np.flatnonzero(arc)
    s, e = mv["start"][a_idx], mv["end"][a_idx]
    cw = mv["cw"][a_idx]
    a_line, a_scale = mv["line"][a_idx], mv["scale"][a_idx]
    i_ = np.nan_to_num(lines.words["I"][a_line]) * a_scale
    j_ = np.nan_to_num(lines.words["J"][a_line]) * a_scale
    r_ = lines.words["R"][a_line] * a_scale
    # centre from I/J, or from R (positive: the shorter arc)
    centre = s[:, :2] + np.stack([i_, j_], axis=1)
    use_r = ~np.isnan(r_) & (i_ == 0) & (j_ == 0)
    if use_r.any():
        d = e[use_r, :2] - s[use_r, :2]
        q = np.linalg.norm(d, axis=1)
        r = r_[use_r]
        if np.any(q > 2 * np.abs(r) + 1e-9) or np.any(q == 0):
            k = int(a_idx[use_r][np.argmax((q > 2 * np.abs(r) + 1e-9) | (q == 0))])
            ln = int(mv["line"][k])
            raise GcodeError(
                name,
                "arc radius too small for its end points",
                ln + 1,
                _line_text(buf, tok.line_start, tok.line_end, ln),
            )
        h = np.sqrt(np.maximum(r**2 - (q / 2) ** 2, 0.0))
        mid = s[use_r, :2] + d / 2
        perp = np.stack([-d[:, 1], d[:, 0]], axis=1) / q[:, None]
        # G2 (cw) with R > 0 turns right: centre to the right of the chord
        side = np.where(cw[use_r], -1.0, 1.0) * np.sign(r)
        centre[use_r] = mid + (side * h)[:, None] * perp
    rs = np.linalg.norm(s[:, :2] - centre, axis=1)
    a0 = np.arctan2(s[:, 1] - centre[:, 1], s[:, 0] - centre[:, 0])
    a1 = np.arctan2(e[:, 1] - centre[:, 1], e[:, 0] - centre[:, 0])
    sweep = a1 - a0
    sweep = np.where(cw, -np.mod(-sweep, 2 * np.pi), np.mod(sweep, 2 * np.pi))
    full = np.isclose(np.abs(sweep), 0.0, atol=1e-12) & (~use_r)
    sweep = np.where(full, np.where(cw, -2 * np.pi, 2 * np.pi), sweep)
    with np.errstate(invalid="ignore", divide="ignore"):
        step = 2 * np.arccos(np.clip(1 - tol_mm / np.maximum(rs, 1e-12), -1.0, 1.0))
    n_chords = np.maximum(1, np.ceil(np.abs(sweep) / np.where(step > 0, step, np.pi))).astype(
        np.int64
    )
    n_chords = np.minimum(n_chords, 10000)

    counts = np.ones(len(arc), np.int64)
    counts[a_idx] = n_chords
    out = {k: np.repeat(v, counts, axis=0) for k, v in mv.items()}
    # positions of the chord end points
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rep_arc = np.repeat(np.arange(len(a_idx)), n_chords)
    k_in = np.arange(len(rep_arc)) - np.repeat(
        np.concatenate([[0], np.cumsum(n_chords)[:-1]]), n_chords
    )
    frac_end = (k_in + 1) / n_chords[rep_arc]
    frac_start = k_in / n_chords[rep_arc]
    ang_e = a0[rep_arc] + sweep[rep_arc] * frac_end
    ang_s = a0[rep_arc] + sweep[rep_arc] * frac_start
    c = centre[rep_arc]
    r = rs[rep_arc]
    z0, z1 = s[rep_arc, 2], e[rep_arc, 2]
    pe = np.stack(
        [c[:, 0] + r * np.cos(ang_e), c[:, 1] + r * np.sin(ang_e), z0 + (z1 - z0) * frac_end],
        axis=1,
    )
    ps = np.stack(
        [c[:, 0] + r * np.cos(ang_s), c[:, 1] + r * np.sin(ang_s), z0 + (z1 - z0) * frac_start],
        axis=1,
    )
    last = frac_end == 1.0
    pe[last] = e[rep_arc[last]]  # land exactly on the commanded end point
    ps[k_in == 0] = s[rep_arc[k_in == 0]]
    rows = first[a_idx][rep_arc] + k_in
    out["start"][rows] = ps
    out["end"][rows] = pe
    out["de"][rows] = mv["de"][a_idx][rep_arc] / n_chords[rep_arc]
    out["arc"][:] = False
    return out


def _trapezoid_times(seg, length, feed, accel, jerk) -> np.ndarray:
    """Move times with trapezoidal speed profiles (mm, mm/s, mm/s^2).

    Junction speed between two moves: the slower move's speed scaled by how straight the
    junction is, at least the jerk speed; a first approximation of a firmware planner.
    """
    sx, sy, sz = seg[:, 0], seg[:, 1], seg[:, 2]
    dot = sx[:-1] * sx[1:] + sy[:-1] * sy[1:] + sz[:-1] * sz[1:]
    norm = length[:-1] * length[1:]
    cos = np.divide(dot, norm, out=np.zeros_like(dot), where=norm > 0)
    v_pair = np.minimum(feed[:-1], feed[1:])
    v_junction = np.maximum(np.minimum(v_pair, jerk), v_pair * np.clip(cos, 0.0, 1.0))
    v_in = np.concatenate([[0.0], v_junction])
    v_out = np.concatenate([v_junction, [0.0]])
    v_in = np.minimum(v_in, feed)
    v_out = np.minimum(v_out, feed)
    a = np.maximum(accel, 1e-9)
    d_acc = (feed**2 - v_in**2) / (2 * a)
    d_dec = (feed**2 - v_out**2) / (2 * a)
    cruise = length - d_acc - d_dec
    t_full = (feed - v_in) / a + (feed - v_out) / a + np.maximum(cruise, 0) / feed
    v_peak = np.sqrt(np.maximum((2 * a * length + v_in**2 + v_out**2) / 2, 0.0))
    v_peak = np.maximum(v_peak, np.maximum(v_in, v_out))
    t_short = np.maximum(v_peak - v_in, 0) / a + np.maximum(v_peak - v_out, 0) / a
    t = np.where(cruise >= 0, t_full, t_short)
    return np.where(length > 0, t, 0.0)


def _header_time(settings: dict[str, str]) -> float | None:
    if "prusa_time" in settings:
        return _parse_duration(settings["prusa_time"])
    if "cura_time" in settings:
        return float(settings["cura_time"])
    if "kiss_time" in settings:
        return float(settings["kiss_time"]) * 60
    return None


def _layers(z_end, z_start, extruding, length, settings):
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
    buf: bytes, tok: _Tokens, move_line: np.ndarray
) -> tuple[tuple[str, ...], np.ndarray]:
    tags = [
        (m.start(), m.group(1).decode("utf-8", "replace").strip())
        for m in re.finditer(rb";\s*(?:TYPE|FEATURE):\s*([^\r\n]*)", buf)
    ]
    if not tags:
        return (), np.full(len(move_line), -1, np.int16)
    pos = np.array([t[0] for t in tags])
    tag_line = np.searchsorted(tok.line_end, pos)
    names = sorted({t[1] for t in tags})
    codes = np.array([names.index(t[1]) for t in tags], np.int16)
    k = np.searchsorted(tag_line, move_line, side="right") - 1
    return tuple(names), np.where(k >= 0, codes[np.maximum(k, 0)], -1).astype(np.int16)


def _check_cut_off(report: ReadReport, code, move_line, extruding, n_lines) -> None:
    """Warn when the file ends during printing (no end code after the last extrusion)."""
    last_ext = int(move_line[np.flatnonzero(extruding)[-1]])
    after = code[last_ext + 1 :]
    end_words = np.array(
        [
            ord("M") * 100000 + 840,
            ord("M") * 100000 + 1040,
            ord("M") * 100000 + 1400,
            ord("M") * 100000 + 1070,
            ord("G") * 100000 + 280,
            ord("G") * 100000 + 910,
            ord("G") * 100000 + 100,
        ]
    )
    moves_after = np.isin(after, [ord("G") * 100000, ord("G") * 100000 + 10]).sum()
    if not np.isin(after, end_words).any() and moves_after == 0:
        report.warnings.append(
            f"the file ends right after an extrusion (line {last_ext + 1} of {n_lines}): "
            "print cut off mid-way?"
        )
