"""The compiled kernels (numba) give the numpy kernels' results: the same Heun steps, the
same element and contact records, with reheats that send a step back to Python."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import BAMBU_FAN

import gcode_dem as gd

pytest.importorskip("numba")

COMPARED = (
    "temperature",
    "time_above_tg",
    "last_below_tg_time",
    "reheat_peak_temperature",
    "contact_peak_temperature",
    "contact_bond_time",
    "contact_time_to_last_below",
    "contact_healing",
)


def both(source, **changes):
    out = {}
    for kernels in ("numpy", "numba"):
        p = gd.Parameters(kernels=kernels, **changes)
        tp = source(p)
        out[kernels] = gd.simulate(tp, p)
    return out["numpy"], out["numba"]


@pytest.mark.parametrize(
    ("source", "changes"),
    [
        # reheats by the next layer below Tg: steps go back to Python for the contacts
        pytest.param(lambda p: gd.rectangle(4, 6, 8, p), {"cooldown": 20.0}, id="block"),
        # a bonding threshold above Tg: the contact record watches elements itself
        pytest.param(
            lambda p: gd.rectangle(3, 5, 5, p),
            {"cooldown": 10.0, "bond_temperature": 400.0, "healing_model": "arrhenius"},
            id="threshold",
        ),
        pytest.param(
            lambda p: gd.read_gcode(BAMBU_FAN, p),
            {"method": "multirate", "cooldown": 10.0},
            id="multirate-fan",
        ),
    ],
)
def test_compiled_kernels_give_the_numpy_results(source, changes):
    a, b = both(source, **changes)
    for name in COMPARED:
        x, y = a[name].values, b[name].values
        assert np.array_equal(np.isnan(x), np.isnan(y)), name
        assert np.nanmax(np.abs(x - y), initial=0.0) < 1e-9, name
    assert b.attrs["energy_balance_relative_error"] < 1e-9


def test_auto_uses_numba_only_for_big_parts():
    from gcode_dem.stepping.kernels import use_compiled

    p = gd.Parameters()
    assert not use_compiled(p, p.numba_min_elements - 1)
    assert use_compiled(p, p.numba_min_elements)
    assert not use_compiled(gd.Parameters(kernels="numpy"), 10**7)
    assert use_compiled(gd.Parameters(kernels="numba"), 1)
