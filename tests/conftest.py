from __future__ import annotations

import numpy as np
import pytest

import gcode_dem as gd


@pytest.fixture(scope="session")
def paper_results():
    """The paper's three datasets simulated once with the default parameters."""
    return {d: gd.simulate(gd.paper_dataset(d)) for d in (1, 2, 3)}


def frame_at(ds, t):
    """Temperatures (n,) of the frame saved exactly at ``t``."""
    k = int(np.argmin(np.abs(ds.time.values - t)))
    assert abs(ds.time.values[k] - t) < 1e-9, f"no frame at t = {t}"
    return ds.temperature.values[k]


def instant(ds, name):
    names = ds.attrs["instant_names"].split("; ")
    return float(np.atleast_1d(ds.attrs["instant_times"])[names.index(name)])
