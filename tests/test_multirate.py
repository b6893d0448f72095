"""Method "multirate": fine explicit steps for the newest elements, implicit for the rest."""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import gcode_dem as gd
from gcode_dem.dataset import MemorySink
from gcode_dem.stepping import Observers, run
from gcode_dem.stepping.kernels import TRBDF2_GAMMA
from gcode_dem.stepping.multirate import fast_set, quadratic_through

# a short fast window, so that the fast set empties during a pause of a few seconds
SMALL = {"method": "multirate", "hot_window": 1.0, "multirate_step": 0.25}


def test_fast_set_is_the_recent_elements_and_their_rings():
    model = gd.build_model(gd.rectangle(3, 4, 10))
    K = model.network.conductance_matrix()
    in_set = np.zeros(model.network.n, bool)
    fast = fast_set(K, 100, 110, 1, in_set)
    assert not in_set.any()  # scratch left clean
    assert set(range(100, 110)) <= set(fast)
    ring = set(fast) - set(range(100, 110))
    # ring 1: the older contact neighbours of the core, nothing newer than it
    want = {int(j) for i in range(100, 110) for j in K.indices[K.indptr[i] : K.indptr[i + 1]]}
    assert ring == {j for j in want if j < 100}
    two = fast_set(K, 100, 110, 2, in_set)
    assert set(fast) < set(two) and np.all(np.diff(two) > 0)


def test_fast_set_rings_only_the_newest_part_of_the_window():
    model = gd.build_model(gd.rectangle(3, 4, 10))
    K = model.network.conductance_matrix()
    n = model.network.n
    in_set = np.zeros(n, bool)
    fast = fast_set(K, 90, 110, 2, in_set, first_ringed=105)
    assert not in_set.any()
    assert set(range(90, 110)) <= set(fast) and np.all(np.diff(fast) > 0)
    # graph distance from 105..109 over contacts to older elements (the window's included)
    graph = K.copy()
    graph.data[:] = 1.0
    dist = np.full(n, np.inf)
    dist[105:110] = 0
    for hop in (1, 2):
        reach = graph @ (dist <= hop - 1).astype(float) > 0
        dist[reach & (np.arange(n) < 105) & np.isinf(dist)] = hop
    want = set(range(90, 110)) | set(np.flatnonzero(dist <= 2))
    assert set(fast) == want
    # older window elements far from the newest bring no rings of their own
    assert len(fast) < len(fast_set(K, 90, 110, 2, in_set))


def test_quadratic_through_the_trbdf2_values():
    h = 0.7
    s = np.array([0.0, TRBDF2_GAMMA * h, h])
    x = 3.0 + 2.0 * s - 5.0 * s**2
    a, b = quadratic_through(np.array([x[0]]), np.array([x[1]]), np.array([x[2]]), h)
    assert a[0] == pytest.approx(2.0) and b[0] == pytest.approx(-5.0)


@pytest.mark.parametrize(("capacity", "passes"), [("sphere", 1), ("extruded", 1), ("sphere", 2)])
def test_multirate_conserves_energy_with_a_slow_set(capacity, passes):
    sizes = []
    params = gd.Parameters(element_capacity=capacity, method="multirate", multirate_passes=passes)
    tp = gd.rectangle(5, 16, 60, params)
    model = gd.build_model(tp, params)
    sink = MemorySink()
    observers = Observers(sink, macro_step=lambda fast, na: sizes.append((fast, na)))
    energy, _ = run(model.problem, observers)
    assert energy.relative_error < 1e-8
    # the slow set took part in most steps, a third of the part or more at the end
    fast, deposited = np.array(sizes).T
    assert np.mean(fast < deposited) > 0.5
    assert fast[-len(fast) // 4] < 0.67 * deposited[-len(fast) // 4]
    explicit = gd.simulate(tp, dataclasses.replace(params, method="heun+trbdf2"))
    worst = np.nanmax(np.abs(np.array(sink.frames) - explicit.temperature.values))
    assert worst < 0.5


def test_multirate_through_a_pause_and_a_fan(tmp_path):
    """A dwell longer than the fast window empties the fast set mid-print (the deposited
    part then takes implicit steps alone); a fan switching on changes convection."""
    lines = ["G21", "G90", "M82", "M104 S210", "G92 E0", "G1 Z0.4 F600", "G1 X0 Y0 F1200"]
    e = 0.0
    for k in range(12):
        y = 0.45 * k
        x0, x1 = (0.0, 10.0) if k % 2 == 0 else (10.0, 0.0)
        if k:
            lines.append(f"G1 X{x0} Y{y} F1200")
        e += 0.35
        lines.append(f"G1 X{x1} Y{y} E{e:.4f} F1200")
        if k == 5:
            lines.append("G4 P3000")  # three seconds: longer than the fast window
            lines.append("M106 S255")
    text = "\n".join(lines) + "\n"
    tp = gd.read_gcode(io.StringIO(text))
    params = gd.Parameters(**SMALL)
    mr = gd.simulate(tp, params)
    ref = gd.simulate(tp, gd.Parameters(method="euler", time_step=5e-4))
    assert mr.attrs["energy_balance_relative_error"] < 1e-8
    assert np.allclose(mr.time.values, ref.time.values, rtol=0, atol=1e-9)
    assert np.nanmax(np.abs(mr.temperature.values - ref.temperature.values)) < 0.5
    assert np.allclose(mr.time_above_tg, ref.time_above_tg, atol=0.05)


def test_multirate_with_radiation_falls_back_to_the_explicit_method():
    params = gd.Parameters(radiation=True, **SMALL)
    ds = gd.simulate(gd.rectangle(2, 3, 5, params), params)
    heun = gd.simulate(
        gd.rectangle(2, 3, 5, params), gd.Parameters(radiation=True, method="heun+trbdf2")
    )
    assert np.array_equal(ds.temperature.values, heun.temperature.values, equal_nan=True)


@pytest.mark.parametrize("layer_height", [0.2e-3])
def test_multirate_steps_scale_with_the_layer_height(layer_height):
    # the stability limit, and with it the time over which two elements in contact relax,
    # scales with the element size squared: at 0.2 mm layers a 0.25 s macro step (the
    # default fitted to 0.4 mm) was 15 K off, at 0.1 mm it diverged
    params = gd.Parameters(layer_height=layer_height)
    tp = gd.rectangle(10, 20, 20, params)
    model = gd.build_model(tp, params)
    limit = model.problem.stability_limit
    assert limit == pytest.approx(0.0409 * (layer_height / 0.4e-3) ** 2, rel=0.02)
    ref = gd.simulate(tp, dataclasses.replace(params, method="heun+trbdf2", time_step=limit / 40))
    multi = gd.simulate(tp, dataclasses.replace(params, method="multirate"))
    assert np.nanmax(np.abs(multi.temperature.values - ref.temperature.values)) < 0.5
    assert multi.attrs["energy_balance_relative_error"] < 1e-8
    assert np.allclose(multi.contact_healing, ref.contact_healing, atol=0.01)


def test_results_say_which_steps_multirate_took():
    params = gd.Parameters(method="multirate", cooldown=5.0)
    ds = gd.simulate(gd.rectangle(2, 3, 4), params)
    limit = ds.attrs["stability_limit"]
    assert ds.attrs["multirate_step_used"] == pytest.approx(min(0.25, 6 * limit))
    assert ds.attrs["hot_window_used"] == pytest.approx(min(4.0, 100 * limit))
    assert ds.attrs["time_step_used"] == pytest.approx(limit / 5)
    # a radiating part is stepped by heun+trbdf2 (multirate is linear only), and says so
    radiating = gd.simulate(gd.rectangle(2, 3, 4), dataclasses.replace(params, radiation=True))
    assert radiating.attrs["method"] == "heun+trbdf2"
    assert "multirate_step_used" not in radiating.attrs


@given(
    st.one_of(
        st.lists(st.integers(-5, 40), max_size=60).map(lambda v: np.array(v, np.int64)),
        st.lists(st.floats(-1e3, 1e3), max_size=60).map(lambda v: np.array(v, float)),
    )
)
def test_unique_sorted_is_np_unique(values):
    """The rings' and events' de-duplication (a sort, numpy 2's hashing unique being slow)."""
    from gcode_dem.network import unique_sorted

    got = unique_sorted(values)
    assert got.dtype == values.dtype
    assert np.array_equal(got, np.unique(values))


def test_paired_macro_steps_share_the_fast_set_and_keep_the_accuracy(monkeypatch):
    """Two full macro steps go in a pair with one fast set, one take and put of its record
    and one whole-record step on the quadratic through the pair's three boundaries: fewer
    takes, the energy balance closed, and against the paper-grade reference the same
    errors as macro steps one at a time (frames, bond times, healing)."""
    from gcode_dem.records import ElementRecord
    from gcode_dem.stepping import multirate

    takes = [0]
    take = ElementRecord.take

    def counted(self, index):  # noqa: ANN001, ANN202
        takes[0] += 1
        return take(self, index)

    monkeypatch.setattr(ElementRecord, "take", counted)
    tp = gd.rectangle(6, 10, 12)
    runs, counts = {}, {}
    for paired in (False, True):
        monkeypatch.setattr(multirate, "PAIRED_STEPS", paired)
        takes[0] = 0
        runs[paired] = gd.simulate(tp, gd.Parameters(method="multirate"))
        counts[paired] = takes[0]
        assert runs[paired].attrs["energy_balance_relative_error"] < 1e-10
    assert counts[True] < 0.8 * counts[False], counts
    ref = gd.simulate(tp, gd.Parameters(method="heun+trbdf2"))
    slack = {"temperature": 0.01, "contact_bond_time": 0.005, "contact_healing": 0.001}
    for name, extra in slack.items():
        alone, paired = (
            np.nanmax(np.abs(runs[p][name].values - ref[name].values)) for p in (False, True)
        )
        assert paired <= alone + extra, (name, paired, alone)
    # (one pair apart, the frames differ: not the same run)
    assert np.nanmax(np.abs(runs[True].temperature.values - runs[False].temperature.values)) > 0


def test_the_joint_solve_is_a_linearised_second_coupling_pass(monkeypatch):
    """The slow step solved with the fast set's linear response to the slow side's
    departure from its prediction lands where the fast set re-stepped along the slow
    set's new trajectory (two passes) lands, for one pass's work: about six times nearer
    it than the fast rows held in the solve, as near the reference, the energy closed."""
    from gcode_dem.stepping import multirate

    tp = gd.rectangle(6, 10, 12)
    runs = {}
    for joint in (False, True):
        monkeypatch.setattr(multirate, "JOINT_COUPLING", joint)
        runs[joint] = gd.simulate(tp, gd.Parameters(method="multirate"))
        assert runs[joint].attrs["energy_balance_relative_error"] < 1e-10
    two = gd.simulate(tp, gd.Parameters(method="multirate", multirate_passes=2))
    ref = gd.simulate(tp, gd.Parameters(method="heun+trbdf2"))

    def off(a, b) -> float:  # noqa: ANN001
        return float(np.nanmax(np.abs(a.temperature.values - b.temperature.values)))

    assert off(runs[True], two) < 0.03 < 0.1 < off(runs[False], two)
    assert off(runs[True], ref) <= off(two, ref) + 0.005 < off(runs[False], ref)
    bonds = (
        np.abs(r.contact_bond_time.values - two.contact_bond_time.values) for r in runs.values()
    )
    held, joint = (float(np.nanmax(b)) for b in bonds)
    assert joint < 0.2 * held


def test_the_held_heap_keeps_a_big_parts_temporaries_mapped():
    """Inside ``heap.held()`` the megabyte temporaries a step drops are not given back:
    the next round of them faults no page in; outside it (glibc's thresholds back) each
    round faults them all in again."""
    import resource

    from gcode_dem.stepping import heap

    def faults() -> list[int]:
        out = []
        for _ in range(3):
            before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            blocks = [np.ones(1 << 20) for _ in range(40)]  # 40 x 8 MiB, touched
            del blocks
            out.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
        return out

    with heap.held() as active:
        if not active:
            pytest.skip("not glibc: the heap is the platform's own")
        inside = faults()
    outside = faults()
    assert max(inside[1:]) < 0.01 * min(outside), (inside, outside)
    with heap.held(False) as active:
        assert not active
