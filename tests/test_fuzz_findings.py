"""What the fuzzer (`make fuzz`, fuzz/fuzz_reader.py) found, replayed: each input reads to a
toolpath or fails with one line naming the file (and line), and a small model builds
without a crash and within a bounded memory."""

from __future__ import annotations

import resource
from pathlib import Path

import numpy as np
import pytest

import gcode_dem as gd
from gcode_dem import contacts as contacts_module
from gcode_dem.elements import place_elements

FINDINGS = sorted((Path(__file__).parent / "data" / "fuzz").glob("*.gcode"))
EXPECTED = {  # what each finding must now give: an error naming the line, or a model
    "extrusion_at_z0.gcode": "extrusion_at_z0.gcode:1: extrusion at Z = 0 mm",
    "first_layer_in_the_air.gcode": None,
}


@pytest.mark.parametrize("path", FINDINGS, ids=[p.name for p in FINDINGS])
def test_fuzz_finding(path):
    expected = EXPECTED.get(path.name)
    if expected is not None:
        with pytest.raises(gd.GcodeDemError) as info:
            gd.read_gcode(path)
        message = str(info.value)
        assert message.startswith(f"{path}:" + expected.split(":", 1)[1]) and "\n" not in message
        return
    try:
        tp = gd.read_gcode(path)
    except gd.GcodeDemError as exc:
        assert str(exc).startswith(f"{path}:")
        return
    if len(place_elements(tp)) <= 5000:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        gd.build_model(tp)
        grown_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
        assert grown_mib < 300  # (a layer in the air once took 1.2 GB: an O(n^2) search)


def test_outsized_elements_find_the_same_contacts(monkeypatch):
    """Searching around outsized elements one by one finds what one search wide enough
    for all of them finds."""
    tp = gd.read_gcode(Path(__file__).parent / "data" / "fuzz" / "first_layer_in_the_air.gcode")
    assert any("above the level below it" in w for w in tp.warnings)
    model = gd.build_model(tp)
    monkeypatch.setattr(contacts_module, "OUTSIZED", np.inf)
    wide = gd.build_model(tp)
    for name in ("first", "second", "kind", "face_first", "face_second"):
        np.testing.assert_array_equal(getattr(model.contacts, name), getattr(wide.contacts, name))
