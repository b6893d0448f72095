"""The G-code reader, command by command, and its properties."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from conftest import BAMBU_FAN, PRUSA_BOX, run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gcode_dem as gd
from gcode_dem.elements import place_elements
from gcode_dem.gcode import read_gcode_report

AREA = math.pi * (1.75 / 2) ** 2  # mm^2 of 1.75 mm filament
END = "M104 S0\nM84\n"


def read(text: str, **params):
    p = gd.Parameters(**params) if params else None
    return read_gcode_report(io.BytesIO(text.encode()), p)


def ends(tp):
    return tp.vertices[1:] * 1e3


def test_absolute_and_relative_positioning():
    tp, _ = read("G21\nG90\nM82\nG1 X10 Y5 Z0.2 F600\nG91\nG1 X1 Y1 E0.5\nG90\nG1 X0 Y0 E1\n" + END)
    assert np.allclose(ends(tp), [[10, 5, 0.2], [11, 6, 0.2], [0, 0, 0.2]])
    # G91 made E relative too (Marlin), G90 absolute again: E 0.5 then 1 - 0.5
    assert np.allclose(tp.volume * 1e9 / AREA, [0, 0.5, 0.5])


def test_g91_leaves_e_alone_when_told():
    text = "M83\nG1 X10 Z0.2 F600\nG91\nG1 X1 E0.5\nG90\nG1 X0 E0.5\n" + END
    tp, _ = read(text, positioning_sets_extruder=False)
    assert np.allclose(tp.volume * 1e9 / AREA, [0, 0.5, 0.5])  # M83 stays in force


def test_g92_offsets_are_not_moves():
    tp, _ = read("G1 X10 Y10 Z0.2 F600\nG92 X0 Y0\nG1 X5 E1\nG92 E0\nG1 X6 E0.5\n" + END)
    assert np.allclose(ends(tp)[:, 0], [10, 15, 16])
    assert np.allclose(tp.volume * 1e9 / AREA, [0, 1, 0.5])
    tp, _ = read("G1 X10 Z0.2 F600\nG1 E5\nG92\nG1 X1 E1\n" + END)  # G92 alone: all axes to 0
    assert np.allclose(ends(tp)[-1], [11, 0, 0.2])
    assert np.allclose(tp.volume[-1] * 1e9 / AREA, 1)


def test_inches():
    tp, _ = read("G20\nG1 X1 Y2 Z0.01 F100\nG1 X2 E0.1\nG21\nG1 X60\n" + END)
    assert np.allclose(ends(tp)[:, 0], [25.4, 50.8, 60])
    assert tp.volume[1] * 1e9 / AREA == pytest.approx(2.54)
    assert tp.feed_rate[0] == pytest.approx(100 * 25.4 / 60 * 1e-3)


def test_home_and_dwell():
    tp, r = read("G1 X50 Y50 Z0.2 F6000\nG28 X\nG4 P500\nG4 S1.5\nG1 Y60 E1\n" + END)
    # homing joins the path with a zero-time travel to the homed point
    assert np.allclose(ends(tp), [[50, 50, 0.2], [0, 50, 0.2], [0, 60, 0.2]])
    assert tp.volume[1] == 0 and tp.time[2] == tp.time[1]
    # the dwells add 2 s before the next move (10 mm at 100 mm/s)
    assert tp.time[-1] - tp.time[1] == pytest.approx(2.0 + 0.1)


def test_arcs_ij_and_r():
    # a half circle of radius 10 from (0,0) to (20,0), centre (10,0)
    for text in (
        "G1 X0 Y0 Z.2 F600\nG2 X20 Y0 I10 J0 E5\n",
        "G1 X0 Y0 Z.2 F600\nG2 X20 Y0 R10 E5\n",
    ):
        tp, r = read(text + END, arc_tolerance=1e-6)
        assert r.arcs == 1
        pts = ends(tp)[1:]
        radius = np.hypot(pts[:, 0] - 10, pts[:, 1])
        assert np.allclose(radius, 10)
        assert np.all(pts[:, 1] >= -1e-9)  # G2 (clockwise) from (0,0) goes over the top
        length = tp.move_length[1:].sum() * 1e3
        assert length == pytest.approx(math.pi * 10, rel=1e-4)
        # chords stay within the tolerance: sagitta r (1 - cos(theta / 2)) <= 1e-3 mm
        theta = np.pi / (len(pts))
        assert 10 * (1 - np.cos(theta / 2)) <= 1e-3 + 1e-12
        assert tp.volume.sum() * 1e9 / AREA == pytest.approx(5)
    tp, _ = read("G1 X0 Y0 Z.2 F600\nG3 X20 Y0 I10 J0 E5\n" + END)
    assert np.all(ends(tp)[1:, 1] <= 1e-9)  # counter-clockwise goes under
    tp, _ = read("G1 X0 Y0 Z.2 F600\nG3 X0 Y0 I5 J0 E5\n" + END)  # full circle
    assert tp.move_length[1:].sum() * 1e3 == pytest.approx(2 * math.pi * 5, rel=1e-3)


def test_what_is_extrusion():
    text = (
        "G1 X0 Y0 Z0.2 F1200\n"
        "G1 E-0.8\n"  # retraction
        "G1 E0.8\n"  # unretraction: E only, no element
        "G1 X10 E1.3\n"  # extrusion
        "G1 X12 E1.1\n"  # wipe: E goes down while moving
        "G0 X20\n"  # travel
        "G10\nG11\n"  # firmware retraction
        "G1 X30 E1.6\n"  # extrusion again
        "G1 Z0.6\n"  # z hop: no layer
        "G1 X35\n" + END
    )
    tp, r = read(text)
    assert tp.extruding.sum() == 2
    assert tp.n_layers == 1
    assert tp.road.max() == 1  # two separate roads


def test_syntax_variants():
    text = (
        "N10 G1 X1 Y1 F600*91\n"
        "n11 g1 x2 y1 z0.2 e0.1 ; lower case, comment\r\n"
        "G1 (a comment) X3 E0.2\n"
        "G1 X4e0 E0.3\n"  # exponent
        "T0\n"
        "SET_PRESSURE_ADVANCE ADVANCE=0.04\n"  # Klipper macro
        "M117 Printing...\n"
        "M999 S1\n"  # unknown command
        "G1 X5 E0.4\n" + END
    )
    tp, r = read(text)
    assert np.allclose(ends(tp)[:, 0], [1, 2, 3, 4, 5])
    assert np.allclose(tp.volume * 1e9 / AREA, [0, 0.1, 0.1, 0.1, 0.1])
    assert r.ignored["M999"] == 1 and r.ignored["M117"] == 1
    assert r.ignored["macro SET_PRESSURE_ADVANCE"] == 1
    assert r.commands["T0"] == 1


def test_ultigcode_e_is_volume():
    text = ";FLAVOR:UltiGCode\nG1 X0 Y0 Z0.2 F600\nG1 X10 E2.5\n" + END
    tp, r = read(text)
    assert r.volumetric and tp.volume.sum() * 1e9 == pytest.approx(2.5)


def test_filament_diameter_from_settings_and_parameter():
    text = "; filament_diameter = 2.85\nG1 X0 Y0 Z0.2 F600\nG1 X10 E1\n" + END
    tp, r = read(text)
    assert r.filament_diameter == 2.85 and r.filament_diameter_source == "file settings"
    assert tp.volume.sum() * 1e9 == pytest.approx(math.pi * (2.85 / 2) ** 2)
    tp, r = read(text, filament_diameter=1.75e-3)
    assert tp.volume.sum() * 1e9 == pytest.approx(AREA)


def test_temperatures_and_fan():
    text = (
        "M140 S55\nM104 S200\nM106 S127.5\n"
        "G1 X0 Y0 Z0.2 F600\nG1 X10 E1\nM104 S220\nM107\nG1 X20 E2\n" + END
    )
    tp, r = read(text)
    ext = tp.extruding
    assert np.allclose(tp.deposition_temperature[ext], [473.15, 493.15])
    assert np.allclose(tp.fan[ext], [0.5, 0.0])
    assert tp.metadata["plate_temperature_K"] == pytest.approx(328.15)
    model = gd.build_model(tp)
    assert model.params.plate_temperature == pytest.approx(328.15)
    assert np.allclose(np.unique(model.deposition_temperature), [473.15, 493.15])
    assert model.convection is not None and model.convection[1].max() == pytest.approx(13 + 25)
    # parameters override the file when told
    p = gd.Parameters(deposition_temperature_from_file=False, plate_temperature_from_file=False)
    model = gd.build_model(tp, p)
    assert np.all(model.deposition_temperature == 493.0) and model.params.plate_temperature == 333


def test_other_fans_are_not_the_part_fan():
    # (Bambu Studio: P2 the auxiliary fan, P3 the chamber's; P0/P1 or no P: the part fan)
    text = (
        "M104 S200\nM106 P2 S255\nM106 P3 S255\nG1 X0 Y0 Z0.2 F600\nG1 X10 E1\n"
        "M106 P1 S127.5\nG1 X20 E2\nM107 P2\nM106 S255\nG1 X30 E3\n" + END
    )
    tp, _ = read(text)
    assert np.allclose(tp.fan[tp.extruding], [0.0, 0.5, 1.0])


def test_fan_cools_faster():
    base = "M104 S215\nG1 X0 Y0 Z0.2 F600\n" + "".join(
        f"G1 X{(k % 2) * 4} Y{k * 0.2:.1f} E{k + 1}\n" for k in range(12)
    )
    p = gd.Parameters(cooldown=5.0)
    calm = gd.simulate(io.BytesIO((base + END).encode()), p)
    windy = gd.simulate(io.BytesIO(("M106 S255\n" + base + END).encode()), p)
    assert windy.temperature.values[-1].mean() < calm.temperature.values[-1].mean()
    assert windy.attrs["energy_balance_relative_error"] < 1e-9


def test_layers_first_layer_height_and_sequential():
    text = (
        "G1 X0 Y0 Z0.3 F600\nG1 X10 E1\n"
        "G1 Z0.5\nG1 X0 E2\n"
        "G1 Z0.7\nG1 X10 E3\n"
        "G1 X50 Z0.3\nG1 X60 E4\n"  # second object, one at a time: Z goes down
        "G1 Z0.5\nG1 X50 E5\n" + END
    )
    tp, r = read(text)
    assert tp.n_layers == 3
    assert np.allclose(tp.layer_height * 1e3, [0.3, 0.2, 0.2])
    assert r.sequential
    assert list(tp.layer[tp.extruding]) == [1, 2, 3, 1, 2]


def test_spiral_vase():
    turns = []
    z = 0.2
    for k in range(80):
        z += 0.2 / 4
        x, y = [(0, 0), (10, 0), (10, 10), (0, 10)][k % 4]
        turns.append(f"G1 X{x} Y{y} Z{z:.3f} E{k + 1}\n")
    tp, r = read("; layer_height = 0.2\nG1 X0 Y0 Z0.2 F1200\n" + "".join(turns) + END)
    assert r.spiral
    assert tp.n_layers == pytest.approx(20, abs=1)


def test_acceleration_timing():
    text = "M204 P500\nM205 X5 Y5\nG1 X0 Y0 Z0.2 F6000\nG1 X100 E5\n" + END
    by_feed, r = read(text)
    by_acc, _ = read(text, timing="acceleration")
    assert by_feed.time[2] - by_feed.time[1] == pytest.approx(1.0)
    # enters at the jerk speed (5 mm/s: a right-angle junction after the Z move), speeds up
    # to 100 mm/s at 500 mm/s^2, stops at the end
    accel, decel = (100 - 5) / 500, 100 / 500
    cruise = (100 - (100**2 - 5**2) / 1000 - 100**2 / 1000) / 100
    assert by_acc.time[2] - by_acc.time[1] == pytest.approx(accel + decel + cruise)
    assert r.time_acceleration > r.time_feedrate


def test_warnings_truncated_and_cut_off():
    tp, r = read("G1 X0 Y0 Z0.2 F600\nG1 X10 E1\nG1 X20 E2")
    assert any("does not end with a newline" in w for w in r.warnings)
    assert any("cut off" in w for w in r.warnings)
    assert tp.warnings == tuple(r.warnings)


@pytest.mark.parametrize(
    ("text", "needle", "line"),
    [
        ("G1 X0 F600\nG1 X1.2.3 E1\n", "malformed", 2),
        ("G1 X0 F600\nG1 Xnan E1\n", "malformed", 2),
        ("G1 X0 F600\nG1 X1 Einf\n", "malformed", 2),
        ("G1 X0 F600\nG1 X1e999 E1\n", "NaN or infinite", 2),
        ("G1 X0 F600\nG1 X250000 E1\n", "wrong units", 2),
        ("G1 X0 F600\nG1 X10\n", "no extrusion", None),
        ("M104 S200\n", "no moves", None),
        ("   \n\n", "empty", None),
        ("", "empty", None),
    ],
)
def test_bad_input_names_file_and_line(text, needle, line):
    with pytest.raises(gd.GcodeError) as info:
        read(text)
    msg = str(info.value)
    assert needle in msg
    if line is not None:
        assert msg.startswith(f"<stream>:{line}:")


def test_binary_files_are_refused(tmp_path):
    binary = tmp_path / "part.bgcode"
    binary.write_bytes(b"GCDE\x01\x00\x00\x00" + bytes(range(256)))
    with pytest.raises(gd.GcodeError, match="binary"):
        gd.read_gcode(binary)
    png = tmp_path / "image.gcode"
    png.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR")
    with pytest.raises(gd.GcodeError, match="binary"):
        gd.read_gcode(png)


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (None, "no such file"),
        (b"\x00\x01\x02binary", "binary"),
        (b"", "empty"),
        (b"G1 X0 F600\nG1 X10\n", "no extrusion"),
        (b"G1 X0 F600\nG1 X1.2.3 E1\n", "malformed"),
    ],
)
def test_cli_bad_gcode_one_line_exit_2(tmp_path, content, needle):
    path = tmp_path / "part.gcode"
    if content is not None:
        path.write_bytes(content)
    out = tmp_path / "out.nc"
    res = run_cli("simulate", path, "-o", out)
    assert res.returncode == 2, res.stderr
    assert needle in res.stderr and str(path) in res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_cli_simulate_and_inspect_samples(tmp_path):
    sample = PRUSA_BOX
    res = run_cli("inspect", sample)
    assert res.returncode == 0, res.stderr
    for needle in (
        "layers: 6",
        "elements: ",
        "slicer estimate 0m 43s",
        "nozzle 215, 210",
        "by feed rate",
        "with acceleration",
        "fan:",
    ):
        assert needle in res.stdout, needle
    out = tmp_path / "box.nc"
    res = run_cli("simulate", sample, "-o", out, "--cooldown", "20")
    assert res.returncode == 0, res.stderr
    assert "elements on 6 layers" in res.stdout and "ignored commands: M84 x1" in res.stdout
    with gd.open_result(out) as ds:
        assert set(ds.feature.values) >= {"Perimeter", "External perimeter", "Solid infill"}
        assert ds.attrs["plate_temperature"] == pytest.approx(333.15)
        assert ds.attrs["energy_balance_relative_error"] < 1e-9
        assert ds.sizes["element"] == len(place_elements(gd.read_gcode(sample)))


def test_simulate_accepts_paths_streams_and_toolpaths():
    sample = BAMBU_FAN
    p = gd.Parameters(cooldown=1.0)
    a = gd.simulate(sample, p)
    b = gd.simulate(str(sample), p)
    c = gd.simulate(gd.read_gcode(open(sample, "rb")), p)
    assert a.sizes == b.sizes == c.sizes
    assert np.array_equal(a.temperature.values, c.temperature.values, equal_nan=True)
    with pytest.raises(gd.GcodeDemError):
        gd.simulate(42)


# ------------------------------------------------------------------ properties
moves = st.lists(
    st.tuples(
        st.booleans(),  # extrude?
        st.floats(0, 200, allow_nan=False).map(lambda v: round(v, 3)),
        st.floats(0, 200, allow_nan=False).map(lambda v: round(v, 3)),
        st.floats(0.01, 2, allow_nan=False).map(lambda v: round(v, 5)),
        st.integers(60, 12000),
    ),
    min_size=1,
    max_size=40,
)


def program(ms, relative_e, lower, numbered, crlf, comments):
    out = ["G21", "G90", "M83" if relative_e else "M82", "G92 E0", "G1 Z0.2 F3000"]
    e = 0.0
    for k, (ext, x, y, de, f) in enumerate(ms):
        words = f"G1 X{x} Y{y}"
        if ext:
            e += de
            words += f" E{de if relative_e else round(e, 5)}"
        words += f" F{f}"
        if comments and k % 3 == 0:
            words += " ; move"
        out.append(words)
    out.append("M84")
    if lower:
        out = [ln.lower() for ln in out]
    if numbered:
        out = [f"N{n} {ln}" for n, ln in enumerate(out)]
    return ("\r\n" if crlf else "\n").join(out) + "\n"


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(moves, st.booleans(), st.booleans(), st.booleans(), st.booleans(), st.booleans())
def test_random_programs_round_trip(ms, relative_e, lower, numbered, crlf, comments):
    text = program(ms, relative_e, lower, numbered, crlf, comments)
    pts = np.array([[x, y, 0.2] for _, x, y, _, _ in ms])
    start = np.array([[0, 0, 0.2]])
    seg = np.linalg.norm(np.diff(np.concatenate([start, pts]), axis=0), axis=1)
    extrudes = np.array([m[0] for m in ms]) & (seg > 0)
    if not extrudes.any():
        with pytest.raises(gd.GcodeError):
            read(text)
        return
    tp, r = read(text)
    assert np.allclose(ends(tp)[1:], pts, atol=1e-9)
    vol = np.array([m[3] if m[0] else 0.0 for m in ms]) * AREA
    assert np.allclose(tp.volume[1:] * 1e9, np.where(extrudes, vol, 0.0), rtol=1e-6, atol=1e-9)
    feed = np.array([m[4] for m in ms]) / 60
    with np.errstate(divide="ignore", invalid="ignore"):
        assert np.allclose(np.diff(tp.time)[1:], seg / feed, rtol=1e-9)


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_raise_only_gcode_errors(data):
    try:
        gd.read_gcode(io.BytesIO(data))
    except gd.GcodeError:
        pass


@settings(max_examples=150, deadline=None)
@given(st.text(alphabet="GMXYZEFIJRST0123456789.-+ ;()*\nN", max_size=300))
def test_random_gcode_like_text_raises_only_gcode_errors(text):
    try:
        tp = gd.read_gcode(io.BytesIO(text.encode()))
    except gd.GcodeError:
        return
    assert np.all(np.isfinite(tp.vertices)) and np.all(tp.volume >= 0)
    assert np.all(np.diff(tp.time) >= 0)


def test_a_level_a_sliver_above_another_rests_on_the_plate():
    # a purge line at Z 0.28 and the part's first layer at Z 0.30 (PrusaSlicer 2.7's
    # plant sign does this): the first layer is 0.30 high, not 0.02
    text = (
        "G1 X0 Y0 Z0.28 F1200\nG1 X50 E2\n"
        "G1 X10 Y10 Z0.3\nG1 X20 E3\nG1 Z0.6\nG1 X10 E4\nG1 Z0.9\nG1 X20 E5\n" + END
    )
    tp, _ = read(text)
    assert np.allclose(tp.layer_height * 1e3, [0.28, 0.3, 0.3, 0.3])
    el = place_elements(tp)
    bottoms = el.position[:, 2] - el.height / 2
    assert np.allclose(bottoms[el.layer <= 2], 0.0)  # both on the plate
    model = gd.build_model(tp)
    assert model.contacts.plate[el.layer <= 2].all()


@settings(max_examples=40, deadline=None)
@given(moves, st.booleans(), st.booleans(), st.lists(st.integers(0, 255), min_size=1))
def test_state_lines_between_moves_change_no_geometry(ms, relative_e, relative_xyz, fans):
    """Temperatures, fan, dwells and tool changes between moves are events by line: the
    moves (in absolute or relative coordinates) are the same with or without them."""
    head = ["G21", "G91" if relative_xyz else "G90", "M83" if relative_e else "M82", "G92 E0"]
    head += ["M140 S60", "G1 Z0.2 F3000"]
    body, e, pos = [], 0.0, np.zeros(2)
    for ext, x, y, de, f in ms:
        xy = np.array([x, y]) - pos if relative_xyz else np.array([x, y])
        pos = np.array([x, y])
        e += de
        words = f"G1 X{xy[0]:.4f} Y{xy[1]:.4f} F{f}"
        body.append(words + (f" E{de if relative_e else round(e, 5)}" if ext else ""))
    noisy = []
    for k, line in enumerate(body):
        noisy.append(line)
        fan = fans[k % len(fans)]
        noisy += [f"M106 S{fan}", "M104 S210", "G4 P0", "T0", "M140 S65"][: 1 + k % 5]
    plain, extra = "\n".join(head + body) + "\n" + END, "\n".join(head + noisy) + "\n" + END
    try:
        a, _ = read(plain)
    except gd.GcodeError:
        with pytest.raises(gd.GcodeError):
            read(extra)
        return
    b, _ = read(extra)
    assert np.array_equal(a.vertices, b.vertices)
    assert np.array_equal(a.volume, b.volume) and np.array_equal(a.time, b.time)
    # the bed in force at the first extrusion: 65 C if an M140 S65 came before it
    pts = np.array([[0.0, 0.0]] + [[x, y] for _, x, y, _, _ in ms])
    moved = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 0
    k0 = int(np.flatnonzero(np.array([m[0] and m[3] > 0 for m in ms]) & moved)[0])
    hot = any(k % 5 == 4 for k in range(k0))
    assert b.metadata["plate_temperature_K"] == pytest.approx(338.15 if hot else 333.15)


@settings(max_examples=40, deadline=None)
@given(moves, st.booleans(), st.booleans(), st.lists(st.integers(0, 39), min_size=1, max_size=6))
def test_an_e_only_g92_between_moves_is_a_reset_of_e_alone(ms, relative_e, relative_xyz, at):
    """Slicers reset E (``G92 E0``) at every layer: the reader takes it inside the run of
    moves around it. Rebasing the absolute E values after each reset (or, in relative E,
    nothing) gives the moves, volumes and times of the program without resets."""
    head = ["G21", "G91" if relative_xyz else "G90", "M83" if relative_e else "M82", "G92 E0"]
    head += ["G1 Z0.2 F3000"]
    plain, reset, e, base, pos = [], [], 0.0, 0.0, np.zeros(2)
    at = {a % len(ms) for a in at}
    for k, (ext, x, y, de, f) in enumerate(ms):
        if k in at:
            reset.append("G92 E0" if k % 2 else "G92 E0 ; reset")
            base = e
        xy = np.array([x, y]) - pos if relative_xyz else np.array([x, y])
        pos = np.array([x, y])
        words = f"G1 X{xy[0]:.4f} Y{xy[1]:.4f} F{f}"
        e = round(e + de, 5) if ext else e
        if ext:
            plain.append(words + f" E{de if relative_e else e}")
            reset.append(words + f" E{de if relative_e else round(e - base, 5)}")
        else:
            plain.append(words)
            reset.append(words)
    texts = ("\n".join(head + body) + "\n" + END for body in (plain, reset))
    try:
        a, _ = read(next(texts))
    except gd.GcodeError:
        with pytest.raises(gd.GcodeError):
            read(next(texts))
        return
    b, _ = read(next(texts))
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.time, b.time)
    assert np.allclose(a.volume, b.volume, rtol=0, atol=2e-5 * AREA * 1e-9)


LAYERS = "".join(
    f"G1 Z{0.2 * k:.1f} F600\nG1 X0 Y{k} F1200\nG1 X20 E0.7\nG1 Y{k + 0.4}\nG1 X0 E0.7\n"
    for k in range(1, 6)
)


@pytest.mark.parametrize(
    ("line", "needle"),
    [
        ("M104 S9999", "nozzle temperature 9999 degC: no printer reaches it"),
        ("M109 S-300", "nozzle temperature -300 degC"),
        ("M140 S-40", "plate temperature -40 degC: no printer reaches it"),
        ("M190 S450", "plate temperature 450 degC"),
        ("G1 X5 F0", "feed rate F0: zero or negative"),
        ("G0 X5 F-100", "feed rate F-100"),
    ],
)
def test_values_no_printer_reaches_are_errors_with_their_line(line, needle):
    with pytest.raises(gd.GcodeError) as info:
        read("M83\nG1 X0 Y0 F600\n" + line + "\n" + LAYERS + END)
    message = str(info.value)
    assert message.startswith("<stream>:3:") and needle in message and line in message


def test_values_a_printer_could_reach_but_a_slicer_would_not_are_warnings():
    # a nozzle below Tg, an extrusion at Z = 10 mm over 0.2 mm layers, E50 over 2 mm
    text = "M83\nM104 S45\n" + LAYERS + "G1 Z10 F600\nG1 X4 E0.2\nG1 Z1.2\nG1 X2 E50\n" + END
    tp, report = read(text)
    warnings = "\n".join(tp.warnings)
    assert report.warnings == list(tp.warnings)
    assert "line 2: nozzle at 45 degC, below the glass transition" in warnings
    assert "layer 7 at Z = 10 mm is 8.8 mm above the level below it" in warnings
    assert "1 extrusion move(s) lay more than 20 layer heights squared" in warnings
    assert "line 31:" in warnings  # the E50 move
    # and they reach the result and `inspect`
    ds = gd.simulate(tp, gd.Parameters(cooldown=5))
    assert "E in the wrong units" in ds.attrs["warnings"]


def test_the_corpus_is_plausible():
    """None of the real slicer files trips a plausibility warning."""
    from conftest import CORPUS_FILES

    if not CORPUS_FILES:
        pytest.skip("corpus not beside the clone")
    for path in CORPUS_FILES:
        _, report = read_gcode_report(path)
        odd = [
            w for w in report.warnings if "degC" in w or "above the level" in w or "squared" in w
        ]
        assert not odd, (path.name, odd)


@pytest.mark.parametrize("piece", [1, 700, 64 << 10])
def test_reading_in_pieces_gives_the_same_toolpath(monkeypatch, piece):
    """The reader takes big files piece by piece; where the pieces are cut changes nothing
    (files, and an error's line and text)."""
    from dataclasses import fields

    from gcode_dem.gcode import reader

    texts = [PRUSA_BOX.read_bytes(), BAMBU_FAN.read_bytes()]
    whole = [read_gcode_report(io.BytesIO(t)) for t in texts]
    bad = b"G1 X0 Y0 Z0.2 F600\n" * 50 + b"G1 X1 E1\nG1 X2 E1.2.3\n"
    with pytest.raises(gd.GcodeError) as expected:
        read_gcode_report(io.BytesIO(bad))
    monkeypatch.setattr(reader, "PIECE_BYTES", piece)
    for text, (tp, report) in zip(texts, whole, strict=True):
        tp2, report2 = read_gcode_report(io.BytesIO(text))
        for f in fields(tp):
            a, b = getattr(tp, f.name), getattr(tp2, f.name)
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b)
            else:
                assert a == b or (a != a and b != b), f.name
        assert report.commands == report2.commands and report.ignored == report2.ignored
        assert report.warnings == report2.warnings and report.lines == report2.lines
    with pytest.raises(gd.GcodeError) as got:
        read_gcode_report(io.BytesIO(bad))
    assert str(got.value) == str(expected.value)
