"""Parameters: Table 1 defaults, variation, TOML, validation."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gcode_dem as gd
from gcode_dem.parameters import UNITS
from gcode_dem.stepping.driver import method_name


def test_defaults_are_table_1():
    p = gd.Parameters()
    assert p.extruder_speed == 0.05
    assert p.layer_height == 0.0004
    assert p.deposition_temperature == 493
    assert p.ambient_temperature == 298
    assert p.specific_heat == 1800
    assert p.density == 1240
    assert p.plate_temperature == 333
    assert p.plate_cooling_rate == 0.08334
    assert p.conductivity == 0.13
    assert p.plate_conductivity == 0.8
    assert p.characteristic_length_ratio == pytest.approx(1 / 3)
    assert p.radiation is False


def test_every_parameter_has_a_unit_and_attrs_are_netcdf_safe():
    p = gd.Parameters()
    names = {f.name for f in dataclasses.fields(p)}
    assert names == set(UNITS)
    for key, value in p.as_attrs().items():
        assert isinstance(value, str | int | float), key


def test_frozen_and_replace():
    p = gd.Parameters()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.density = 1  # type: ignore[misc]
    q = dataclasses.replace(p, density=1000.0)
    assert q.density == 1000.0 and p.density == 1240.0


def test_overrides_from_strings():
    p = gd.Parameters().with_overrides(
        {"conductivity": "0.2", "radiation": "on", "time_step": "none"}
    )
    assert p.conductivity == 0.2 and p.radiation is True and p.time_step is None


def test_toml(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[parameters]\nconductivity = 0.2\nradiation = true\n")
    p = gd.Parameters.from_toml(f)
    assert p.conductivity == 0.2 and p.radiation
    g = tmp_path / "flat.toml"
    g.write_text("density = 1000\n")
    assert gd.Parameters.from_toml(g).density == 1000.0


@pytest.mark.parametrize(
    ("changes", "name"),
    [
        ({"conductivity": 0.0}, "conductivity"),
        ({"conductivity": -0.1}, "conductivity"),
        ({"density": 0.0}, "density"),
        ({"layer_height": -1e-4}, "layer_height"),
        ({"deposition_temperature": 290.0}, "deposition_temperature"),
        ({"plate_conductivity": float("nan")}, "plate_conductivity"),
        ({"emissivity": 2.0}, "emissivity"),
        ({"time_step": 0.0}, "time_step"),
        ({"plate_cooling_rate": 0.0}, "cooldown"),
    ],
)
def test_bad_values_name_the_parameter(changes, name):
    with pytest.raises(gd.ParameterError) as info:
        gd.Parameters(**changes)
    assert info.value.name == name
    assert name in str(info.value)


def test_unknown_and_malformed(tmp_path):
    with pytest.raises(gd.ParameterError, match="unknown parameter"):
        gd.Parameters().with_overrides({"conductivty": "1"})
    with pytest.raises(gd.ParameterError, match="must be a number"):
        gd.Parameters().with_overrides({"density": "heavy"})
    bad = tmp_path / "bad.toml"
    bad.write_text("conductivity = = 1\n")
    with pytest.raises(gd.ParameterError, match="malformed TOML"):
        gd.Parameters.from_toml(bad)
    with pytest.raises(gd.ParameterError, match="no such file"):
        gd.Parameters.from_toml(tmp_path / "missing.toml")


def test_unstable_step_is_refused():
    p = gd.Parameters(time_step=0.5)
    with pytest.raises(gd.ParameterError, match="stability limit") as info:
        gd.build_model(gd.rectangle(2, 2, 2, p), p)
    assert info.value.name == "time_step"


def test_default_steps():
    # the paper's method: the deposition interval, at most a fifth of the stability limit
    euler = gd.Parameters(method="euler")
    model = gd.build_model(gd.paper_dataset(1, euler), euler)
    assert model.time_step == pytest.approx(0.0004 / 0.05)
    slow = gd.Parameters(extruder_speed=0.001, method="euler")  # 0.4 s per element
    model = gd.build_model(gd.rectangle(2, 3, 3, slow), slow)
    assert model.time_step == pytest.approx(model.network.stability_limit(493.0) / 5)
    # the default method steps at a fourth of the limit (10 ms: one step per 8 ms
    # deposition interval), whatever the interval
    model = gd.build_model(gd.paper_dataset(1))
    assert model.params.method == "rk3+trbdf2"
    assert model.time_step == pytest.approx(model.network.stability_limit(493.0) / 4)
    assert 0.0004 / 0.05 < model.time_step < 0.011
    # where Heun's steps at a tenth take fewer flux evaluations (two a step against three,
    # one step per deposition either way): 2 ms per element, a tenth of the limit 4 ms
    fast = gd.Parameters(extruder_speed=0.2)
    model = gd.build_model(gd.paper_dataset(1, fast), fast)
    assert model.params.method == "heun+trbdf2"
    assert model.time_step == pytest.approx(model.network.stability_limit(493.0) / 10)
    # Heun's steps at a tenth of the limit while printing (about 4 ms)
    p = gd.Parameters(method="heun+trbdf2")
    model = gd.build_model(gd.paper_dataset(1, p), p)
    assert model.time_step == pytest.approx(model.network.stability_limit(493.0) / 10)
    assert 3.9e-3 < model.time_step < 4.2e-3
    # with a property table the third-order method gives way to Heun's, at its step
    p = gd.Parameters(specific_heat_table="250:1800, 600:2200")
    model = gd.build_model(gd.paper_dataset(1, p), p)
    assert method_name(model.problem) == "heun+trbdf2"
    assert model.time_step == pytest.approx(model.network.stability_limit(493.0) / 10)
    # its Euler variant at a fortieth (about 1 ms)
    p = gd.Parameters(method="euler+trbdf2")
    model = gd.build_model(gd.paper_dataset(1, p), p)
    assert model.time_step == pytest.approx(model.network.stability_limit(493.0) / 40)


def test_every_field_declares_its_check_and_each_check_refuses_the_wrong_kind():
    from gcode_dem.parameters import Check

    for f in dataclasses.fields(gd.Parameters):
        assert isinstance(f.metadata["check"], Check), f.name
        kind = f.metadata["check"].kind
        wrong = {"choice": "nonsense", "flag": 1, "number": "1.0", "integer": 1.5, "name": 5}[kind]
        with pytest.raises(gd.ParameterError) as info:
            gd.Parameters(**{f.name: wrong})
        assert info.value.name == f.name


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("emissivity", -0.1, "must lie in [0, 1]"),
        ("contact_tolerance", 0.41, "must lie in [0, 0.41)"),
        ("contact_area_fraction", 0.0, "must lie in (0, 1]"),
        ("output_complevel", 10, "must lie in [0, 9]"),
        ("cooldown", -1.0, "must lie in [0, 1e+07], got -1.0 s"),
        ("conductivity", 5e3, "must lie in (0, 1000], got 5000.0 W m-1 K-1"),
        ("hot_rings", 0, "must lie in (0, 100]"),
        ("density", float("inf"), "must be finite"),
        ("track_bonds", None, "must not be empty"),
    ],
)
def test_ranges_are_checked_at_their_ends(name, value, message):
    with pytest.raises(gd.ParameterError, match=re.escape(message)):
        gd.Parameters(**{name: value})


FIELDS = [f.name for f in dataclasses.fields(gd.Parameters)]
ANY_VALUE = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
    st.sampled_from(["nan", "inf", "-inf", "1e999", "-0", "none", "auto", "true", " 3 ", "0x10"]),
    st.lists(st.integers(), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(FIELDS), value=ANY_VALUE)
def test_any_value_of_any_field_is_a_parameter_or_one_line_naming_it(name, value):
    """As from a TOML file (any type) or ``--set`` (a string): accepted, or one line."""
    for given_value in (value, str(value)):
        try:
            p = gd.Parameters().with_overrides({name: given_value})
        except gd.ParameterError as exc:
            message = str(exc)
            # (a check across fields, such as cooldown's, names both)
            named = name in message or name.replace("_", " ") in message
            assert message.startswith("parameter ") and named and "\n" not in message
            continue
        got = getattr(p, name)
        if isinstance(got, float):
            assert math.isfinite(got)


PHYSICAL = [  # (field, low, high) over the range of every material and printer
    ("conductivity", 0.01, 1000.0),
    ("specific_heat", 100.0, 1e5),
    ("density", 10.0, 1e5),
    ("convection_coefficient", 0.0, 1e4),
    ("plate_conductivity", 0.01, 1000.0),
    ("deposition_temperature", 350.0, 1500.0),
    ("plate_temperature", 250.0, 500.0),
    ("extruder_speed", 0.001, 10.0),
    ("reptation_time", 1e-6, 1e7),
]


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(choice=st.sampled_from(PHYSICAL), u=st.floats(0.0, 1.0))
def test_in_range_values_give_finite_results_or_one_line(choice, u):
    name, low, high = choice
    value = low * (high / low) ** u if low > 0 else high * u
    try:
        params = gd.Parameters(**{name: value, "cooldown": 2.0})
        ds = gd.simulate(gd.rectangle(2, 3, 2, params), params)
    except gd.GcodeDemError as exc:
        assert "\n" not in str(exc)
        return
    temperature = ds.temperature.values
    deposited = ds.deposition_time.values[None, :] <= ds.time.values[:, None] - 1e-9
    assert np.isfinite(temperature[deposited]).all()
    assert np.isfinite(ds.contact_healing.values).all()
    assert ds.attrs["energy_balance_relative_error"] < 1e-6
