"""Materials: the built-in table (PLA's row is the paper's Table 1), user materials from
TOML, precedence of explicit values, the CLI's --material and its bad input."""

from __future__ import annotations

import dataclasses

import pytest
from conftest import run_cli

import gcode_dem as gd
from gcode_dem.materials import MATERIAL_FIELDS, MATERIALS


def test_pla_is_table_1():
    table1 = gd.Parameters()
    pla = gd.Parameters.for_material("pla")
    for name in MATERIAL_FIELDS:
        assert getattr(pla, name) == getattr(table1, name), name
    assert pla == table1


@pytest.mark.parametrize("name", sorted(MATERIALS))
def test_every_material_is_valid_and_recorded(name):
    p = gd.Parameters.for_material(name)  # the checks of every field pass
    assert p.material == name and p.as_attrs()["material"] == name
    assert p.deposition_temperature > p.bond_threshold() > p.ambient_temperature
    for field, value in MATERIALS[name].items():
        assert getattr(p, field) == value


def test_explicit_values_override_the_material(tmp_path):
    p = gd.Parameters().with_overrides({"density": 1300.0, "material": "petg"})
    assert (p.material, p.density, p.conductivity) == ("petg", 1300.0, 0.21)
    config = tmp_path / "p.toml"
    config.write_text('material = "abs"\nconductivity = 0.3\n')
    p = gd.Parameters.from_toml(config)
    assert (p.material, p.conductivity, p.glass_transition_temperature) == ("abs", 0.3, 378.15)
    assert dataclasses.replace(p, density=900.0).material == "abs"


def test_user_material_from_toml(tmp_path):
    mine = tmp_path / "my_petg.toml"
    mine.write_text('[material]\nname = "eSun PETG"\ndensity = 1280\nspecific_heat = 1250\n')
    p = gd.Parameters.for_material(str(mine))
    assert (p.material, p.density, p.specific_heat) == ("eSun PETG", 1280.0, 1250.0)
    assert p.conductivity == gd.Parameters().conductivity  # not given: kept
    bad = tmp_path / "bad.toml"
    bad.write_text("viscosity = 3\n")
    with pytest.raises(gd.ParameterError, match="not a material property"):
        gd.Parameters.for_material(str(bad))
    with pytest.raises(gd.ParameterError, match="no such file"):
        gd.Parameters.for_material(str(tmp_path / "none.toml"))


def test_cli_material_recorded(tmp_path):
    out = tmp_path / "r.nc"
    r = run_cli(
        "rectangle",
        "--layers",
        "2",
        "--rows",
        "4",
        "--columns",
        "3",
        "--material",
        "pc",
        "--cooldown",
        "10",
        "--quiet",
        "-o",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    with gd.open_result(out) as ds:
        assert ds.attrs["material"] == "pc"
        assert ds.attrs["glass_transition_temperature"] == 420.15
        assert ds.attrs["deposition_temperature"] == 543.15


@pytest.mark.parametrize(
    ("words", "message"),
    [
        (["--material", "nylon6"], "unknown material 'nylon6'"),
        (["--material", "{dir}/none.toml"], "no such file"),
        (["--material", "petg", "--config", "{dir}/c.toml"], "give the material once"),
        (["--set", "material=wood"], "unknown material"),
    ],
)
def test_cli_bad_material(tmp_path, words, message):
    (tmp_path / "c.toml").write_text('material = "abs"\n')
    args = [w.format(dir=tmp_path) for w in words]
    r = run_cli("rectangle", "--dataset", "1", *args, "-o", str(tmp_path / "r.nc"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert not (tmp_path / "r.nc").exists()
