"""Bonds: interface temperatures of contacts, time above the threshold, healing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

import gcode_dem as gd
from gcode_dem.bonds import bond_summary, reptation_time
from gcode_dem.records import ContactRecord, ElementRecord, quadratic_crossings


def isothermal(t_hold: float, **changes):
    """Two elements of one road deposited at 480 K onto a plate at 480 K, no convection:
    every temperature stays at 480 K, so the contact is isothermal from its formation."""
    params = gd.Parameters(
        deposition_temperature=480.0,
        plate_temperature=480.0,
        plate_cooling_rate=0.0,
        convection_coefficient=0.0,
        cooldown=t_hold,
        **changes,
    )
    return gd.simulate(gd.rectangle(1, 1, 2, params), params), params


@pytest.mark.parametrize("model", ["wlf", "arrhenius"])
def test_isothermal_healing_is_the_quarter_power_of_time_over_t_rep(model):
    ds, p = isothermal(20.0, healing_model=model, reptation_time=1e4)
    assert ds.sizes["contact"] == 1
    t_rep = float(reptation_time(480.0, p))
    held = ds.attrs["end_time"] - float(ds.contact_formed_time[0])
    want = (held / t_rep) ** 0.25
    assert 0.05 < want < 1
    assert float(ds.contact_healing[0]) == pytest.approx(want, rel=1e-6)
    assert float(ds.contact_bond_time[0]) == pytest.approx(held, rel=1e-9)
    assert np.isnan(ds.contact_time_to_last_below[0])  # still above at the end
    assert float(ds.contact_peak_temperature[0]) == pytest.approx(480.0)


def test_healing_saturates_at_one():
    ds, _ = isothermal(5.0)  # t_rep(480 K) is about 5 ms with the defaults
    assert float(ds.contact_healing[0]) == 1.0


def test_reptation_time_laws():
    p = gd.Parameters()
    ref = p.reptation_reference_temperature
    assert float(reptation_time(ref, p)) == pytest.approx(p.reptation_time)
    t = reptation_time(np.array([350.0, 400.0, 450.0]), p)
    assert np.all(np.diff(t) < 0)  # faster when hotter
    assert np.isinf(reptation_time(p.glass_transition_temperature - p.wlf_c2 - 1, p))
    arr = gd.Parameters(healing_model="arrhenius")
    r = reptation_time(np.array([400.0, 410.0]), arr)
    assert np.log(r[0] / r[1]) == pytest.approx(
        arr.healing_activation_energy / 8.314462618 * (1 / 400 - 1 / 410)
    )


def test_contact_never_above_the_threshold_has_no_bond_time():
    params = gd.Parameters(bond_temperature=600.0, cooldown=5.0)  # above the nozzle
    ds = gd.simulate(gd.rectangle(2, 2, 3, params), params)
    assert np.all(ds.contact_bond_time.values == 0.0)
    assert np.all(ds.contact_healing.values == 0.0)
    assert np.all(ds.contact_time_to_last_below.values == 0.0)


def _interface_history(ds, c):
    w = 0.5  # equal elements
    a, b = int(ds.contact_first[c]), int(ds.contact_second[c])
    T = ds.temperature.values
    return ds.time.values, w * T[:, a] + (1 - w) * T[:, b]


def test_reheated_contact_accumulates_both_hot_spells():
    """A bottom-layer contact cools below a threshold, then the next layer reheats it above
    again: its bond time is the sum of both spells, checked against frames saved every
    step."""
    params = gd.Parameters(
        bond_temperature=345.0,
        method="euler",
        time_step=1e-3,
        output_interval_printing=1e-3,
        output_interval_cooling=1e-3,
        cooldown=3.0,
    )
    ds = gd.simulate(gd.rectangle(2, 1, 120, params), params)
    # an intrafilament contact early in layer 1, reheated when layer 2 passes over it
    kind = ds.contact_kind.values.astype(str)
    first_layer = ds.layer.values[ds.contact_second.values] == 1
    candidates = np.flatnonzero((kind == "intrafilament") & first_layer)
    c = int(candidates[5])
    t, tif = _interface_history(ds, c)
    formed = float(ds.contact_formed_time[c])
    after = t >= formed
    above = tif[after] >= 345.0
    spells = np.count_nonzero(np.diff(above.astype(int)) == 1) + int(above[0])
    assert spells == 2, "the test needs a contact with two hot spells"
    from_frames = np.sum(above[:-1]) * 1e-3
    assert float(ds.contact_bond_time[c]) == pytest.approx(from_frames, abs=3e-3)
    last_fall = t[after][np.flatnonzero(above)[-1]] - formed
    assert float(ds.contact_time_to_last_below[c]) == pytest.approx(last_fall, abs=2e-3)
    assert float(ds.contact_bond_time[c]) < float(ds.contact_time_to_last_below[c])


def test_contact_record_subset_round_trip():
    params = gd.Parameters()
    first, second = np.array([0, 1, 0]), np.array([1, 2, 2])
    rec = ContactRecord(first, second, np.full(3, 0.5), params, n_elements=3)
    T = np.array([480.0, 470.0, 460.0])
    rec.activate(slice(0, 2), T, 0.0)
    sub = rec.take(np.array([1, 2]), 2)  # only the contact 1-2
    assert list(sub.first) == [0] and list(sub.second) == [1]
    sub.activate(slice(1, 2), T[1:], 0.5)
    sub.step(0.5, 0.1, T[1:], T[1:])
    rec.put(sub)
    out = rec.results()
    assert out["time_above"][1] == pytest.approx(0.1)
    assert np.isnan(out["time_above"][2])  # 0-2 not formed: 2 was deposited in the subset
    # as a checkpoint carries it: take's index is left out and rebuilt on the next take
    import pickle

    again = pickle.loads(pickle.dumps(rec))
    assert again._local is None and not hasattr(again, "_by_first")
    sub2 = again.take(np.array([1, 2]), 2)
    assert list(sub2._ids) == list(sub._ids) == [1]


def test_dataset_carries_contacts_and_summary(paper_results):
    ds = paper_results[1]
    m = ds.sizes["contact"]
    assert m == ds.attrs["n_contacts"]
    assert set(ds.contact_kind.values.astype(str)) <= {"intrafilament", "intralayer", "interlayer"}
    assert np.all(ds.contact_second.values > ds.contact_first.values)
    formed = ds.deposition_time.values[ds.contact_second.values]
    assert np.allclose(ds.contact_formed_time.values, formed)
    assert int(ds.plate_contact.sum()) == ds.attrs["n_plate_contacts"]
    assert np.all(ds.contact_peak_temperature.values <= ds.attrs["deposition_temperature"])
    s = bond_summary(ds)
    assert sum(v["bond_time"]["count"] for v in s["by_kind"].values()) == m
    assert len(s["weakest"]) == 10
    h = [w["healing"] for w in s["weakest"]]
    assert h == sorted(h) and h[0] == pytest.approx(np.nanmin(ds.contact_healing.values))


def test_bond_tracking_off_changes_no_temperature():
    tp = gd.rectangle(2, 3, 4)
    on = gd.simulate(tp)
    off = gd.simulate(tp, gd.Parameters(track_bonds=False))
    assert np.array_equal(on.temperature.values, off.temperature.values, equal_nan=True)
    assert np.isnan(off.contact_healing.values).all()
    assert np.isnan(off.contact_bond_time.values).all()
    assert np.array_equal(on.contact_first.values, off.contact_first.values)


def test_contact_coming_back_on_a_reheat_crosses_from_the_steps_start():
    """A contact that left the followed set (cold at both ends) and comes back when a
    reheat lifts it above the threshold locates that crossing from its interface
    temperature at the start of the step, not from the one it had when it left."""
    rec = ContactRecord(np.array([0]), np.array([1]), np.array([0.5]), gd.Parameters())
    thr = rec.threshold

    def at(kelvin_above):
        return np.full(2, thr + kelvin_above)

    rec.activate(slice(0, 2), at(20), 0.0)
    rec.step(0.0, 1.0, at(20), at(20))  # above for 1 s
    rec.step(1.0, 1.0, at(20), at(-10))  # falls below two thirds into the step
    rec.results()  # (flushes: the next step rebuilds the followed set)
    rec.step(2.0, 1.0, at(-10), at(-10))  # cold at both ends: leaves the followed set
    rec.step(3.0, 1.0, at(-10), at(-2))  # warms, still below: not followed
    rec.step(4.0, 1.0, at(-2), at(6))  # back above a quarter into the step
    out = rec.results()
    assert out["time_above"][0] == pytest.approx(1 + 20 / 30 + 6 / 8)
    assert np.isnan(out["time_to_last_below"][0])  # above at the end


def test_contact_left_by_a_sub_record_keeps_one_row():
    """Multirate's pattern: a sub-record of the fast elements steps a contact finely and
    leaves it (cold at both ends); the whole record has stepped the contact's row to the
    macro step's end; written back, the contact keeps that row and its interface
    temperature, so a later reheat crosses from there and never gives it a second row."""
    rec = ContactRecord(np.array([0]), np.array([1]), np.array([0.5]), gd.Parameters())
    thr = rec.threshold

    def at(kelvin_above):
        return np.full(2, thr + kelvin_above)

    rec.activate(slice(0, 2), at(20), 0.0)
    rec.step(0.0, 1.0, at(20), at(20))  # above for 1 s; the rows are in use
    sub = rec.take(np.array([0, 1]), 2)
    sub.step(1.0, 0.5, at(20), at(-10))  # below two thirds into the fine step
    sub.results()  # (flushes: its next step rebuilds its followed set)
    sub.step(1.5, 0.5, at(-10), at(-2))  # cold at both ends: the sub leaves it
    assert not sub._followed[0]
    rec.step(1.0, 1.0, at(20), at(-2))  # the macro step's record, before the write-back
    rec.put(sub)
    rec.step(2.0, 1.0, at(-2), at(6))  # reheated: back above a quarter into the step
    assert rec._rows.k == 1
    out = rec.results()
    assert out["time_above"][0] == pytest.approx(1 + 0.5 * 20 / 30 + 0.75)


@pytest.mark.parametrize(
    ("f", "frac", "kind", "where"),
    [
        # a dip below inside the step, both ends above: 1 - 8u + 8u^2
        (lambda u: 1 - 8 * u + 8 * u**2, 2 * (0.5 - np.sqrt(2) / 4), 2, 0.5 + np.sqrt(2) / 4),
        # a fall that slows: (1 - u)^2 - 1/4 crosses at 1/2 (the chord: at 3/4)
        (lambda u: (1 - u) ** 2 - 0.25, 0.5, 1, 0.5),
        # a rise that speeds up: u^2 - 1/4 crosses at 1/2
        (lambda u: u**2 - 0.25, 0.5, 2, 0.5),
        # above throughout, below throughout
        (lambda u: 1 + u * (1 - u), 1.0, 0, None),
        (lambda u: -1 - u * (1 - u), 0.0, 0, None),
    ],
)
def test_quadratic_crossings_of_known_quadratics(f, frac, kind, where):
    thr = 400.0
    got = quadratic_crossings(*(np.array([thr + f(u)]) for u in (0.0, 0.5, 1.0)), thr)
    assert got[0][0] == pytest.approx(frac, abs=1e-12)
    assert got[1][0] == kind
    if where is not None:
        assert got[2][0] == pytest.approx(where, abs=1e-12)


@given(
    st.floats(-5, 5, allow_subnormal=False),
    st.floats(-5, 5, allow_subnormal=False),
)
def test_quadratic_crossings_on_a_chord_are_the_chords(b, a):
    """With the middle value on the chord the quadratic is the chord: a crossing where
    the line crosses, the fraction above as the chord has it."""
    frac, kind, where, _ = quadratic_crossings(
        np.array([b]), np.array([0.5 * (a + b)]), np.array([a]), 0.0
    )
    if (b >= 0) == (a >= 0):
        assert frac[0] == (1.0 if b >= 0 else 0.0) and kind[0] == 0
    else:
        u = b / (b - a)
        assert where[0] == pytest.approx(u, abs=1e-9)
        assert frac[0] == pytest.approx(u if b >= 0 else 1 - u, abs=1e-9)
        assert kind[0] == (1 if b >= 0 else 2)


def test_records_on_a_long_steps_quadratic():
    """An element and a contact that dip below Tg inside one long step (multirate's macro
    step, its middle value given): the time below is the quadratic's, the fall and the
    rise located on it; on the chord the dip would not be seen at all."""
    params = gd.Parameters()
    contacts = ContactRecord(np.array([0]), np.array([1]), np.array([0.5]), params)
    rec = ElementRecord(2, contacts.threshold, 1e-6, contacts)
    thr = rec.tg

    def at(kelvin):
        return np.full(2, thr + kelvin)

    rec.activate(slice(0, 2), at(1.0), 0.0)
    rec.step(0.0, 2.0, at(1.0), at(1.0), True, mid=at(-1.0))  # 1 - 8u + 8u^2 above Tg
    below = 2.0 * (2 * np.sqrt(2) / 4)
    assert rec.time_above_tg == pytest.approx([2.0 - below] * 2)
    out = contacts.results()
    assert out["time_above"][0] == pytest.approx(2.0 - below)
    assert np.isnan(out["time_to_last_below"][0])  # back above at the end
    rec.step(2.0, 2.0, at(1.0), at(-1.0), True)  # the chord: a fall at the middle
    assert rec.last_below_tg == pytest.approx([3.0] * 2)
    rec.step(4.0, 2.0, at(-1.0), at(-1.0), True, mid=at(-2.0))  # below throughout
    assert rec.time_above_tg == pytest.approx([3.0 - below] * 2)


def test_cover_temperature_is_the_earlier_element_at_formation():
    """A contact's cover temperature is its earlier element's temperature when the later
    one is laid: the last frame before formation (1 ms frames) agrees to a fraction of a
    kelvin, and the contact's own peak is never below it."""
    params = gd.Parameters(output_interval_printing=1e-3, cooldown=1.0)
    ds = gd.simulate(gd.rectangle(2, 3, 4), params)
    first = ds.contact_first.values
    formed = ds.contact_formed_time.values
    cover = ds.contact_cover_temperature.values
    times, T = ds.time.values, ds.temperature.values
    k = np.searchsorted(times, formed, side="right") - 1
    before = T[k, first]
    assert np.all(np.isfinite(cover)) and np.all(np.isfinite(before))
    # (it cools over the at most 1 ms since that frame, by a few K at most for an element
    # laid just before)
    assert np.all(before - cover >= -1e-9) and np.max(before - cover) < 2.0
    assert np.all(cover < ds.attrs["deposition_temperature"])


def _healing_of_a_cooling_interface(dt: float, params) -> tuple[float, float]:
    """A contact whose two ends follow ``T(t) = 400 + 80 exp(-t / 50 ms)`` for 0.4 s, fed to
    the contact record in steps ``dt``: its healing integral and the exact one."""
    from scipy.integrate import quad

    from gcode_dem.bonds import HealingRate

    def temp(t):
        return 400.0 + 80.0 * np.exp(-t / 0.05)

    rec = ContactRecord(np.array([0]), np.array([1]), np.array([0.5]), params, n_elements=2)
    rec.activate(slice(0, 2), np.full(2, temp(0.0)), 0.0)
    times = np.arange(0.0, 0.4 + dt / 2, dt)
    for t0, t1 in zip(times[:-1], times[1:], strict=True):
        rec.step(t0, t1 - t0, np.full(2, temp(t0)), np.full(2, temp(t1)))
    rate = HealingRate(params, rec.threshold)
    exact, _ = quad(lambda t: float(rate(np.array([temp(t)]))[0]), 0.0, times[-1], limit=200)
    rec._flush()
    return float(rec.integral[0]), exact


def test_healing_integral_converges_at_second_order_and_beats_the_trapezoid():
    """The rate's mean over a step is taken as exponential (bonds.log_mean): exact for a
    rate changing by a constant factor a step, second order for a fresh interface's
    relaxation, and at 8 ms (the records' step on the paper's parts) within 0.25 % where the
    trapezoid on the same samples is 3.4 % off."""
    from test_analytic import fitted_order

    from gcode_dem.bonds import HealingRate, log_mean

    params = gd.Parameters(reptation_time=50.0)  # slow healing: the integral stays below 1
    steps = np.array([0.016, 0.008, 0.004, 0.002])
    errors = []
    for dt in steps:
        got, exact = _healing_of_a_cooling_interface(dt, params)
        errors.append(abs(got / exact - 1))
    assert fitted_order(steps, errors) == pytest.approx(2.0, abs=0.3), errors
    assert errors[1] < 3e-3
    # the trapezoid on the 8 ms samples, for comparison
    rate = HealingRate(params, params.bond_threshold())
    t = np.arange(0.0, 0.4 + 0.004, 0.008)
    r = rate(400.0 + 80.0 * np.exp(-t / 0.05))
    trapezoid = float(np.sum(0.5 * (r[1:] + r[:-1])) * 0.008)
    _, exact = _healing_of_a_cooling_interface(0.008, params)
    assert abs(trapezoid / exact - 1) > 10 * errors[1]
    # exact for an exponential rate
    r0, du = np.array([2.0, 3.0]), np.array([1.5, -0.7])
    u0 = np.log(r0)
    assert np.allclose(log_mean(r0, r0 * np.exp(du), u0, u0 + du), r0 * np.expm1(du) / du)
    assert np.allclose(log_mean(r0, r0, u0, u0), r0)  # constant
    two, zero, low = np.array([2.0]), np.array([0.0]), np.array([np.log(2.0)])
    # an end below the threshold (rate 0): the trapezoid
    assert np.allclose(log_mean(two, zero, low, np.array([-np.inf])), [1.0])
    # an end whose rate underflowed (near WLF's pole): the trapezoid, not NaN
    assert np.allclose(log_mean(zero, two, np.array([-1e17]), low), [1.0])


@pytest.mark.parametrize("model", ["wlf", "arrhenius"])
@pytest.mark.parametrize("span", [0.0, 1.0, 2.5])
def test_healing_over_spans_is_exact_for_a_rate_exponential_in_time(model, span):
    """With ``heal_span`` the rows above the threshold take their integral every span,
    from the rate's logarithmic mean since the last: exact, whatever the span and the
    steps, for a rate exponential in time; what the last span left is in the results."""
    from gcode_dem.bonds import HealingRate

    slow = {"reptation_time": 50.0} if model == "arrhenius" else {}  # (integral below 1)
    params = gd.Parameters(healing_model=model, **slow)
    rec = ContactRecord(np.array([0]), np.array([1]), np.array([0.5]), params, n_elements=2)
    rec.heal_span = span
    rate = HealingRate(params, rec.threshold)
    # the rate 40 K above the threshold, falling by e every 4 s
    log_r0, tau = float(rate.with_log(np.array([rec.threshold + 40.0]))[0][0]), -4.0

    def temp(t):  # ln rate = log_r0 + t / tau
        u = rate.b / (rate.a - (log_r0 + t / tau))
        return u - rate.shift if model == "wlf" else u

    assert temp(10.0) > rec.threshold
    rec.activate(slice(0, 2), np.full(2, temp(0.0)), 0.0)
    times = np.concatenate([np.arange(0.0, 5.0, 0.25), np.arange(5.0, 9.8, 0.3)])
    for t0, t1 in zip(times[:-1], times[1:], strict=True):
        rec.step(t0, t1 - t0, np.full(2, temp(t0)), np.full(2, temp(t1)))
    exact = math.exp(log_r0) * tau * math.expm1(times[-1] / tau)
    assert rec.results()["healing"][0] ** 4 == pytest.approx(exact, rel=1e-9)
    rec._flush()
    if span:  # (the state itself stops at the last span's end)
        assert rec.integral[0] < 0.99 * exact


@given(
    st.integers(1, 70_000).flatmap(
        lambda n: st.tuples(st.just(n), st.lists(st.integers(0, n - 1), max_size=300))
    )
)
@example((65_536, [65_535, 0, 65_535]))  # the largest for 16 bits
@example((70_000, [69_999, 0, 69_999]))
def test_contacts_grouped_by_element_as_a_stable_sort_groups_them(case):
    """The index of contacts by element (network.grouped: a 16-bit radix sort below
    65,537 elements, else int64's) is numpy's stable argsort and the runs' starts in it."""
    from gcode_dem.network import grouped

    n, values = case
    keys = np.asarray(values, np.int64)
    order, ptr = grouped(keys, n)
    want = np.argsort(keys, kind="stable")
    np.testing.assert_array_equal(order, want)
    np.testing.assert_array_equal(ptr, np.searchsorted(keys[want], np.arange(n + 1)))
