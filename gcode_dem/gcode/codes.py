"""Commands: the command word of every line as one integer code, and the words' values
in a (line, letter) table.

A code is ``letter * 100000 + 10 * number`` (``G1`` -> ``ord("G") * 100000 + 10``,
``G29.1`` -> ``+ 291``); numbers outside 0..9999.9 share one bucket.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np

from .tokens import Tokens

#: Words whose values the reader keeps (T: M104 T<n>).
AXES = "XYZEFIJRSPT"
_INVALID_NUMBER = 99999  # tenths: command numbers of 10000 and more, or negative
_LETTER_SCALE = 100000


def code_of(word: str) -> int:
    """The code of a command word such as ``"M104"``."""
    return ord(word[0]) * _LETTER_SCALE + round(float(word[1:]) * 10)


def codes_of(words: str) -> np.ndarray:
    """Codes of space-separated command words."""
    return np.array([code_of(w) for w in words.split()], np.int64)


def line_codes(letter: np.ndarray, number: np.ndarray) -> np.ndarray:
    """Code of each line's command (-1 where it has none)."""
    with np.errstate(over="ignore", invalid="ignore"):  # (huge numbers: the bucket below)
        tenths = np.round(np.nan_to_num(number) * 10)
    tenths = np.where((tenths >= 0) & (tenths < _INVALID_NUMBER), tenths, _INVALID_NUMBER)
    return np.where(
        letter > 0, letter.astype(np.int64) * _LETTER_SCALE + tenths.astype(np.int64), -1
    )


#: The moves.
MOVE_CODES = codes_of("G0 G1 G2 G3")
#: Commands that change the reader's state (and T, any tool change), by code.
STATE_COMMANDS: dict[int, str] = {
    code_of(w): w
    for w in "G4 G10 G11 G20 G21 G28 G90 G91 G92 M82 M83 M104 M109 M140 M190 M106 M107 "
    "M201 M203 M204 M205".split()
}
STATE_CODES = np.array(list(STATE_COMMANDS), np.int64)
#: Commands of a print's end code (motors off, heaters off, fan off, home, relative, retract).
END_CODES = codes_of("M84 M104 M140 M107 G28 G91 G10")


def command_counts(code: np.ndarray) -> Counter:
    """Counter of command words ('G1', 'M104', ...) of line codes."""
    values, counts = np.unique(code, return_counts=True)
    out: Counter = Counter()
    for v, c in zip(values.tolist(), counts.tolist(), strict=True):
        letter, tenths = divmod(v, _LETTER_SCALE)
        if tenths == _INVALID_NUMBER:
            out[f"{chr(letter)}<number out of range>"] += c
            continue
        number = tenths // 10 if tenths % 10 == 0 else tenths / 10
        out[f"{chr(letter)}{number}"] += c
    return out


@dataclass
class Lines:
    """Per-line command and word values."""

    letter: np.ndarray  # (n,) uint8 command letter (G, M, T) or 0
    number: np.ndarray  # (n,) float command number
    words: dict[str, np.ndarray]  # letter -> (n,) float, NaN when absent
    present: dict[str, np.ndarray]  # letter -> (n,) bool, word present (with or without value)
    name_lines: np.ndarray  # lines starting with a name (macro), not a command word
    code: np.ndarray  # (n,) command code (:func:`line_codes`), -1 without a command
    is_move: np.ndarray  # (n,) bool: G0-G3
    is_state: np.ndarray  # (n,) bool: a command of STATE_COMMANDS or a tool change (T)
    has_words: np.ndarray  # (n,) bool: any word at all (a command or not)


def commands(tok: Tokens) -> Lines:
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
    column[np.frombuffer(AXES.encode(), np.uint8)] = np.arange(len(AXES))
    col = column[tok.letter]
    sel = (col >= 0) & ~is_cmd_tok
    table = np.full((n, len(AXES)), np.nan)
    seen = np.zeros((n, len(AXES)), bool)
    table[tok.line[sel], col[sel]] = tok.value[sel]  # a repeated word: the last one wins
    seen[tok.line[sel], col[sel]] = True
    words = {ch: table[:, i] for i, ch in enumerate(AXES)}
    present = {ch: seen[:, i] for i, ch in enumerate(AXES)}
    code = line_codes(letter, number)
    is_move = np.isin(code, MOVE_CODES)
    is_state = np.isin(code, STATE_CODES) | (letter == ord("T"))
    has_words = np.zeros(n, bool)
    has_words[tok.line] = True
    return Lines(letter, number, words, present, name_lines, code, is_move, is_state, has_words)
