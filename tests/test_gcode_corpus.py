"""Every real slicer file of ../shared/gcode reads, and agrees with an independent reader."""

from __future__ import annotations

import re

import numpy as np
import pytest
from conftest import CORPUS
from conftest import CORPUS_FILES as FILES
from reference_reader import expected_elements

import gcode_dem as gd
from gcode_dem.elements import place_elements
from gcode_dem.gcode import read_gcode_report

pytestmark = pytest.mark.skipif(not FILES, reason="../shared/gcode not present")


def readme_levels() -> dict[str, int]:
    text = (CORPUS / "README.md").read_text()
    out = {}
    for m in re.finditer(r"\| `([^`]+\.gcode)` \|.*?(\d+) extrusion Z levels", text):
        out[m.group(1)] = int(m.group(2))
    return out


LEVELS = readme_levels() if FILES else {}


def test_readme_lists_every_file():
    assert {f.name for f in FILES} == set(LEVELS)


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name[:40])
def test_corpus_file(path):
    tp, report = read_gcode_report(path)
    el = place_elements(tp)
    # layer count as the corpus README counts extrusion Z levels
    assert tp.n_layers == LEVELS[path.name]
    # element count against the independent reader's extrusion length / layer height
    expected, levels, pts = expected_elements(str(path))
    assert levels == LEVELS[path.name]
    assert len(el) == pytest.approx(expected, rel=0.02)
    # centres inside the file's extrusion extents
    pts = np.array(pts) * 1e-3
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    tol = 1e-9
    assert np.all(el.position[:, :2] >= lo[:2] - tol) and np.all(el.position[:, :2] <= hi[:2] + tol)
    assert np.all(el.position[:, 2] > 0) and np.all(el.position[:, 2] < hi[2])
    assert np.all(np.diff(el.deposition_time) >= 0)
    assert np.all(el.volume > 0)
    # print time by feed rate and with acceleration against the slicer's estimate
    # (bench/print_times.py prints them side by side)
    if report.header_time:
        assert 0.6 < report.time_feedrate / report.header_time < 1.3
        assert 0.6 < report.time_acceleration / report.header_time < 1.3
        assert report.time_acceleration >= report.time_feedrate


def test_rectangle_gcode_reads_back_identically(tmp_path):
    tp = gd.paper_dataset(1)
    path = tmp_path / "d1.gcode"
    gd.write_gcode(tp, path)
    back = gd.read_gcode(path)
    m1, m2 = gd.build_model(tp), gd.build_model(back)
    assert len(m1.elements) == len(m2.elements) == 1500
    assert np.allclose(m1.elements.position, m2.elements.position, atol=1e-12)
    assert np.allclose(m1.deposition_time, m2.deposition_time, atol=1e-9)
    for attr in ("first", "second", "face_first", "face_second", "kind", "plate"):
        assert np.array_equal(getattr(m1.contacts, attr), getattr(m2.contacts, attr)), attr
    assert np.allclose(m1.network.capacity, m2.network.capacity, rtol=1e-6)
    assert m2.params.plate_temperature == pytest.approx(333.0)
    assert np.allclose(m2.deposition_temperature, 493.0)


def test_settings_found_as_a_full_regex_scan_finds_them():
    """The settings' byte-search gate skips only the patterns that cannot match: on every
    corpus file the same values as searching each pattern over the whole text."""
    from gcode_dem.gcode.reader import _SETTINGS, _settings, _settings_text

    found_any = 0
    for path in FILES:
        buf = path.read_bytes()
        text = _settings_text(buf)
        expected = {}
        for key, (_, pat) in _SETTINGS.items():
            if m := re.search(pat, text):
                expected[key] = m.group(1).decode("ascii", "replace").strip()
        assert _settings(buf) == expected, path.name
        found_any += bool(expected)
    assert found_any >= len(FILES) // 2  # (the corpus's slicers write their settings)
