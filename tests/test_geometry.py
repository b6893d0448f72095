"""Toolpath generator, element placement and contacts."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gcode_dem as gd
from gcode_dem.contacts import DOWN, FACES, UP
from gcode_dem.elements import place_elements

H = 0.0004


def block_contacts(layers, rows, columns):
    return (
        layers * (rows - 1) * columns
        + layers * rows * (columns - 1)
        + (layers - 1) * rows * columns
    )


sizes = st.tuples(st.integers(1, 5), st.integers(1, 7), st.integers(1, 7))


@settings(max_examples=60, deadline=None)
@given(sizes)
def test_block_elements_sit_on_the_grid(size):
    layers, rows, columns = size
    el = place_elements(gd.rectangle(layers, rows, columns))
    assert len(el) == layers * rows * columns
    idx = np.round(el.position / H - 0.5).astype(int)
    assert np.allclose(el.position, (idx + 0.5) * H, atol=1e-12)
    assert idx[:, 0].min() == 0 and idx[:, 0].max() == columns - 1
    assert idx[:, 1].min() == 0 and idx[:, 1].max() == rows - 1
    assert np.array_equal(idx[:, 2] + 1, el.layer)
    assert len(np.unique(idx, axis=0)) == len(el)  # every cell once
    assert np.allclose(el.volume, 4 / 3 * np.pi * (H / 2) ** 3, rtol=1e-9)
    assert np.all(np.diff(el.deposition_time) > 0)


@settings(max_examples=60, deadline=None)
@given(sizes)
def test_block_contacts_equal_the_formula(size):
    layers, rows, columns = size
    model = gd.build_model(gd.rectangle(layers, rows, columns))
    c = model.contacts
    assert len(c) == block_contacts(layers, rows, columns)
    assert c.plate.sum() == rows * columns
    pos = model.elements.position
    dist = np.linalg.norm(pos[c.second] - pos[c.first], axis=1)
    assert np.allclose(dist, H)  # only lattice neighbours
    # no face holds two contacts, and plate elements have no down contact
    slots = np.concatenate([c.first * 6 + c.face_first, c.second * 6 + c.face_second])
    assert len(np.unique(slots)) == len(slots)
    down = np.concatenate([c.first[c.face_first == DOWN], c.second[c.face_second == DOWN]])
    assert not c.plate[down].any()
    # vertical contacts are up/down, and every vertical neighbour pair is one
    vertical = np.abs(pos[c.second, 2] - pos[c.first, 2]) > H / 2
    assert np.all(c.face_first[vertical] == UP) and np.all(c.face_second[vertical] == DOWN)
    assert vertical.sum() == (layers - 1) * rows * columns
    assert len(FACES) == 6


def test_layer_lines_follow_the_paper():
    """Odd layers run along the rows direction (lines `rows` long), even layers across."""
    layers, rows, columns = 2, 25, 10
    el = place_elements(gd.rectangle(layers, rows, columns))
    for lay, line_len, axis in ((1, rows, 1), (2, columns, 0)):
        sel = el.layer == lay
        t = el.tangent[sel]
        pos = el.position[sel]
        # the first line: consecutive elements step along `axis`
        first_line = pos[:line_len]
        steps = np.diff(first_line, axis=0)
        assert np.allclose(np.abs(steps[:, axis]), H) and np.allclose(steps[:, 1 - axis], 0)
        assert np.allclose(np.abs(t[: line_len - 1, axis]), 1.0)


def test_each_layer_starts_above_where_the_last_ended():
    el = place_elements(gd.rectangle(4, 5, 3))
    for lay in range(2, 5):
        last = el.position[el.layer == lay - 1][-1]
        first = el.position[el.layer == lay][0]
        assert np.allclose(first - last, [0, 0, H])


def test_deposition_every_8_ms_within_a_layer():
    el = place_elements(gd.paper_dataset(1))
    for lay in range(1, 7):
        t = el.deposition_time[el.layer == lay]
        assert np.allclose(np.diff(t), H / 0.05, rtol=1e-9)
    # a layer change adds the nozzle's climb to the next start
    gaps = np.diff(el.deposition_time)
    assert gaps.max() < 3 * H / 0.05


def test_paper_dataset_sizes():
    for d, (lay, rows, cols) in gd.PAPER_DATASETS.items():
        tp = gd.paper_dataset(d)
        extent = np.ptp(place_elements(tp).position, axis=0) + H
        assert np.allclose(extent, [cols * H, rows * H, lay * H])
    with pytest.raises(gd.ParameterError):
        gd.paper_dataset(4)


@pytest.mark.parametrize("bad", [0, -1, 2.5, True])
def test_rectangle_rejects_bad_sizes(bad):
    with pytest.raises(gd.ParameterError):
        gd.rectangle(bad, 2, 2)


def test_gcode_writer_writes_every_move(tmp_path):
    tp = gd.rectangle(2, 3, 4)
    path = tmp_path / "part.gcode"
    gd.write_gcode(tp, path)
    lines = path.read_text().splitlines()
    moves = [ln for ln in lines if ln.startswith(("G0 ", "G1 "))]
    assert len(moves) == tp.n_moves + 1  # the first positioning move and each move
    extrusions = [ln for ln in moves if " E" in ln]
    assert len(extrusions) == int(tp.extruding.sum())
    # E is cumulative filament length of the extruded volume
    e_last = float(extrusions[-1].split(" E")[1].split()[0])
    area = np.pi * (1.75 / 2) ** 2
    assert e_last == pytest.approx(tp.volume.sum() * 1e9 / area, rel=1e-7)
    assert any(ln.startswith("M104 S219.85") for ln in lines)


def test_adjacent_real_roads_touch_across():
    """Two parallel 0.45 mm roads at 0.2 mm layers: every element touches the other road.

    Elements two apart along their own road are closer than the adjacent road's (0.4 mm
    against 0.45 mm) but in line behind the road neighbour; they must not take the side face.
    """
    import io
    import math

    area = 0.45 * 0.2  # mm^2 of bead
    e_per_mm = area / (math.pi * 0.875**2)
    text = (
        "G1 X0 Y0 Z0.2 F1200\n"
        f"G1 X4 E{4 * e_per_mm:.6f}\n"
        "G0 X0 Y0.45\n"
        f"G1 X4 E{8 * e_per_mm:.6f}\nM84\n"
    )
    model = gd.build_model(gd.read_gcode(io.BytesIO(text.encode())))
    c = model.contacts
    assert len(model.elements) == 40
    across = c.kind == 1  # intralayer: adjacent roads
    assert across.sum() == 20
    pos = model.elements.position
    assert np.allclose(np.abs(pos[c.second[across], 1] - pos[c.first[across], 1]), 0.45e-3)
    assert np.allclose(pos[c.second[across], 0], pos[c.first[across], 0])
    assert np.all(c.kind[~across] == 0) and (~across).sum() == 38  # road neighbours


def test_contacts_do_not_depend_on_how_the_candidates_are_cut(monkeypatch):
    """The candidate pairs are filtered a block at a time (the peak memory of big parts):
    a real slicer file's contacts are the same with blocks of 1,000 pairs as in one."""
    from conftest import CORPUS

    from gcode_dem import contacts
    from gcode_dem.elements import bead_width

    path = CORPUS / "prusa_cube20_lh0.4_abs_rect20.gcode"
    if not path.is_file():
        pytest.skip(f"{path} is not here")
    elements = place_elements(gd.read_gcode(path))
    width = bead_width(elements)
    runs = []
    for block in (1 << 40, 1000):
        monkeypatch.setattr(contacts, "PAIR_BLOCK", block)
        runs.append(contacts.find_contacts(elements, 0.25, width))
    one, cut = runs
    assert len(one.first) > 100_000
    for name in ("first", "second", "face_first", "face_second", "kind", "plate"):
        np.testing.assert_array_equal(getattr(one, name), getattr(cut, name))
