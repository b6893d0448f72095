"""Calibration on synthetic measurements made by the model itself with known parameters:
recovered to 1 % without noise, inside the reported intervals with noise; the CLI's
output, its plot and its bad input."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from conftest import run_cli

import gcode_dem as gd
from gcode_dem.calibration import Probe, model_histories, read_measurements

PART = (3, 8, 6)  # 144 elements, a simulation in about 0.1 s
TRUTH = {"convection_coefficient": 20.0, "contact_area_fraction": 0.25}
BASE = gd.Parameters(cooldown=60.0)  # starts at Table 1: 13 and 1/6


def synthetic(noise: float = 0.0, seed: int = 0, picks=(5, 70, 140)) -> list[Probe]:
    """Probes at three element centres (bottom, middle, top layer), a sample a second,
    temperatures of the model with TRUTH (plus Gaussian noise of ``noise`` K)."""
    tp = gd.rectangle(*PART)
    model = gd.build_model(tp, BASE)
    end = float(model.schedule.end)
    probes = [
        Probe(
            tuple(model.elements.position[i] * 1e3),
            np.arange(0.0, end, 1.0),
            np.zeros(int(np.ceil(end))),
            np.arange(int(np.ceil(end))) + 2,
        )
        for i in picks
    ]
    truth = BASE.with_overrides(TRUTH)
    rng = np.random.default_rng(seed)
    out = []
    for p, v in zip(probes, model_histories(tp, truth, probes, "synthetic"), strict=True):
        ok = np.isfinite(v)
        out.append(
            Probe(p.position_mm, p.time[ok], v[ok] + rng.normal(0, noise, ok.sum()), p.lines[ok])
        )
    return out


def write_csv(path, probes: list[Probe]) -> None:
    with open(path, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["time", "x", "y", "z", "temperature"])
        for p in probes:
            for t, temp in zip(p.time, p.temperature, strict=True):
                out.writerow([f"{t:.6f}", *(f"{c:.6f}" for c in p.position_mm), f"{temp:.6f}"])


def test_noise_free_recovers_the_parameters():
    fit = gd.calibrate(gd.rectangle(*PART), synthetic(), list(TRUTH), BASE)
    np.testing.assert_allclose(fit.values, list(TRUTH.values()), rtol=0.01)
    assert max(fit.residual_rms()) < 0.01
    assert fit.evaluations < 60


def test_with_noise_the_truth_is_inside_the_intervals():
    """0.5 K of noise (a good thermocouple), 5 seeds: the 95 % intervals hold the true
    values in most of them, and they are not so wide as to say nothing."""
    inside = 0
    for seed in range(5):
        fit = gd.calibrate(gd.rectangle(*PART), synthetic(0.5, seed), list(TRUTH), BASE)
        truth = np.array(list(TRUTH.values()))
        inside += bool(np.all((fit.interval[:, 0] <= truth) & (truth <= fit.interval[:, 1])))
        width = (fit.interval[:, 1] - fit.interval[:, 0]) / truth
        assert np.all(width < 0.3), width
        assert np.all(np.isfinite(fit.stderr))
    assert inside >= 4


def test_cli_calibrate_toml_and_plot(tmp_path):
    probes_csv = tmp_path / "probe.csv"
    write_csv(probes_csv, synthetic())
    r = run_cli(
        "calibrate",
        "--layers",
        "3",
        "--rows",
        "8",
        "--columns",
        "6",
        "--cooldown",
        "60",
        "--measured",
        str(probes_csv),
        "--fit",
        "convection_coefficient,contact_area_fraction",
        "-o",
        str(tmp_path / "fit.toml"),
    )
    assert r.returncode == 0, r.stderr
    assert "convection_coefficient" in r.stdout and "RMS before" in r.stdout
    fitted = gd.Parameters.from_toml(tmp_path / "fit.toml")
    assert fitted.convection_coefficient == pytest.approx(20.0, rel=0.01)
    assert fitted.contact_area_fraction == pytest.approx(0.25, rel=0.01)
    # the TOML is what --config takes
    r = run_cli(
        "rectangle",
        "--layers",
        "2",
        "--rows",
        "3",
        "--columns",
        "3",
        "--quiet",
        "--config",
        str(tmp_path / "fit.toml"),
        "--cooldown",
        "5",
        "-o",
        str(tmp_path / "again.nc"),
    )
    assert r.returncode == 0, r.stderr
    r = run_cli("plot", str(tmp_path / "fit.nc"), "-o", str(tmp_path / "figs"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "figs" / "calibration.png").is_file()


def test_reader_groups_probes_by_position(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text(
        "x,y,z,time,temperature,note\n1,2,0.2,5,400,a\n3,2,0.2,5,390,b\n1,2,0.2,1,410,c\n"
    )
    probes = read_measurements(path)
    assert [p.position_mm for p in probes] == [(1.0, 2.0, 0.2), (3.0, 2.0, 0.2)]
    np.testing.assert_array_equal(probes[0].time, [1.0, 5.0])  # sorted by time
    np.testing.assert_array_equal(probes[0].temperature, [410.0, 400.0])


BAD = [
    ("time,x,y,temperature\n1,0,0,300\n", [], "missing column(s) z"),
    ("time,x,y,z,temperature\n1,0,0,0.2,hot\n", [], "line 2: not a number"),
    ("time,x,y,z,temperature\n1,0,0,0.2,-5\n", [], "line 2: temperature -5 K is not positive"),
    ("time,x,y,z,temperature\n", [], "no samples"),
    (
        "time,x,y,z,temperature\n1,50,50,0.2,300\n",
        [],
        "line 2: probe at (50, 50, 0.2) mm is outside the part",
    ),
    (
        "time,x,y,z,temperature\n1e5,{x},{y},{z},300\n",
        [],
        "line 2: time 100000 s is outside the run",
    ),
    ("time,x,y,z,temperature\n1,{x},{y},{z},300\n", ["--fit", "viscosity"], "unknown parameter"),
    ("time,x,y,z,temperature\n1,{x},{y},{z},300\n", ["--fit", "method"], "only numbers"),
    (
        "time,x,y,z,temperature\n1,{x},{y},{z},300\n",
        ["--bounds", "convection_coefficient=5"],
        "LOW:HIGH",
    ),
    (
        "time,x,y,z,temperature\n1,{x},{y},{z},300\n",
        ["--bounds", "convection_coefficient=20:30"],
        "not inside the bounds",
    ),
]


@pytest.mark.parametrize(("text", "extra", "message"), BAD, ids=[m for _, _, m in BAD])
def test_cli_bad_input(tmp_path, text, extra, message):
    model = gd.build_model(gd.rectangle(*PART), BASE)
    x, y, z = (f"{c:.6f}" for c in model.elements.position[10] * 1e3)
    path = tmp_path / "probe.csv"
    path.write_text(text.format(x=x, y=y, z=z))
    words = ["--fit", "convection_coefficient"] if "--fit" not in extra else []
    r = run_cli(
        "calibrate",
        "--layers",
        "3",
        "--rows",
        "8",
        "--columns",
        "6",
        "--cooldown",
        "60",
        "--measured",
        str(path),
        *words,
        *extra,
        "-o",
        str(tmp_path / "fit.toml"),
    )
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines
    assert not (tmp_path / "fit.toml").exists() and not (tmp_path / "fit.nc").exists()


def test_fit_toml_of_a_users_material_reloads(tmp_path):
    """A material from the user's file is written as its values (its name is no built-in
    material), so the TOML loads anywhere."""
    mine = tmp_path / "mine.toml"
    mine.write_text('name = "lab PLA"\ndensity = 1250\n')
    base = gd.Parameters(cooldown=60.0).with_material(str(mine))
    fit = gd.calibrate(
        gd.rectangle(*PART), synthetic(), ["convection_coefficient"], base, max_evaluations=3
    )
    fit.to_toml(tmp_path / "fit.toml")
    again = gd.Parameters.from_toml(tmp_path / "fit.toml")
    assert again.density == 1250.0
    assert again.convection_coefficient == pytest.approx(float(fit.values[0]))
