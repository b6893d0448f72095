"""The default method against the paper's explicit stepper at a fine step.

Issue "fast at real scale": any faster method must stay within 0.5 K of the reference run
at a fine step, at every saved frame, and still close the energy balance.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SAMPLES

import gcode_dem as gd

REFERENCE = gd.Parameters(method="euler", time_step=5e-4)
BOUND_K = 0.5


def compare(toolpath):
    ref = gd.simulate(toolpath, REFERENCE)
    fast = gd.simulate(toolpath)
    assert fast.attrs["method"] == "rk3+trbdf2"
    assert np.array_equal(ref.time.values, fast.time.values)
    diff = np.abs(fast.temperature.values - ref.temperature.values)
    assert np.array_equal(np.isnan(fast.temperature.values), np.isnan(ref.temperature.values))
    return np.nanmax(diff), fast, ref


@pytest.mark.slow
@pytest.mark.parametrize(
    "source",
    [
        pytest.param(lambda: gd.paper_dataset(1), id="dataset1"),
        pytest.param(
            lambda: gd.read_gcode(SAMPLES / "prusa_box4x10x2.4_lh0.4_abs_rect100.gcode"),
            id="prusa_box",
        ),
    ],
)
def test_default_method_within_half_a_kelvin_of_the_reference(source):
    worst, fast, ref = compare(source())
    assert worst < BOUND_K
    assert fast.attrs["energy_balance_relative_error"] < 1e-9
    assert fast.attrs["n_steps"] < ref.attrs["n_steps"] / 50
    # the finer-step Heun and Euler variants meet the bound too, the third-order method
    # at a fourth of the stability limit closer than Heun's at a tenth
    heun = gd.simulate(source(), gd.Parameters(method="heun+trbdf2"))
    heun_worst = np.nanmax(np.abs(heun.temperature.values - ref.temperature.values))
    assert worst < heun_worst < BOUND_K
    assert fast.attrs["n_steps"] < 0.8 * heun.attrs["n_steps"]
    euler = gd.simulate(source(), gd.Parameters(method="euler+trbdf2"))
    assert np.nanmax(np.abs(euler.temperature.values - ref.temperature.values)) < BOUND_K
    # the records kept at full step resolution agree too, per element and per contact
    assert np.allclose(fast.time_above_tg, ref.time_above_tg, atol=0.05)
    assert np.allclose(fast.contact_bond_time, ref.contact_bond_time, atol=0.05)
    assert np.allclose(fast.contact_healing, ref.contact_healing, atol=0.01)
    assert np.allclose(fast.contact_peak_temperature, ref.contact_peak_temperature, atol=0.5)
    # and so does the multirate method (the default for big parts)
    multi = gd.simulate(source(), gd.Parameters(method="multirate"))
    assert np.nanmax(np.abs(multi.temperature.values - ref.temperature.values)) < BOUND_K
    assert np.allclose(multi.contact_bond_time, ref.contact_bond_time, atol=0.05)
    assert np.allclose(multi.contact_healing, ref.contact_healing, atol=0.01)


def test_the_papers_step_is_not_within_the_bound():
    """Why the default is not the paper's 8 ms Euler: it misses the fine run by ~3.6 K
    while printing (elements on the plate relax with a 41 ms time constant)."""
    tp = gd.rectangle(2, 5, 5)
    fine = gd.simulate(tp, REFERENCE)
    paper = gd.simulate(tp, gd.Parameters(method="euler"))
    fast = gd.simulate(tp)
    err_paper = np.nanmax(np.abs(paper.temperature.values - fine.temperature.values))
    err_fast = np.nanmax(np.abs(fast.temperature.values - fine.temperature.values))
    assert err_paper > 1.0 > BOUND_K > err_fast
