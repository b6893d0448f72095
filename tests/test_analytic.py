"""Analytic and manufactured solutions of the thermal network."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import gcode_dem as gd
from gcode_dem.dataset import MemorySink
from gcode_dem.network import Network
from gcode_dem.stepping import Observers, Problem, Schedule, run


def single_element_model(dt: float | None, cooldown: float = 0.3, **changes):
    """One sphere on a plate held at 333 K (no plate cooling), five faces convecting.

    Forward Euler throughout (the paper's method) unless ``method`` says otherwise.
    """
    changes.setdefault("method", "euler")
    params = gd.Parameters(plate_cooling_rate=0.0, cooldown=cooldown, time_step=dt, **changes)
    return gd.build_model(gd.rectangle(1, 1, 1, params), params)


def exact_single(model, t):
    """T(t) of one element: C dT/dt = Gp (Tp - T) + 5 hA (Ta - T)."""
    p = model.params
    net = model.network
    gp = net.plate_conductance[0]
    ga = 5 * net.face_convection[0]
    t_inf = (gp * p.plate_temperature + ga * p.ambient_temperature) / (gp + ga)
    tau = net.capacity[0] / (gp + ga)
    return t_inf + (p.deposition_temperature - t_inf) * np.exp(-t / tau)


def test_single_element_relaxes_exponentially():
    model = single_element_model(dt=1e-5)
    ds = gd.run_model(model)
    t = ds.time.values
    got = ds.temperature.values[:, 0]
    want = exact_single(model, t)
    # tau is about 74 ms; at dt = 1e-5 s forward Euler is within 0.01 K of the exact curve
    assert np.max(np.abs(got - want)) < 0.01
    assert got[-1] == pytest.approx(want[-1], abs=1e-3)
    assert ds.attrs["energy_balance_relative_error"] < 1e-9


def fitted_order(steps, errors) -> float:
    """Slope of log(error) against log(step): the observed order of convergence."""
    return float(np.polyfit(np.log(steps), np.log(errors), 1)[0])


def explicit_error(method: str, dt: float) -> tuple[float, float]:
    """Worst error of a 0.2 s run (all explicit: the implicit steps start after 3 s) at
    step ``dt`` against the exact exponential, and its energy balance error."""
    model = single_element_model(dt=dt, cooldown=0.2, method=method)
    ds = gd.run_model(model)
    error = np.max(np.abs(ds.temperature.values[:, 0] - exact_single(model, ds.time.values)))
    return float(error), ds.attrs["energy_balance_relative_error"]


def implicit_cooldown_error(h: float) -> tuple[float, float]:
    """After the single deposition the run is all cooldown: explicit for 3 s, then TR-BDF2
    steps of at most ``h``. A nearly insulating plate makes the element cool slowly (tau
    about 4 s) so that the implicit steps carry the error; frames in between are
    interpolated."""
    model = single_element_model(
        dt=1e-4,  # the explicit first 3 s stay far below the implicit steps' error
        cooldown=30.0,
        method="euler+trbdf2",
        cooldown_max_step=h,
        output_interval_cooling=0.125,
        plate_conductivity=0.01,
    )
    ds = gd.run_model(model)
    late = ds.time.values > 3.5
    exact = exact_single(model, ds.time.values[late])
    error = np.max(np.abs(ds.temperature.values[late, 0] - exact))
    return float(error), ds.attrs["energy_balance_relative_error"]


#: (name, error of a run at a step, steps, order, tolerance on the order, energy bound)
CONVERGENCE = [
    ("euler", lambda h: explicit_error("euler", h), [4e-3, 2e-3, 1e-3, 5e-4], 1.0, 0.1, 1e-9),
    (
        "heun",
        lambda h: explicit_error("heun+trbdf2", h),
        [8e-3, 4e-3, 2e-3, 1e-3],
        2.0,
        0.15,
        1e-12,
    ),
    (
        "rk3",
        lambda h: explicit_error("rk3+trbdf2", h),
        [4e-3, 2e-3, 1e-3, 5e-4],
        3.0,
        0.15,
        1e-12,
    ),
    ("trbdf2 cooldown", implicit_cooldown_error, [1.0, 0.5, 0.25], 2.0, 0.35, 1e-10),
]


@pytest.mark.parametrize(
    ("run", "steps", "order", "tolerance", "energy"),
    [pytest.param(*case[1:], id=case[0]) for case in CONVERGENCE],
)
def test_convergence_order_on_a_single_element(run, steps, order, tolerance, energy):
    results = [run(float(h)) for h in steps]
    errors = [e for e, _ in results]
    assert fitted_order(steps, errors) == pytest.approx(order, abs=tolerance), errors
    assert max(b for _, b in results) < energy


def test_implicit_cooldown_error_at_long_steps():
    # K, at steps of up to 1 s on a 4 s time constant (0.057 K; 0.049 K when frames every
    # second also cut the steps, before frames were interpolated)
    assert implicit_cooldown_error(1.0)[0] < 0.06


def test_cooldown_tracking_steps_grow_only_where_their_error_allows(monkeypatch):
    """While anything is above Tg the cooldown's steps stay at TRACKING_MAX_STEP unless a
    step's error (its trapezoidal stage against its cubic), grown as the step's cube, is
    within TRACKING_TOLERANCE: then they double, at most, as long as it stays so. On a
    1,440-element block at 1e-3 K: fewer steps, some of 4 s, frames and bond times within
    a hundredth of the 1 s steps', the energy balance closed."""
    from gcode_dem.stepping import cooldown

    cap, tol = cooldown._cap_after, cooldown.TRACKING_TOLERANCE
    assert cap(1.0, 2 * tol) == 1.0  # over the tolerance: 1 s
    assert cap(1.0, tol / 8) == 2.0  # twice as long: 8 times the error
    assert cap(1.0, 1e-12) == 2.0  # never more than twice the last step
    assert cap(4.0, tol) == 4.0 and cap(4.0, tol / 8) == 8.0
    tracking: list[float] = []
    inner = cooldown.Cooldown._step

    def step(self, t, h, recurs):  # noqa: ANN001, ANN202
        if self.observers.record.tracking_tg:
            tracking.append(h)
        return inner(self, t, h, recurs)

    monkeypatch.setattr(cooldown.Cooldown, "_step", step)
    tp, runs, counts = gd.rectangle(10, 12, 12), [], []
    for tolerance in (0.0, 1e-3):
        monkeypatch.setattr(cooldown, "TRACKING_TOLERANCE", tolerance)
        tracking.clear()
        runs.append(gd.simulate(tp))
        counts.append((len(tracking), max(tracking)))
    assert counts[0][1] == cooldown.TRACKING_MAX_STEP and counts[1][1] == 4.0, counts
    assert counts[1][0] < 0.8 * counts[0][0], counts
    fixed, grown = runs
    assert np.nanmax(np.abs(grown.temperature.values - fixed.temperature.values)) < 0.02
    bonds = np.abs(grown.contact_bond_time.values - fixed.contact_bond_time.values)
    assert np.nanmax(bonds) < 0.02
    assert abs(grown.attrs["energy_balance_relative_error"]) < 1e-9


def test_radiation_cools_faster_and_balances_energy():
    plain = gd.run_model(single_element_model(dt=1e-4, convection_coefficient=0.0))
    hot = gd.run_model(single_element_model(dt=1e-4, convection_coefficient=0.0, radiation=True))
    assert hot.temperature.values[-1, 0] < plain.temperature.values[-1, 0]
    assert hot.attrs["energy_balance_relative_error"] < 1e-9
    assert hot.attrs["energy_lost_to_air"] > 0


def two_element_network(conductance: float, capacity: float) -> Network:
    return Network(
        capacity=np.full(2, capacity),
        first=np.array([0]),
        second=np.array([1]),
        conductance=np.array([conductance]),
        plate_conductance=np.zeros(2),
        face_convection=np.zeros(2),
        face_radiation=np.zeros(2),
        face_area=np.full(2, 8.4e-8),
    )


def test_two_insulated_elements_reach_the_mean():
    g, c = 1.6e-4, 7.5e-5
    net = two_element_network(g, c)
    params = gd.Parameters(cooldown=6.0, plate_temperature=298.0, method="euler")
    sched = Schedule(
        print_end=0.0, end=6.0, output_times=np.linspace(0, 6, 61), instants=np.zeros(6)
    )
    sink = MemorySink()
    t_dep = np.array([493.0, 393.0])
    energy, _ = run(Problem(net, np.zeros(2), t_dep, sched, params, 1e-4), Observers(sink))
    temps = np.array(sink.frames)
    assert np.allclose(temps.mean(axis=1), 443.0, rtol=0, atol=1e-8)  # conserved to round-off
    # the difference decays as exp(-2 G t / C)
    diff = temps[:, 0] - temps[:, 1]
    want = 100.0 * np.exp(-2 * g / c * np.array(sink.times))
    assert np.allclose(diff, want, atol=0.05)
    assert temps[-1] == pytest.approx([443.0, 443.0], abs=1e-6)
    assert energy.relative_error < 1e-10
    assert energy.lost_to_air == 0 and energy.from_plate == 0


def test_column_reaches_series_resistance_steady_state():
    layers = 5
    params = gd.Parameters(
        plate_cooling_rate=0.0,
        cooldown=150.0,
        convection_coefficient=2000.0,
        output_interval_cooling=10.0,
    )
    model = gd.build_model(gd.rectangle(layers, 1, 1, params), params)
    # only the top element convects (its five open faces): a chain of series resistances
    conv = np.zeros(layers)
    conv[-1] = model.network.face_convection[-1]
    net = dataclasses.replace(model.network, face_convection=conv)
    model = dataclasses.replace(model, network=net)
    ds = gd.run_model(model)
    gp = net.plate_conductance[0]
    g = net.conductance[0]
    ga = 5 * conv[-1]
    tp, ta = params.plate_temperature, params.ambient_temperature
    q = (tp - ta) / (1 / gp + (layers - 1) / g + 1 / ga)
    want = tp - q * (1 / gp + np.arange(layers) / g)
    assert np.allclose(net.conductance, g)  # all equal
    assert ds.temperature.values[-1] == pytest.approx(want, abs=1e-6)
    assert ds.attrs["energy_balance_relative_error"] < 1e-9


def test_energy_balance_closes_on_dataset_1(paper_results):
    ds = paper_results[1]
    assert ds.attrs["energy_balance_relative_error"] < 1e-9
    stored = ds.attrs["energy_stored"]
    # stored energy agrees with the last frame
    c = gd.build_model(gd.paper_dataset(1)).network.capacity
    last = ds.temperature.values[-1]
    assert stored == pytest.approx(
        float(np.sum(c * (last - ds.attrs["ambient_temperature"]))), rel=1e-12
    )
    assert ds.attrs["energy_deposited"] == pytest.approx(
        float(np.sum(c * (493.0 - 298.0))), rel=1e-12
    )


def test_sphere_quantities_follow_equations_1_to_7():
    model = gd.build_model(gd.rectangle(1, 1, 2))
    p = model.params
    r = p.layer_height / 2
    a = 4 * math.pi * r**2
    v = 4 / 3 * math.pi * r**3
    ac = a / 6
    length = r / 3
    assert model.network.capacity[0] == pytest.approx(p.density * v * p.specific_heat)
    assert model.network.conductance[0] == pytest.approx(p.conductivity * ac / length)
    assert model.network.plate_conductance[0] == pytest.approx(p.plate_conductivity * ac / length)
    assert model.network.face_convection[0] == pytest.approx(p.convection_coefficient * ac)


def test_time_above_tg_of_a_single_element():
    model = single_element_model(dt=1e-5, cooldown=1.5)
    ds = gd.run_model(model)
    p = model.params
    net = model.network
    gp, ga = net.plate_conductance[0], 5 * net.face_convection[0]
    t_inf = (gp * p.plate_temperature + ga * p.ambient_temperature) / (gp + ga)
    tau = net.capacity[0] / (gp + ga)
    assert t_inf < p.glass_transition_temperature
    crossing = tau * np.log(
        (p.deposition_temperature - t_inf) / (p.glass_transition_temperature - t_inf)
    )
    assert float(ds.time_above_tg[0]) == pytest.approx(crossing, rel=1e-3)
    assert float(ds.last_below_tg_time[0]) == pytest.approx(crossing, rel=1e-3)
    assert np.isnan(ds.reheat_peak_temperature[0])


def test_reheating_by_a_later_neighbour():
    # 80 ms per element, 1 ms steps; frames every millisecond to see the peak
    params = gd.Parameters(
        cooldown=2.0,
        extruder_speed=0.005,
        time_step=1e-3,
        output_interval_printing=1e-3,
        output_interval_cooling=1e-3,
        method="euler",
    )
    ds = gd.simulate(gd.rectangle(2, 1, 1, params), params)  # the second lands on the first
    first = ds.temperature.values[:, 0]
    t_second = float(ds.deposition_time[1])
    before = first[ds.time.values < t_second][-1]
    peak = float(ds.reheat_peak_temperature[0])
    assert before < peak < 493.0
    assert peak == pytest.approx(np.nanmax(first[ds.time.values >= t_second]), abs=0.05)
    sparse_frames = dataclasses.replace(
        params, output_interval_printing=0.1, output_interval_cooling=1.0
    )
    coarse = gd.simulate(gd.rectangle(2, 1, 1, sparse_frames), sparse_frames)
    # the same peak with frames 100x sparser: it is not taken from the frames
    assert float(coarse.reheat_peak_temperature[0]) == pytest.approx(peak, abs=1e-3)
    assert np.isnan(ds.reheat_peak_temperature[1])  # the top one only cools
    # both were above Tg until they fell below it for good, within the 20 s run
    longer = dataclasses.replace(sparse_frames, cooldown=20.0)
    end = gd.simulate(gd.rectangle(2, 1, 1, longer), longer)
    assert np.all(np.isfinite(end.last_below_tg_time.values))
    assert np.allclose(
        end.time_above_tg.values, end.last_below_tg_time.values - end.deposition_time.values
    )


def test_conjugate_gradients_path_matches_the_direct_solver(monkeypatch):
    """Parts above DIRECT_SOLVE_LIMIT solve their implicit steps by CG: same answer."""
    from gcode_dem.stepping import kernels

    tp = gd.rectangle(3, 5, 5)
    p = gd.Parameters(cooldown=60.0)
    direct = gd.simulate(tp, p)
    monkeypatch.setattr(kernels, "DIRECT_SOLVE_LIMIT", 0)
    iterative = gd.simulate(tp, p)
    assert np.allclose(
        iterative.temperature.values, direct.temperature.values, atol=1e-6, equal_nan=True
    )
    assert iterative.attrs["energy_balance_relative_error"] < 1e-8


def test_jacobi_cg_solves_with_held_rows():
    """The stepping's own conjugate gradients (kernels.jacobi_cg) against a direct solve of
    the same system with the held rows removed; the padding is left zero."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from gcode_dem.stepping.kernels import jacobi_cg, product_adder

    K = gd.build_model(gd.rectangle(3, 6, 6)).problem.conductance_matrix
    n = K.shape[0]
    rng = np.random.default_rng(3)
    coef = 2.0 * np.asarray(K.sum(axis=1)).ravel() + rng.uniform(1e-4, 1e-3, n)
    held = np.sort(rng.choice(n, 10, replace=False))
    free = np.setdiff1d(np.arange(n), held)
    b = rng.uniform(0.1, 1.0, n)
    b[held] = 0.0
    pad = np.zeros(n + 5)  # longer than the system, as the stepping's state buffer is
    K_pad = sp.csr_array((K.data, K.indices, K.indptr), shape=(n, n + 5))
    x = jacobi_cg(product_adder(-0.5 * K_pad), coef, b, np.zeros(n), pad, 1e-12, held)
    A = (sp.diags_array(coef) - 0.5 * K).tocsr()[free][:, free]
    want = spla.spsolve(A.tocsc(), b[free])
    assert np.allclose(x[free], want, rtol=1e-10, atol=0)
    assert np.all(x[held] == 0.0) and not pad.any()
    assert not jacobi_cg(product_adder(-0.5 * K_pad), coef, np.zeros(n), b, pad, 1e-12).any()


def test_jacobi_cg_local_rows_first_solve_the_same_system_in_fewer_products():
    """A first residual concentrated around held rows (multirate's slow solves: the heat of
    the fast set's new depositions): solved on the rows around them first (LocalRows), the
    solve reaches the direct solution to its tolerance in fewer products of the whole
    matrix, and leaves its scratch vectors zero."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from gcode_dem.stepping.kernels import LocalRows, jacobi_cg, product_adder
    from gcode_dem.stepping.multirate import LOCAL_RINGS, rings_around

    K = gd.build_model(gd.rectangle(12, 12, 12)).problem.conductance_matrix
    n = K.shape[0]
    coef = 0.5 * np.asarray(K.sum(axis=1)).ravel() + 2e-3  # C/h + D/2, h about 0.25 s
    held = np.arange(n - 100, n - 40)  # the top layer's newest rows: the fast ones
    free = np.setdiff1d(np.arange(n), held)
    A = (sp.diags_array(coef) - 0.5 * K).tocsr()
    want = np.zeros(n)
    want[free] = 380.0 + 20.0 * np.sin(np.arange(len(free)) / 50.0)
    b = A @ want
    b[held] = 0.0
    want[free] = spla.spsolve(A[free][:, free].tocsc(), b[free])
    guess = want.copy()
    near = rings_around(K, held, 2, n, np.zeros(n, bool))[0]
    guess[near] += 1.5  # the guess is off next to the held rows only
    in_set = np.zeros(n, bool)
    rows, touched = rings_around(K, held, LOCAL_RINGS, n, in_set)
    assert not in_set.any() and set(near) <= set(rows) and set(rows) < set(touched)
    half = -0.5 * K
    products, solutions, pad = [], [], np.zeros(n)
    for local in (None, LocalRows(half, rows, touched, pad)):
        count = [0]
        inner = product_adder(half)

        def add(v, out, inner=inner, count=count):  # noqa: ANN001, ANN202
            count[0] += 1
            inner(v, out)

        x = jacobi_cg(add, coef, b, guess, np.zeros(n), 1e-9, held, local=local)
        products.append(count[0])
        solutions.append(x)
    assert not pad.any()
    for x in solutions:
        assert np.abs(x - want).max() < 1e-5 and np.all(x[held] == 0.0)
    assert products[1] <= products[0] - 2, products


def test_jacobi_cg_leaves_no_power_in_its_residual():
    """Stopped early, the solve still conserves energy: its residual sums to zero (the
    power it would create or lose), whatever the tolerance, held rows or not."""
    import scipy.sparse as sp

    from gcode_dem.stepping.kernels import jacobi_cg, product_adder

    K = gd.build_model(gd.rectangle(3, 6, 6)).problem.conductance_matrix
    n = K.shape[0]
    rng = np.random.default_rng(5)
    # C/h + D/2 with a little exchange with air: the K terms cancel in a row sum
    coef = 0.5 * np.asarray(K.sum(axis=1)).ravel() + rng.uniform(1e-3, 1e-2, n)
    for held in (None, np.sort(rng.choice(n, 10, replace=False))):
        b = rng.uniform(0.1, 1.0, n)
        if held is not None:
            b[held] = 0.0
        free = np.ones(n, bool)
        if held is not None:
            free[held] = False
        A = (sp.diags_array(coef) - 0.5 * K).tocsr()
        x = jacobi_cg(product_adder(-0.5 * K), coef, b, np.zeros(n), np.zeros(n), 1e-3, held)
        r = (b - A @ np.where(free, x, 0.0))[free]
        assert np.linalg.norm(r) > 1e-6 * np.linalg.norm(b)  # stopped early, truly
        assert abs(r.sum()) < 1e-12 * np.abs(b).sum()


@pytest.mark.parametrize(
    "changes",
    [
        {},
        {"plate_temperature": 293.15},
        {"ambient_temperature": 350.0},
        {"plate_cooling_rate": 1e3},
    ],
)
def test_plate_temperature_at_one_time_is_the_ramp_of_the_array_version(changes):
    from gcode_dem.stepping.events import plate_temperature, plate_temperature_at

    p = gd.Parameters(**changes)
    print_end = 100.0
    end = print_end + 2 * p.plate_cooling_duration()
    times = np.concatenate([np.linspace(-5.0, end, 2001), [print_end]])
    ramp = plate_temperature(times, print_end, p)
    one = np.array([plate_temperature_at(float(t), print_end, p) for t in times])
    assert np.array_equal(one, ramp)  # (the same arithmetic: to the bit)
    gap = p.plate_temperature - p.ambient_temperature
    want = p.plate_temperature - np.sign(gap) * np.minimum(
        p.plate_cooling_rate * np.clip(times - print_end, 0.0, None), abs(gap)
    )
    assert one == pytest.approx(want, abs=1e-9)
    assert one[-1] == p.plate_temperature and one[-2] == p.ambient_temperature
