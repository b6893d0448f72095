"""Samples, the README example and the demo's figures, pinned."""

from __future__ import annotations

import re

import numpy as np
import pytest
from conftest import ROOT

import gcode_dem as gd

# (min, max) K at the six instants with the default parameters (method "heun+trbdf2"); a
# change here is a change of the model's results and must be explained in the commit that
# makes it. (Moving the default from the paper's 8 ms Euler to the accurate methods moved the
# print figures by up to 0.02 K here, the frames inside the print by up to 3.6 K. Cooldown
# steps of up to 16 s, frames interpolated, moved dataset 3 at 1/4 of cooling by 0.013 K.)
PINNED = {
    1: [(335.3499, 493.0), (334.9653, 493.0), (322.6215, 324.237), (314.5922, 315.503),
        (306.5628, 306.9132), (298.0339, 298.556)],
    2: [(334.4547, 493.0), (334.9744, 493.0), (322.6852, 324.2429), (314.6356, 315.5128),
        (306.586, 306.9469), (298.0341, 298.5595)],
    3: [(334.479, 493.0), (334.9967, 493.0), (321.6383, 324.2344), (314.1473, 315.5056),
        (306.7429, 307.2342), (298.0516, 299.4335)],
}  # fmt: skip


@pytest.mark.parametrize("d", [1, 2, 3])
def test_demo_figures_are_pinned(paper_results, d):
    ds = paper_results[d]
    for (lo, hi), t in zip(PINNED[d], ds.attrs["instant_times"], strict=True):
        f = ds.temperature.sel(time=t).values
        assert np.nanmin(f) == pytest.approx(lo, abs=1e-3)
        assert np.nanmax(f) == pytest.approx(hi, abs=1e-3)


def test_table1_sample_equals_defaults():
    p = gd.Parameters.from_toml(ROOT / "samples" / "paper-table1.toml")
    assert p == gd.Parameters()


def test_hot_room_sample_runs():
    p = gd.Parameters.from_toml(ROOT / "samples" / "hot-room.toml").with_overrides({"cooldown": 30})
    ds = gd.simulate(gd.rectangle(2, 4, 4, p), p)
    assert ds.attrs["radiation"] == 1
    assert ds.attrs["energy_balance_relative_error"] < 1e-9
    assert np.all(ds.temperature.values[-1] > 318.0 - 1e-6)


def test_readme_python_example_runs(tmp_path, monkeypatch):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) >= 2
    (tmp_path / "samples").symlink_to(ROOT / "samples")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for block in blocks:  # each block may use the names of the ones before it
        exec(compile(block, "README.md", "exec"), namespace)
    assert (tmp_path / "part.nc").is_file()
    assert "Perimeter" in set(namespace["ds"].feature.values)
