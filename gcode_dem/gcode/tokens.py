"""The tokeniser: the whole file at once with numpy, words split into a letter and a
number; comments, ``N`` line numbers and ``*`` checksums removed."""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

_MAX_NUMBER_CHARS = 12  # longer numbers take the (slow, exact) Python path
_LETTERS = b"ABCDEFGHIJKLMNOPQRSTUVWXYZ"


@dataclass
class Tokens:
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


def tokenise(buf: bytes, name: str) -> Tokens:
    """Every word of ``buf``: its line, upper-case letter, number (NaN where it has none)
    and whether the number is malformed; names (letters glued together) apart."""
    width = _MAX_NUMBER_CHARS
    # padded so that windows after the last letter stay inside the array
    a = np.frombuffer(buf + b" " * (width + 2), np.uint8)
    size = len(buf)
    starts, ends, code_end, in_code = _lines(a, buf, size)
    letters, lline, name_line = _word_letters(a, buf, size, starts, ends, code_end, in_code)
    value, bad = _numbers(a, buf, letters, lline, code_end)
    n_lines = len(ends)
    letter_codes = a[letters] & 0xDF  # upper case
    return Tokens(
        lline.astype(np.int64), letter_codes, value, n_lines, starts, ends, bad, letters, name_line
    )


def _lines(a: np.ndarray, buf: bytes, size: int) -> tuple[np.ndarray, ...]:
    """Line starts and ends (byte offsets), where each line's code ends (its first ';' or
    '*'), and a mask of the bytes inside code."""
    nl = np.flatnonzero(a[:size] == 10)
    ends = nl if (size and buf[-1] == 10) else np.append(nl, size)
    starts = np.concatenate([[0], ends[:-1] + 1])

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
    return starts, ends, code_end, in_code


def _word_letters(
    a: np.ndarray,
    buf: bytes,
    size: int,
    starts: np.ndarray,
    ends: np.ndarray,
    code_end: np.ndarray,
    in_code: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Offsets and lines of the letters that start words, and the lines of names."""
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
    return letters, lline, name_line


def _numbers(
    a: np.ndarray, buf: bytes, letters: np.ndarray, lline: np.ndarray, code_end: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The number after each letter (NaN where none) and whether it is malformed."""
    width = _MAX_NUMBER_CHARS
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
    return value, bad
