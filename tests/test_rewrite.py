"""Rewriting G-code text: F words set or added, S values set, lines inserted, a header;
every other byte kept (examples, and a property over random files and edits)."""

from __future__ import annotations

import re

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcode_dem.gcode import read_gcode
from gcode_dem.gcode import rewrite as rw


def _edit(text: bytes, **edits) -> bytes:  # noqa: ANN003
    return rw.apply(text, rw.scan(text), rw.Edits(**edits))


def test_f_words_replaced_appended_and_case_and_comments_kept():
    text = b"G1 X1 Y1 F1800 ; travel\nG1 X2 Y2 E0.5\ng1 x3 f600 (slow)\nG1 F1200\n"
    out = _edit(text, feed={0: 900.0, 1: 1494.25, 2: 300.0, 3: 2400.0})
    assert out == (b"G1 X1 Y1 F900 ; travel\nG1 X2 Y2 E0.5 F1494.2\ng1 x3 f300 (slow)\nG1 F2400\n")


def test_checksums_are_recomputed():
    line = b"N12 G1 X3 Y4 F600"
    checksum = 0
    for byte in line:
        checksum ^= byte
    text = line + b"*" + str(checksum).encode() + b"\n"
    out = _edit(text, feed={0: 1200.0})
    body, _, star = out.rstrip(b"\n").partition(b"*")
    expected = 0
    for byte in body:
        expected ^= byte
    assert body == b"N12 G1 X3 Y4 F1200" and int(star) == expected


def test_crlf_inserted_lines_header_and_end():
    text = b"M106 S128\r\nG1 X1 E1\r\nG1 X2 E2"  # (no newline at the end)
    out = _edit(
        text,
        s_value={0: 255.0},
        before={1: ["G4 P500"], 3: ["M107"]},
        header=["made by a test"],
    )
    assert out == b"; made by a test\r\nM106 S255\r\nG4 P500\r\nG1 X1 E1\r\nG1 X2 E2\r\nM107\r\n"


def test_scan_reads_words_as_the_reader_numbers_lines():
    text = b"; c\nG1 X1 F3000\nM104 S210 ; hot\n\nG4 P200\n"
    lines = rw.scan(text)
    assert lines.n_lines == 5
    assert lines.F[1] == 3000 and np.isnan(lines.F[2])
    assert lines.S[2] == 210
    assert list(lines.axes) == [False, True, False, False, False]


_MOVE = st.tuples(
    st.floats(0, 50, allow_nan=False).map(lambda v: round(v, 3)),
    st.floats(0, 50, allow_nan=False).map(lambda v: round(v, 3)),
    st.sampled_from([None, 600, 1800, 3000]),
    st.sampled_from(["", " ; note", " (c)"]),
)


@settings(max_examples=60, deadline=None)
@given(
    moves=st.lists(_MOVE, min_size=2, max_size=30),
    picks=st.lists(st.tuples(st.integers(0, 40), st.floats(60, 12000)), max_size=10),
    inserts=st.lists(st.integers(0, 45), max_size=5),
)
def test_only_edited_lines_change(moves, picks, inserts):
    body = ["G21", "G90", "M83", "M109 S210", "G1 Z0.2 X60 Y60"]
    e = 0.0
    for x, y, f, comment in moves:
        e = 0.05
        body.append(f"G1 X{x} Y{y} E{e}" + (f" F{f}" if f else "") + comment)
    text = ("\n".join(body) + "\n").encode()
    n = len(body)
    feed = {k % n: round(v, 1) for k, v in picks if body[k % n].startswith("G1")}
    before = {k % (n + 1): ["M106 S255"] for k in inserts}
    out = rw.apply(text, rw.scan(text), rw.Edits(feed=feed, before=before)).decode()
    lines = out.splitlines()
    kept = []
    for line in lines:
        if line == "M106 S255":
            continue
        kept.append(line)
    assert len(kept) == n
    for k, (old, new) in enumerate(zip(body, kept, strict=True)):
        strip = re.sub(r" ?F[0-9.]+", "", old)
        if k in feed:
            assert re.sub(r" ?F[0-9.]+", "", new) == strip
            assert re.search(r"F([0-9.]+)", new.split(";")[0].split("(")[0]).group(1) == (
                rw.format_number(feed[k])
            )
        else:
            assert new == old
    assert out.count("M106 S255") == sum(len(v) for v in before.values())
    # and the reader reads the edited file: every move at the F in force on its line
    tp = read_gcode(_stream(out))
    in_force, f = {}, None
    for k, line in enumerate(lines):
        m = re.search(r"F([0-9.]+)", line.split(";")[0].split("(")[0])
        f = float(m.group(1)) if m else f
        in_force[k] = f
    for k in np.flatnonzero(tp.line >= 0):
        if in_force[int(tp.line[k])] is not None:
            assert abs(tp.feed_rate[k] * 60e3 - in_force[int(tp.line[k])]) < 1e-6


def _stream(text: str):  # noqa: ANN202
    import io

    s = io.BytesIO(text.encode())
    s.name = "edited.gcode"
    return s
