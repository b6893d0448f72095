"""Rewriting a G-code file: new ``F`` words, new ``S`` values of fan and nozzle commands,
inserted command lines and a comment header; every other byte is the input's.

:func:`scan` gives what deciding the edits needs of every line (its command, ``F`` and
``S`` words); :func:`apply` writes an :class:`Edits` into the text. What to change is the
optimizer's business (:mod:`gcode_dem.optimize`), not this module's.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from .codes import commands
from .tokens import tokenise

#: Lines are scanned in pieces of about this many bytes (the tokeniser's arrays are some
#: 20 bytes per byte of text).
PIECE_BYTES = 2 << 20

_F_WORD = re.compile(rb"([Ff])(\s*)([-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+))")
_S_WORD = re.compile(rb"([Ss])(\s*)([-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+))")


@dataclass(frozen=True)
class Scan:
    """Every line's byte range, command code (:mod:`.codes`, -1 without a command),
    ``F``, ``S`` and ``P`` words as written (NaN where absent) and whether it has an X, Y,
    Z or E word, shape (n_lines,) each."""

    start: np.ndarray
    end: np.ndarray
    code: np.ndarray
    F: np.ndarray
    S: np.ndarray
    P: np.ndarray
    axes: np.ndarray
    newline: bytes

    @property
    def n_lines(self) -> int:
        return len(self.start)


def scan(buf: bytes, name: str = "<stream>") -> Scan:
    """The lines of ``buf`` (as the reader numbers them)."""
    parts: dict[str, list[np.ndarray]] = {
        k: [] for k in ("start", "end", "code", "F", "S", "P", "axes")
    }
    start = 0
    while start < len(buf):
        end = buf.rfind(b"\n", start, start + PIECE_BYTES) + 1
        if end <= start or start + PIECE_BYTES >= len(buf):
            cut = buf.find(b"\n", start + PIECE_BYTES)
            end = len(buf) if cut < 0 or start + PIECE_BYTES >= len(buf) else cut + 1
        tok = tokenise(buf[start:end], name)
        lines = commands(tok)
        parts["start"].append(tok.line_start + start)
        parts["end"].append(tok.line_end + start)
        parts["code"].append(lines.code)
        parts["F"].append(lines.words["F"])
        parts["S"].append(lines.words["S"])
        parts["P"].append(lines.words["P"])
        parts["axes"].append(np.logical_or.reduce([lines.present[c] for c in "XYZE"]))
        start = end
    first = buf[: buf.find(b"\n") + 1]
    newline = b"\r\n" if first.endswith(b"\r\n") else b"\n"
    return Scan(**{k: np.concatenate(v) for k, v in parts.items()}, newline=newline)


@dataclass
class Edits:
    """What to change in a file; lines are 0-based as the reader counts them.

    ``feed``: line -> the F value (as the file writes it, mm/min) to give that move line,
    replacing its F word or appended to it. ``s_value``: line -> the new S value of a fan
    or nozzle command. ``before``: line -> command lines inserted before that line
    (``len(lines)``: at the end). ``header``: comment lines put at the top.
    """

    feed: dict[int, float] = field(default_factory=dict)
    s_value: dict[int, float] = field(default_factory=dict)
    before: dict[int, list[str]] = field(default_factory=dict)
    header: list[str] = field(default_factory=list)

    def insert(self, line: int, command: str) -> None:
        self.before.setdefault(line, []).append(command)


def format_number(value: float, decimals: int = 1) -> str:
    """``1494.0`` -> ``"1494"``, ``1494.25`` -> ``"1494.2"`` (no exponent, no trailing 0)."""
    text = f"{value:.{decimals}f}"
    return text.rstrip("0").rstrip(".") if "." in text else text


def apply(buf: bytes, lines: Scan, edits: Edits) -> bytes:
    """``buf`` with ``edits`` made."""
    nl = lines.newline
    out: list[bytes] = [b"".join(f"; {h}".encode() + nl for h in edits.header)]
    changed = sorted(set(edits.feed) | set(edits.s_value) | set(edits.before))
    pos = 0
    n = lines.n_lines
    for ln in changed:
        at = int(lines.start[ln]) if ln < n else len(buf)
        out.append(buf[pos:at])
        if ln in edits.before:
            if ln >= n and at > 0 and not buf.endswith(b"\n"):
                out.append(nl)
            out.append(b"".join(c.encode() + nl for c in edits.before[ln]))
        pos = at
        if ln < n and (ln in edits.feed or ln in edits.s_value):
            end = int(lines.end[ln])
            text = buf[at:end]
            if ln in edits.feed:
                text = _set_word(text, _F_WORD, b"F", format_number(edits.feed[ln]))
            if ln in edits.s_value:
                text = _set_word(text, _S_WORD, b"S", format_number(edits.s_value[ln], 2))
            out.append(text)
            pos = end
    out.append(buf[pos:])
    return b"".join(out)


def _code_end(text: bytes) -> int:
    """Where a line's words end: at a comment, a checksum, a carriage return or its end."""
    cut = len(text)
    for mark in (b";", b"(", b"*", b"\r"):
        i = text.find(mark)
        if 0 <= i < cut:
            cut = i
    return cut


def _set_word(text: bytes, pattern: re.Pattern, letter: bytes, value: str) -> bytes:
    """``text`` with its word of ``letter`` set to ``value`` (appended if absent); a
    checksum (``*nn``) is recomputed."""
    code_end = _code_end(text)
    head, tail = text[:code_end], text[code_end:]
    match = None
    for m in pattern.finditer(head):
        match = m  # (a repeated word: the last one counts, as in the reader)
    if match is not None:
        head = head[: match.start(3)] + value.encode() + head[match.end(3) :]
    else:
        stripped = head.rstrip(b" \t")
        head = stripped + b" " + letter + value.encode() + head[len(stripped) :]
    if tail.startswith(b"*"):
        digits = re.match(rb"\*[0-9]*", tail).end()
        body = head.rstrip(b" \t")
        checksum = 0
        for byte in body:
            checksum ^= byte
        tail = b"*" + str(checksum).encode() + tail[digits:]
        head = body
    return head + tail
