"""The optimizer: towers cooled, weak plates healed, the file changed only where it may be,
the written file re-simulated (by the plain pipeline, not the optimizer's own metrics)
meeting the bounds, impossible targets reported, bad options refused."""

from __future__ import annotations

import difflib
import re
import sys

import numpy as np
import pytest
from conftest import CORPUS, CURA_BOX, ROOT, run_cli

import gcode_dem as gd
from gcode_dem.contacts import find_contacts
from gcode_dem.elements import bead_width, place_elements
from gcode_dem.gcode import read_gcode
from gcode_dem.optimize import Goal, optimize

sys.path.insert(0, str(ROOT / "bench"))
import stacked  # noqa: E402

PLA = gd.Parameters()
SEQUENTIAL = CORPUS / "prusa_seq_box10+cyl10_lh0.2_abs_rect20_completeobjects.gcode"
COVER_K = PLA.max_cover_temperature


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    d = tmp_path_factory.mktemp("parts")
    tower = d / "tower.gcode"  # 16 mm base, 4 mm tower: 0.8-s tower layers stack molten
    stacked.write(str(tower), stacked.tower_on_base((16.0, 16.0, 3), (4.0, 4.0, 8)))
    plate = d / "plate.gcode"  # 16 mm plate at 15 mm/s: 34-s layers, cold below
    stacked.write(str(plate), [(16.0, 16.0)] * 4, speeds=(15.0, 15.0))
    bare = d / "tower_nofan.gcode"
    stacked.write(str(bare), stacked.tower_on_base((16.0, 16.0, 3), (4.0, 4.0, 8)), fan=0)
    return {"tower": tower, "plate": plate, "bare": bare, "dir": d}


@pytest.fixture(scope="module")
def tower(parts):
    out = parts["dir"] / "tower_opt.gcode"
    return optimize(parts["tower"], out, min_healing=0.4), out


@pytest.fixture(scope="module")
def plate(parts):
    out = parts["dir"] / "plate_opt.gcode"
    return optimize(parts["plate"], out, min_healing=0.6), out


def independent_metrics(path, percentile=95.0):
    """Per layer (1-based dict) p5 of interlayer healing (by the later element's layer) and
    the percentile of each element's temperature at its first cover by the next layer,
    from a plain ``gd.simulate`` of the file."""
    ds = gd.simulate(path)
    layer = ds["layer"].values
    kind = ds["contact_kind"].values.astype(str)
    first, second = ds["contact_first"].values, ds["contact_second"].values
    heal, cover = ds["contact_healing"].values, ds["contact_cover_temperature"].values
    formed = ds["contact_formed_time"].values
    inter = kind == "interlayer"
    healing = {
        int(L): float(np.percentile(heal[inter & (layer[second] == L)], 5))
        for L in np.unique(layer[second[inter]])
    }
    up = inter & (layer[second] == layer[first] + 1)
    cov: dict[int, list[float]] = {}
    seen: set[int] = set()
    for c in np.flatnonzero(up)[np.argsort(formed[up], kind="stable")]:
        if first[c] not in seen:
            seen.add(first[c])
            cov.setdefault(int(layer[first[c]]), []).append(cover[c])
    covers = {L: float(np.percentile(v, percentile)) for L, v in cov.items()}
    return healing, covers


# --------------------------------------------------------------------------- physics
@pytest.mark.xdist_group("tower")
def test_tower_is_cooled_and_the_base_left_alone(tower, parts):
    r, out = tower
    before = r.before
    tower_layers = np.arange(4, 11)  # (layers 4..11 are the tower; 11, the top, is uncovered)
    assert np.all(before.cover_temperature[tower_layers - 1] > COVER_K + 50)  # overheated
    assert r.met and r.verified
    plan = r.plan
    # the base below its top layer as sliced
    assert plan.describe(2) == "unchanged"
    # every tower layer slowed, given a dwell or fanned
    slowed = (plan.speed < 1) | (plan.dwell > 0) | np.isfinite(plan.fan)
    assert slowed[tower_layers - 1].all()
    assert r.after.print_time > 2 * before.print_time  # (0.8-s layers need ~10 s each)
    healing, covers = independent_metrics(out)
    for L in range(2, 11):
        assert covers[L] <= COVER_K + 0.5, (L, covers[L])
    for L in range(2, 12):
        assert healing[L] >= 0.4 - 0.005, (L, healing[L])


@pytest.mark.xdist_group("plate")
def test_weak_plate_is_healed_by_shorter_layers_or_a_hotter_nozzle(plate):
    r, out = plate
    b, a = r.before, r.after
    assert np.all(b.healing_p5[1:] < 0.6)  # weak as sliced
    assert r.met and r.verified
    shorter = a.layer_time[:3] < 0.8 * b.layer_time[:3]
    hotter = a.nozzle[1:] > b.nozzle[1:] + 1.0
    assert shorter.any() or hotter.any()
    healing, covers = independent_metrics(out)
    for L in (2, 3, 4):
        assert healing[L] >= 0.6 - 0.005, (L, healing[L])
        assert healing[L] > b.healing_p5[L - 1] + 0.05
    assert all(c <= COVER_K + 0.5 for c in covers.values())
    assert a.print_time < b.print_time  # (here: faster layers heal, and print sooner)


@pytest.mark.xdist_group("plate")
def test_speed_priority_prints_sooner_than_quality(parts, plate):
    quality, _ = plate
    fast = optimize(parts["plate"], None, min_healing=0.6, priority="speed")
    assert fast.met
    assert fast.after.print_time < quality.after.print_time
    # (just inside the bound rather than a margin inside it, where the levers reach: layer
    # 2 heals onto layer 1, whose time is the slicer's, only by the nozzle, at its top)
    assert fast.after.healing_p5[2:].mean() < quality.after.healing_p5[2:].mean()
    assert fast.after.healing_p5[2:].min() >= 0.6 - 0.005


def test_impossible_target_is_reported_with_the_levers_that_ran_out(parts, tmp_path):
    out = tmp_path / "bare_opt.gcode"
    r = optimize(
        parts["bare"], out, min_healing=0.4, levers=("fan",), max_simulations=6
    )  # the fan alone cannot cool 0.8-s layers
    assert not r.met
    assert r.verified is False
    unfixed = r.unfixed()
    # the base's top (the tower starts on it straight away) and the tower
    assert unfixed and all(3 <= L <= 10 for L in unfixed)
    assert all(any("fan at 100 %" in why for why in unfixed[L]) for L in unfixed)
    assert np.all(r.plan.fan[2:10] == 1.0)  # it went as far as the fan goes
    text = r.summary()
    assert "miss a bound" in text and "DOES NOT meet the bounds" in text
    assert out.exists()  # (the closest plan is written all the same)


def test_time_budget_is_kept(parts, tmp_path):
    r = optimize(parts["tower"], None, min_healing=0.4, max_time_increase=0.5, max_simulations=8)
    assert r.after.print_time <= 1.5 * r.before.print_time * 1.02
    assert not r.met
    assert any("--max-time-increase" in why for reasons in r.unfixed().values() for why in reasons)


def test_layer_range_and_material_window(parts, tmp_path):
    petg = gd.Parameters.for_material("petg")
    r = optimize(parts["plate"], None, params=petg, min_healing=0.9, layers=(3, -1))
    p = r.plan
    assert p.describe(1) == p.describe(2) == "unchanged"
    assert np.all(np.nan_to_num(p.nozzle, nan=0) <= petg.nozzle_temperature_max + 1e-9)
    assert r.bounds[1] == petg.max_cover_temperature


# --------------------------------------------------------------------------- the file
def _strip(line: str, letter: str) -> str:
    return re.sub(rf"\s*{letter}[-+]?[0-9.]+", "", line.split(";")[0]).rstrip()


@pytest.mark.parametrize(
    "case", [pytest.param(c, marks=pytest.mark.xdist_group(c)) for c in ("tower", "plate")]
)
def test_only_allowed_lines_change(case, parts, request):
    r, out = request.getfixturevalue(case)
    a = parts[case].read_text().splitlines()
    b = out.read_text().splitlines()
    header = [line for line in b if line.startswith("; gcode-dem")]
    assert b[: len(header)] == header and len(header) >= 4
    assert any(f"layer {np.flatnonzero(r.plan.changed())[-1] + 1}:" in h for h in header)
    body = b[len(header) :]
    inserted = changed = 0
    for op, i1, i2, j1, j2 in difflib.SequenceMatcher(None, a, body, autojunk=False).get_opcodes():
        if op == "equal":
            continue
        old, new = a[i1:i2], body[j1:j2]
        if op == "insert":
            assert all(re.fullmatch(r"(G4 P\d+|M106 S[0-9.]+|M104 S[0-9.]+)", n) for n in new), new
            inserted += len(new)
            continue
        # a replaced block: lines changed in their F word only, or S of M106/M104/M109,
        # with inserted command lines among them
        kept = [n for n in new if not re.fullmatch(r"(G4 P\d+|M106 S[0-9.]+|M104 S[0-9.]+)", n)]
        assert len(kept) == len(old), (old, new)
        for o, n in zip(old, kept, strict=True):
            if o.startswith(("M106", "M104", "M109")):
                assert _strip(o, "S") == _strip(n, "S"), (o, n)
            else:
                assert _strip(o, "F") == _strip(n, "F") and o != n, (o, n)
            changed += 1
        inserted += len(new) - len(kept)
    if case == "tower":  # (dwells after the base's top and the tower's layers)
        assert inserted >= 8
    else:  # (faster F words, hotter nozzles)
        assert changed >= 3 and inserted >= 2


@pytest.mark.xdist_group("tower")
def test_geometry_is_unchanged(tower, parts):
    _, out = tower
    ea, eb = (place_elements(read_gcode(p)) for p in (parts["tower"], out))
    np.testing.assert_array_equal(ea.position, eb.position)
    np.testing.assert_array_equal(ea.layer, eb.layer)
    ca, cb = (find_contacts(e, PLA.contact_tolerance, bead_width(e)) for e in (ea, eb))
    for name in ("first", "second", "kind"):
        np.testing.assert_array_equal(getattr(ca, name), getattr(cb, name))


@pytest.mark.xdist_group("tower")
def test_report_dataset_and_figure(tower, tmp_path):
    r, _ = tower
    ds = r.to_dataset()
    path = tmp_path / "report.nc"
    gd.save(ds, path)
    import netCDF4

    with netCDF4.Dataset(path) as nc:  # (another reader than the writer)
        assert nc.getncattr("gcode_dem_result") == "optimization"
        before = nc["cover_temperature_before"][:]
        after = nc["cover_temperature_after"][:]
        assert np.nanmax(after[1:10]) <= COVER_K + 0.5 < np.nanmax(before)
        np.testing.assert_allclose(nc["dwell"][:], r.plan.dwell)
    result = run_cli("plot", path, "-o", tmp_path / "figs")
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "figs" / "optimization.png").stat().st_size > 10_000


# --------------------------------------------------------------------------- CLI
def test_cli_optimizes_a_real_slicer_file(tmp_path):
    out, report = tmp_path / "box_opt.gcode", tmp_path / "box.nc"
    result = run_cli(
        "optimize",
        CURA_BOX,
        "-o",
        out,
        "--min-healing",
        "0.5",
        "--max-temperature-at-cover",
        "360",
        "--report",
        report,
        "--max-simulations",
        "8",
        "--quiet",
    )
    assert result.returncode in (0, 1), result.stderr
    assert "print time" in result.stdout and "check:" in result.stdout
    assert out.exists() and report.exists()
    # it reads back as the same part, and the header says what was changed
    assert len(place_elements(read_gcode(out))) == len(place_elements(read_gcode(CURA_BOX)))
    assert out.read_text().startswith("; gcode-dem")


@pytest.mark.parametrize(
    "args, message",
    [
        (["--min-healing", "1.5"], "min_healing"),
        (["--levers", "speed,foo"], "unknown lever 'foo'"),
        (["--layers", "5:2"], "layers"),
        (["--layers", "abc"], "FIRST:LAST"),
        (["--layers", "2:40"], "no range of this part's layers"),
        (["--max-time-increase", "lots"], "percentage"),
        (["--min-speed", "300", "--max-speed", "20"], "above max_speed"),
        (["--features", "Nope"], "no feature 'Nope'"),
        (["--max-simulations", "1"], "max_simulations"),
        (["--priority", "fast"], "invalid choice"),
        (["--cover-percentile", "20"], "cover_percentile"),
        (["--max-temperature-at-cover", "-3"], "max_cover_temperature"),
        (["--set", "deposition_temperature=500"], "nozzle lever"),
    ],
)
def test_bad_options_give_one_line(parts, tmp_path, args, message):
    out = tmp_path / "out.gcode"
    result = run_cli("optimize", parts["plate"], "-o", out, "--quiet", *args)
    assert result.returncode == 2, (result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], lines
    assert "Traceback" not in result.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "case", ["missing", "not gcode", "same as input", "no directory", "sequential"]
)
def test_bad_files_give_one_line(parts, tmp_path, case):
    src, out = parts["plate"], tmp_path / "out.gcode"
    if case == "missing":
        src = tmp_path / "nope.gcode"
    elif case == "not gcode":
        src = tmp_path / "x.gcode"
        src.write_bytes(b"\x00\x01\x02" * 100)
    elif case == "same as input":
        src = tmp_path / "in.gcode"
        src.write_bytes(parts["plate"].read_bytes())
        out = src
    elif case == "sequential":  # (a box, then a cylinder: layers not in order)
        if not SEQUENTIAL.exists():
            pytest.skip(f"{SEQUENTIAL} not here")
        src = SEQUENTIAL
    else:
        out = tmp_path / "no" / "out.gcode"
    before = sorted(tmp_path.iterdir())
    result = run_cli("optimize", src, "-o", out, "--quiet")
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert sorted(tmp_path.iterdir()) == before
    if case == "same as input":
        assert src.read_bytes() == parts["plate"].read_bytes()


def test_goal_checks():
    with pytest.raises(gd.GcodeDemError, match="min_speed"):
        Goal(min_speed=0.5, max_speed=0.1)
    with pytest.raises(gd.GcodeDemError, match="priority"):
        Goal(priority="cheap")
    with pytest.raises(gd.GcodeDemError, match="layers"):
        Goal(layers=(0, 3))
    assert Goal().layer_range(10) == (2, 10)
    assert Goal(layers=(-3, -1)).layer_range(10) == (8, 10)


def test_layer_clock_times_a_layer_at_a_feed_factor(parts):
    from gcode_dem.optimize import _clock
    from gcode_dem.optimize.plan import Source

    src = Source(parts["tower"], PLA)
    clock = _clock(src, Goal(min_speed=0.02, max_speed=0.1))
    n = src.n_layers
    np.testing.assert_allclose(clock.time(np.ones(n)), clock.base, rtol=1e-12)
    # a feed factor of 2 doubles every extrusion's speed up to 100 mm/s (40 -> 80, 60 -> 100)
    feeds = clock.feeds(np.full(n, 2.0))
    np.testing.assert_allclose(feeds, np.minimum(2 * clock.feed, 0.1))
    slow = clock.feeds(np.full(n, 0.1))
    np.testing.assert_allclose(slow, np.maximum(0.1 * clock.feed, 0.02))
    # the factor for a time in reach gives that time; out of reach, the limit's
    target = 0.8 * clock.base
    np.testing.assert_allclose(clock.time(clock.factor_for(target)), target, rtol=1e-6)
    shortest, longest = clock.reach()
    assert np.all(clock.time(clock.factor_for(0.01 * clock.base)) <= shortest * (1 + 1e-9))
    assert np.all(longest > clock.base) and np.all(shortest < clock.base)
    # only this feature's moves are scaled
    infill = _clock(src, Goal(features=("Solid infill",)))
    names = src.toolpath.feature_names
    assert set(src.toolpath.feature[infill.moves]) == {names.index("Solid infill")}


def test_fan_style_is_the_part_fans(parts, tmp_path):
    """A file that sets its part fan as 0-1 fractions keeps that style when another fan
    (M106 P2, Bambu's auxiliary) is set in 0-255: the optimizer's commands match the part
    fan's."""
    from gcode_dem.optimize.plan import Source

    text = parts["tower"].read_text()
    lines = [ln for ln in text.splitlines(keepends=True) if not ln.startswith("M106")]
    lines.insert(1, "M106 S0.5\nM106 P2 S255\n")
    path = tmp_path / "fractions.gcode"
    path.write_text("".join(lines))
    src = Source(path, PLA)
    assert src.fan_fractions
    assert src._fan_command(0.8) == "M106 S0.8"
