"""The paper's stated results (Figs. 4-9) on its three datasets (Table 2)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import frame_at, instant

DATASETS = (1, 2, 3)


def layer_means(ds, temps):
    """Mean temperature of each layer that has printed elements, bottom first."""
    layers = ds.layer.values
    printed = np.unique(layers[np.isfinite(temps)])
    return np.array([np.nanmean(temps[layers == lay]) for lay in printed])


@pytest.mark.parametrize("d", DATASETS)
def test_element_counts_match_table_2(paper_results, d):
    sizes = {1: (6, 1500), 2: (6, 1536), 3: (10, 2500)}
    ds = paper_results[d]
    assert ds.sizes["element"] == sizes[d][1]
    assert int(ds.layer.max()) == sizes[d][0]


@pytest.mark.parametrize("d", DATASETS)
def test_six_instants_are_saved_exactly(paper_results, d):
    ds = paper_results[d]
    times = np.atleast_1d(ds.attrs["instant_times"])
    assert len(times) == 6
    for t in times:
        frame_at(ds, t)  # raises if missing
    n = ds.sizes["element"]
    assert instant(ds, "print midpoint") == ds.deposition_time.values[(n + 1) // 2 - 1]
    assert instant(ds, "print end") == ds.deposition_time.values[-1] == ds.attrs["print_end_time"]


@pytest.mark.parametrize("d", DATASETS)
def test_midpoint_hottest_is_most_recent(paper_results, d):
    ds = paper_results[d]
    t = instant(ds, "print midpoint")
    temps = frame_at(ds, t)
    printed = np.flatnonzero(np.isfinite(temps))
    newest = printed.max()
    assert np.nanargmax(temps) == newest
    assert temps[newest] == pytest.approx(493.0)
    # and elements are cooler the longer ago they were laid: layer means rise with layer
    assert np.all(np.diff(layer_means(ds, temps)) > 0)


@pytest.mark.parametrize("d", DATASETS)
@pytest.mark.parametrize("when", ["print midpoint", "print end"])
def test_edges_cooler_than_interior_while_printing(paper_results, d, when):
    ds = paper_results[d]
    temps = frame_at(ds, instant(ds, when))
    x, y, layers = ds.x.values, ds.y.values, ds.layer.values
    edge = (
        np.isclose(x, x.min())
        | np.isclose(x, x.max())
        | np.isclose(y, y.min())
        | np.isclose(y, y.max())
    )
    top = layers[np.isfinite(temps)].max()
    # layers already covered by the next one (the top layer's edge set is dominated by
    # its newest line, which was laid last)
    for lay in range(1, top):
        sel = layers == lay
        assert np.nanmean(temps[sel & edge]) < np.nanmean(temps[sel & ~edge]), lay


@pytest.mark.parametrize("d", DATASETS)
def test_print_end_span(paper_results, d):
    ds = paper_results[d]
    temps = frame_at(ds, instant(ds, "print end"))
    assert not np.isnan(temps).any()
    assert 333.0 <= temps.min() <= 346.0  # "ranging from about 340K"
    assert temps.max() == pytest.approx(493.0)  # "to the extruder temperature of 493K"


@pytest.mark.parametrize("d", DATASETS)
def test_quarter_cooling_inverted_and_narrow(paper_results, d):
    ds = paper_results[d]
    temps = frame_at(ds, instant(ds, "1/4 of cooling"))
    means = layer_means(ds, temps)
    assert np.all(np.diff(means) < 0)  # farthest from the plate coolest
    assert np.argmin(means) == len(means) - 1
    assert np.ptp(temps) < 3.0  # "less than 3K"


@pytest.mark.parametrize("d", DATASETS)
def test_half_and_three_quarter_cooling_spans(paper_results, d):
    ds = paper_results[d]
    half = np.ptp(frame_at(ds, instant(ds, "1/2 of cooling")))
    three_q = np.ptp(frame_at(ds, instant(ds, "3/4 of cooling")))
    assert 0.75 <= half <= 2.5  # "about 1.5K"
    assert 0.25 <= three_q <= 1.0  # "approximately 0.5K"
    assert three_q < half


@pytest.mark.parametrize("d", DATASETS)
def test_end_near_ambient(paper_results, d):
    ds = paper_results[d]
    temps = frame_at(ds, instant(ds, "end"))
    assert abs(temps.mean() - 298.0) < 1.0
    assert temps.min() - 298.0 < 0.25
    spread = np.ptp(temps)
    if d == 3:
        assert spread <= 1.5  # ten layers: the interior lags the plate
    else:
        assert 0.25 <= spread <= 1.0  # "approximately 0.5K"
    assert ds.plate_temperature.values[-1] == pytest.approx(298.0)
