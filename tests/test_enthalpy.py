"""Temperature-dependent specific heat: the enthalpy and its inverse, a single element
against its closed-form cooling with a linear cp(T), two elements conserving enthalpy,
constant tables reproducing constant cp, the step's accuracy, bad tables."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import run_cli
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq
from test_analytic import fitted_order, single_element_model, two_element_network

import gcode_dem as gd
from gcode_dem.dataset import MemorySink
from gcode_dem.enthalpy import Enthalpy, parse_table
from gcode_dem.network import Network
from gcode_dem.stepping import Observers, Problem, Schedule, run

LINEAR = "300:1200, 500:2400"  # cp = 6 T - 600 J/(kg K) over the whole cooling


@st.composite
def tables(draw):
    n = draw(st.integers(2, 6))
    temps = np.cumsum(draw(st.lists(st.floats(1.0, 200.0), min_size=n, max_size=n))) + 200.0
    cps = draw(st.lists(st.floats(300.0, 5000.0), min_size=n, max_size=n))
    return Enthalpy(temps, np.array(cps))


@settings(max_examples=200, deadline=None)
@given(tables(), st.floats(100.0, 1500.0))
def test_enthalpy_inverts_and_differentiates_to_cp(table, T):
    h = table.enthalpy(np.array([T]))
    assert table.temperature(h)[0] == pytest.approx(T, rel=1e-12, abs=1e-9)
    d = 1e-4
    slope = (table.enthalpy(np.array([T + d])) - table.enthalpy(np.array([T - d])))[0] / (2 * d)
    assert slope == pytest.approx(float(np.interp(T, table.T, table.cp)), rel=1e-4)


def exact_linear_cp(model, t):
    """T(t) of one element with cp = a + b T: m (a + b T) dT/dt = -G (T - T_inf), so
    m [alpha ln(u / u0) + b (u - u0)] = -G t with u = T - T_inf, alpha = a + b T_inf."""
    p, net = model.params, model.network
    gp, ga = net.plate_conductance[0], 5 * net.face_convection[0]
    g = gp + ga
    t_inf = (gp * p.plate_temperature + ga * p.ambient_temperature) / g
    b = 6.0
    alpha = -600.0 + b * t_inf
    m = net.mass[0]
    u0 = p.deposition_temperature - t_inf

    def solve(time):
        f = lambda u: m * (alpha * np.log(u / u0) + b * (u - u0)) + g * time  # noqa: E731
        return t_inf + brentq(f, 1e-12, u0)

    return np.array([solve(x) for x in t])


def test_single_element_with_linear_cp_follows_the_closed_form():
    model = single_element_model(dt=1e-5, specific_heat_table=LINEAR)
    ds = gd.run_model(model)
    got, want = ds.temperature.values[:, 0], exact_linear_cp(model, ds.time.values)
    assert np.max(np.abs(got - want)) < 0.01
    assert ds.attrs["energy_balance_relative_error"] < 1e-9
    # and it is not the constant-cp curve: cp matters
    const = gd.run_model(single_element_model(dt=1e-5)).temperature.values[:, 0]
    assert np.max(np.abs(const - want)) > 5.0


def test_linear_cp_converges_at_first_order():
    steps = [4e-3, 2e-3, 1e-3, 5e-4]
    errors = []
    for h in steps:
        model = single_element_model(dt=h, cooldown=0.2, specific_heat_table=LINEAR)
        ds = gd.run_model(model)
        errors.append(
            np.max(np.abs(ds.temperature.values[:, 0] - exact_linear_cp(model, ds.time.values)))
        )
        assert ds.attrs["energy_balance_relative_error"] < 1e-9
    assert fitted_order(steps, errors) == pytest.approx(1.0, abs=0.1), errors


def test_two_insulated_elements_conserve_enthalpy():
    """They end at the temperature that holds their enthalpy, not at the mean."""
    g, m = 1.6e-4, 4.2e-8
    table = parse_table("300:1000, 500:3000")
    base = two_element_network(g, m * table.minimum)
    net = Network(**{**base.__dict__, "enthalpy": table, "mass": np.full(2, m)})
    params = gd.Parameters(cooldown=6.0, plate_temperature=298.0, method="euler")
    sched = Schedule(
        print_end=0.0, end=6.0, output_times=np.linspace(0, 6, 61), instants=np.zeros(6)
    )
    sink = MemorySink()
    t_dep = np.array([493.0, 393.0])
    energy, _ = run(Problem(net, np.zeros(2), t_dep, sched, params, 1e-4), Observers(sink))
    temps = np.array(sink.frames)
    total = table.enthalpy(temps).sum(axis=1)
    np.testing.assert_allclose(total, table.enthalpy(t_dep).sum(), rtol=1e-12)
    t_final = table.temperature(np.array([table.enthalpy(t_dep).mean()]))[0]
    assert temps[-1] == pytest.approx([t_final, t_final], abs=1e-6)
    assert abs(t_final - 443.0) > 5.0  # cp grows with T: the hot one gives more
    assert energy.relative_error < 1e-10


def test_constant_table_reproduces_constant_cp():
    tp = gd.rectangle(3, 8, 6)
    p = dict(method="euler", cooldown=60.0, time_step=0.008)
    ref = gd.simulate(tp, gd.Parameters(**p))
    got = gd.simulate(tp, gd.Parameters(**p, specific_heat_table="250:1800, 600:1800"))
    assert np.nanmax(np.abs(got.temperature.values - ref.temperature.values)) < 1e-9
    np.testing.assert_allclose(got.contact_healing.values, ref.contact_healing.values, atol=1e-12)


TABLES = {
    "cp": {"specific_heat_table": "300:1300, 333:1700, 400:2000, 500:2300"},
    "cp and k": {
        "specific_heat_table": "300:1300, 333:1700, 400:2000, 500:2300",
        "conductivity_table": "300:0.10, 400:0.16, 500:0.30",
    },
}


@pytest.fixture(scope="module", params=list(TABLES))
def tabled_reference(request):
    """A small block with property tables, 30 s of cooling: Euler at 1/200 of the
    stability limit, the fine explicit reference."""
    tp = gd.rectangle(3, 6, 5)
    p = gd.Parameters(cooldown=30.0, **TABLES[request.param])
    limit = gd.build_model(tp, p).problem.stability_limit
    fine = gd.simulate(tp, dataclasses.replace(p, method="euler", time_step=limit / 200))
    return tp, p, fine


@pytest.mark.parametrize("method", ["auto", "heun+trbdf2", "multirate", "euler+trbdf2"])
def test_every_method_with_tables_stays_within_half_a_kelvin(tabled_reference, method):
    """Heun's steps while printing (Euler's for euler+trbdf2), then the implicit cooldown
    with capacities and conductances following the tables: within 0.5 K of the fine
    reference at every frame, the energy balance closed."""
    tp, p, fine = tabled_reference
    got = gd.simulate(tp, dataclasses.replace(p, method=method))
    assert np.nanmax(np.abs(got.temperature.values - fine.temperature.values)) < 0.5
    assert got.attrs["energy_balance_relative_error"] < 1e-9


def test_table_from_a_csv_file(tmp_path):
    path = tmp_path / "cp.csv"
    path.write_text("temperature_K,cp_J_per_kgK\n300,1200\n500,2400\n")
    table = parse_table(str(path))
    np.testing.assert_array_equal(table.T, [300.0, 500.0])
    assert table(np.array([400.0]))[0] == pytest.approx(1800.0)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("300:1200", "at least two points"),
        ("400:1200, 300:1500", "must increase"),
        ("300:1200, 400:-5", "must be positive"),
        ("300:1200, 400:abc", "expected TEMPERATURE, VALUE"),
        ("{dir}/missing.csv", "cannot read"),
    ],
)
def test_bad_tables_one_line(tmp_path, value, message):
    r = run_cli(
        "rectangle",
        "--dataset",
        "1",
        "--set",
        f"specific_heat_table={value.format(dir=tmp_path)}",
        "-o",
        str(tmp_path / "r.nc"),
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines


# --------------------------------------------------------------------------- k(T)
def test_two_elements_with_a_conductivity_table_follow_the_ode():
    """Two insulated equal elements, k linear in T, each half of the contact at its own
    element's temperature: against the ODE solved to 1e-10 by scipy."""
    from scipy.integrate import solve_ivp

    c, la = 7.5e-5, 800.0  # J/K; length / contact area, 1/m (a 0.4 mm sphere)
    table = parse_table("300:0.05, 500:0.45", "conductivity_table")
    g_max = 2.0 / (2 * la / 0.45)
    base = two_element_network(g_max, c)
    net = Network(
        **{**base.__dict__, "conductivity_table": table, "half_length_area": np.full(2, la)}
    )
    params = gd.Parameters(cooldown=2.0, plate_temperature=298.0, method="euler")
    times = np.linspace(0, 2, 41)
    sched = Schedule(print_end=0.0, end=2.0, output_times=times, instants=np.zeros(6))
    sink = MemorySink()
    t_dep = np.array([493.0, 313.0])
    energy, _ = run(Problem(net, np.zeros(2), t_dep, sched, params, 1e-5), Observers(sink))
    got = np.array(sink.frames)

    def rhs(t, T):
        k = np.interp(T, table.T, table.cp)
        g = 2.0 / (la / k[0] + la / k[1])
        return [g * (T[1] - T[0]) / c, g * (T[0] - T[1]) / c]

    want = solve_ivp(rhs, (0, 2), t_dep, t_eval=times, rtol=1e-10, atol=1e-10).y.T
    assert np.max(np.abs(got - want)) < 0.02
    np.testing.assert_allclose(got.sum(axis=1), t_dep.sum(), rtol=1e-13)
    assert energy.relative_error < 1e-10
    # the exchange is still going on at the first frame
    assert abs(got[1, 0] - got[1, 1]) > 10.0  # (not yet equal at 0.05 s)


def test_constant_conductivity_table_reproduces_constant_k():
    tp = gd.rectangle(3, 8, 6)
    p = dict(method="euler", cooldown=30.0, time_step=0.004)
    ref = gd.simulate(tp, gd.Parameters(**p))
    got = gd.simulate(tp, gd.Parameters(**p, conductivity_table="250:0.13, 600:0.13"))
    assert np.nanmax(np.abs(got.temperature.values - ref.temperature.values)) < 1e-9
    both = gd.simulate(
        tp, gd.Parameters(**p, conductivity_table="300:0.1, 500:0.3", specific_heat_table=LINEAR)
    )
    assert both.attrs["energy_balance_relative_error"] < 1e-9


def test_bad_conductivity_table(tmp_path):
    r = run_cli(
        "rectangle",
        "--dataset",
        "1",
        "--set",
        "conductivity_table=300:0.1",
        "-o",
        str(tmp_path / "r.nc"),
    )
    assert r.returncode == 2 and "conductivity_table" in r.stderr and "two points" in r.stderr


# --------------------------------------------------------------------------- Heun's steps
def test_linear_cp_with_heun_converges_at_second_order():
    steps = [8e-3, 4e-3, 2e-3, 1e-3]
    errors = []
    for h in steps:
        model = single_element_model(
            dt=h, cooldown=0.2, method="heun+trbdf2", specific_heat_table=LINEAR
        )
        ds = gd.run_model(model)
        exact = exact_linear_cp(model, ds.time.values)
        errors.append(np.max(np.abs(ds.temperature.values[:, 0] - exact)))
        assert ds.attrs["energy_balance_relative_error"] < 1e-12
    assert fitted_order(steps, errors) == pytest.approx(2.0, abs=0.15), errors


def test_constant_tables_reproduce_heun():
    tp = gd.rectangle(3, 8, 6)
    p = dict(method="heun+trbdf2", cooldown=2.0, time_step=0.002)  # (explicit for 3 s)
    ref = gd.simulate(tp, gd.Parameters(**p))
    for table in (
        {"specific_heat_table": "250:1800, 600:1800"},
        {"conductivity_table": "250:0.13, 600:0.13"},
    ):
        got = gd.simulate(tp, gd.Parameters(**p, **table))
        assert np.nanmax(np.abs(got.temperature.values - ref.temperature.values)) < 1e-9


def test_euler_with_a_table_stays_within_half_a_kelvin():
    tp = gd.rectangle(3, 8, 6)
    table = "300:1300, 333:1700, 400:2000, 500:2300"
    p = dict(cooldown=3.0, specific_heat_table=table, conductivity_table="300:0.1, 500:0.3")
    run_euler = gd.simulate(tp, gd.Parameters(method="euler", **p))
    dt = run_euler.attrs["time_step_used"]
    fine = gd.simulate(tp, gd.Parameters(method="euler", time_step=dt / 10, **p))
    assert np.nanmax(np.abs(run_euler.temperature.values - fine.temperature.values)) < 0.5


@pytest.mark.parametrize(
    "table",
    [{"specific_heat_table": "250:1800, 600:1800"}, {"conductivity_table": "250:0.13, 600:0.13"}],
)
def test_constant_tables_reproduce_the_default_method(table):
    """Heun's steps, then the implicit cooldown: a constant table changes nothing. (With a
    table the default is Heun's: the third-order method below 20,000 elements gives way to
    it, its tabled kernel.)"""
    tp = gd.rectangle(3, 8, 6)
    ref = gd.simulate(tp, gd.Parameters(cooldown=60.0, method="heun+trbdf2"))
    got = gd.simulate(tp, gd.Parameters(cooldown=60.0, **table))
    assert got.attrs["method"] == ref.attrs["method"] == "heun+trbdf2"
    assert got.attrs["n_steps"] == ref.attrs["n_steps"]
    assert np.nanmax(np.abs(got.temperature.values - ref.temperature.values)) < 1e-9


def test_a_tabled_run_resumes_to_the_uninterrupted_result(tmp_path, monkeypatch):
    """The cooldown's lagged capacities and conductances are part of its checkpoint."""
    from test_checkpoint import Crash, crash_after_checkpoint

    tp = gd.rectangle(3, 6, 5)
    p = gd.Parameters(cooldown=60.0, checkpoint_interval=1e6, **TABLES["cp and k"])
    ref = gd.simulate(tp, dataclasses.replace(p, checkpoint_interval=0.0))
    out = tmp_path / "r.nc"
    t_save = ref.attrs["print_end_time"] + 20.0
    with monkeypatch.context() as m:
        crash_after_checkpoint(m, t_save, t_save + 10.0)
        with pytest.raises(Crash):
            gd.simulate(tp, p, output=out)
    got = gd.simulate(tp, p, output=out, resume=True)
    got_t = got.temperature.values  # (the file's float32: ref rounded to it)
    np.testing.assert_array_equal(got_t, ref.temperature.values.astype(got_t.dtype))
    assert got.attrs["energy_balance_relative_error"] < 1e-9
