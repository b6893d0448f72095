"""Fuzzing the G-code reader with atheris (libFuzzer): `make fuzz` (not part of `make test`).

Each input is turned into a G-code text one of two ways, chosen by its first byte:

* raw: the bytes as they are;
* mutated: a window of up to 300 lines of one of the real slicer files (``../shared/gcode``
  or $GCODE_DEM_CORPUS; the samples otherwise) with a dozen mutations drawn from the input:
  lines dropped, duplicated, swapped or truncated, digits flipped, numbers made huge, tiny,
  negative, NaN or infinite, words unknown to the reader, random bytes spliced in.

The text goes through ``read_gcode`` and, when it reads and is small (5,000 elements),
``build_model``.
Allowed outcomes: a toolpath, or a :class:`GcodeDemError` whose message starts with the
file's name (and, when it is about a line, ``name:LINE:``). Anything else is a finding:
libFuzzer stops and writes the input to ``crash-*`` (``-timeout=5`` makes a hang over 5 s
one too). Run: ``python fuzz/fuzz_reader.py CORPUS_DIR -runs=100000 -timeout=5``.
What it found is replayed by ``tests/test_fuzz_findings.py`` (``tests/data/fuzz``).
"""

from __future__ import annotations

import io
import os
import re
import sys
from pathlib import Path

import atheris

with atheris.instrument_imports():
    import gcode_dem as gd
    from gcode_dem.elements import place_elements
    from gcode_dem.errors import GcodeDemError

ROOT = Path(__file__).resolve().parents[1]
CORPUS = Path(os.environ.get("GCODE_DEM_CORPUS", ROOT.parent / "shared" / "gcode"))
FILES = sorted(CORPUS.glob("*.gcode")) or sorted((ROOT / "samples").glob("*.gcode"))
SOURCES = [p.read_bytes().splitlines(keepends=True) for p in FILES]
NAME = "<stream>"
ERROR = re.compile(rf"^{re.escape(NAME)}(:\d+)?: ")
WINDOW = 300
WORDS = [
    b"G1",
    b"G0",
    b"G2",
    b"G3",
    b"G92",
    b"M104",
    b"M140",
    b"M106",
    b"G28",
    b"G91",
    b"M83",
    b"X",
    b"Y",
    b"Z",
    b"E",
    b"F",
    b"I",
    b"J",
    b"R",
    b"S",
    b"Q7",
    b"@@",
    b"(x",
    b";",
    b"*",
]
NUMBERS = [
    b"nan",
    b"inf",
    b"-inf",
    b"1e308",
    b"1e-308",
    b"-0",
    b"0",
    b"99999999999",
    b"-99999",
    b"1e9",
    b"0.000001",
    b".",
    b"-",
    b"+.e",
    b"12.34.56",
]


def mutate(fdp: atheris.FuzzedDataProvider) -> bytes:
    lines = SOURCES[fdp.ConsumeIntInRange(0, len(SOURCES) - 1)]
    start = fdp.ConsumeIntInRange(0, max(0, len(lines) - 1))
    window = list(lines[start : start + fdp.ConsumeIntInRange(1, WINDOW)])
    for _ in range(fdp.ConsumeIntInRange(0, 12)):
        if not window:
            break
        k = fdp.ConsumeIntInRange(0, len(window) - 1)
        op = fdp.ConsumeIntInRange(0, 8)
        line = window[k]
        if op == 0:
            del window[k]
        elif op == 1:
            window.insert(k, line)
        elif op == 2:
            j = fdp.ConsumeIntInRange(0, len(window) - 1)
            window[k], window[j] = window[j], window[k]
        elif op == 3:
            window[k] = line[: fdp.ConsumeIntInRange(0, len(line))]
        elif op == 4:  # flip a digit
            digits = [i for i, c in enumerate(line) if 48 <= c <= 57]
            if digits:
                i = digits[fdp.ConsumeIntInRange(0, len(digits) - 1)]
                window[k] = line[:i] + bytes([48 + fdp.ConsumeIntInRange(0, 9)]) + line[i + 1 :]
        elif op == 5:  # a number replaced by an extreme one
            window[k] = re.sub(
                rb"-?\d+\.?\d*", NUMBERS[fdp.ConsumeIntInRange(0, len(NUMBERS) - 1)], line, count=1
            )
        elif op == 6:  # a word the reader may not know, or one in the wrong place
            i = fdp.ConsumeIntInRange(0, len(line))
            window[k] = line[:i] + b" " + WORDS[fdp.ConsumeIntInRange(0, len(WORDS) - 1)] + line[i:]
        elif op == 7:  # random bytes spliced in
            i = fdp.ConsumeIntInRange(0, len(line))
            window[k] = line[:i] + fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 8)) + line[i:]
        else:  # the window's end cut mid-line
            window[-1] = window[-1][: fdp.ConsumeIntInRange(0, len(window[-1]))]
    return b"".join(window)


def one_input(data: bytes) -> None:
    fdp = atheris.FuzzedDataProvider(data)
    text = fdp.ConsumeBytes(fdp.remaining_bytes()) if fdp.ConsumeBool() else mutate(fdp)
    try:
        tp = gd.read_gcode(io.BytesIO(text))
        if tp.n_moves <= 400 and len(place_elements(tp)) <= 5000:
            gd.build_model(tp)
    except GcodeDemError as exc:
        message = str(exc)
        if not ERROR.match(message):
            raise AssertionError(f"error does not name the file (and line): {message!r}") from exc
        if "\n" in message.strip():
            raise AssertionError(f"error is not one line: {message!r}") from exc


if __name__ == "__main__":
    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()
