"""Parameter sweeps on a real dask.distributed LocalCluster (2 worker processes): the
result's shape, the physics' direction, failures recorded, a killed worker's run
completed, interrupted sweeps resumed, bad input refused."""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
from conftest import run_cli

import gcode_dem as gd
from gcode_dem.sweep import Axis, Plan, parse_vary, read_table, run_name

distributed = pytest.importorskip("dask.distributed")

SMALL = (3, 8, 6)  # 144 elements: a run takes well under a second


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    )
    with distributed.Client(cluster) as c:
        yield c
    cluster.close()


def short(**kw) -> gd.Parameters:
    return gd.Parameters(cooldown=30.0, **kw)


def test_grid_dimensions_and_direction(client):
    """One dimension per varied parameter with its values; a hotter nozzle heals more,
    a faster print prints in proportionally less time."""
    vary = {"deposition_temperature": [483.0, 498.0, 513.0], "speed_factor": [0.5, 1.0, 2.0]}
    ds = gd.sweep(gd.rectangle(*SMALL), vary, short(), client=client, progress=False)
    assert dict(ds.sizes) == {"deposition_temperature": 3, "speed_factor": 3, "kind": 3}
    np.testing.assert_array_equal(ds.deposition_temperature.values, vary["deposition_temperature"])
    np.testing.assert_array_equal(ds.speed_factor.values, vary["speed_factor"])
    assert (ds.error.values == "").all() and ds.attrs["failed_runs"] == 0
    inter = ds.healing_mean.sel(kind="interlayer")
    assert (inter.diff("deposition_temperature") > 0).all()
    # print time scales as 1 / speed_factor (a generated part has no dwells)
    pt = ds.print_time.isel(deposition_temperature=0).values
    np.testing.assert_allclose(pt * ds.speed_factor.values, pt[1], rtol=1e-9)
    for stat in ("mean", "median", "p5", "min"):
        h = ds[f"healing_{stat}"].values
        assert np.all((h >= 0) & (h <= 1))
    assert (ds.healing_min <= ds.healing_p5).all() and (ds.healing_p5 <= ds.healing_median).all()
    assert (ds.energy_balance_error < 1e-6).all()
    # the summary is the full run's: equal to a run made by hand
    one = gd.simulate(gd.rectangle(*SMALL), short(deposition_temperature=513.0, speed_factor=2.0))
    healing = one.contact_healing.values[one.contact_kind.values == "interlayer"]
    got = ds.healing_p5.sel(kind="interlayer", deposition_temperature=513.0, speed_factor=2.0)
    assert float(got) == pytest.approx(np.percentile(healing, 5), rel=1e-12)
    frac = ds.healed_fraction.sel(deposition_temperature=513.0, speed_factor=2.0)
    assert float(frac) == pytest.approx(np.mean(healing >= 0.9))


def test_failed_runs_recorded_the_sweep_goes_on(client):
    """A time step above the stability limit fails its run only, with the one-line error."""
    vary = {"time_step": [0.004, 5.0]}
    ds = gd.sweep(gd.rectangle(*SMALL), vary, short(method="euler"), client=client, progress=False)
    ok, bad = ds.error.values
    assert ok == "" and "stab" in bad and "\n" not in bad
    assert np.isfinite(ds.healing_mean.sel(time_step=0.004)).all()
    assert np.isnan(ds.healing_mean.sel(time_step=5.0)).all()
    assert ds.attrs["failed_runs"] == 1


def test_table_of_combinations(client, tmp_path):
    table = tmp_path / "runs.csv"
    table.write_text("deposition_temperature,convection_coefficient\n483,10\n513,30\n")
    ds = gd.sweep(gd.rectangle(*SMALL), read_table(table), short(), client=client, progress=False)
    assert ds.sizes["run"] == 2
    np.testing.assert_array_equal(ds.convection_coefficient.values, [10.0, 30.0])


def test_resume_skips_the_runs_kept(client, tmp_path):
    keep = tmp_path / "runs"
    first = gd.sweep(
        gd.rectangle(*SMALL),
        {"convection_coefficient": [10.0, 20.0]},
        short(),
        client=client,
        keep_runs=keep,
        progress=False,
    )
    files = sorted(keep.glob("*.nc"))
    assert [f.name for f in files] == [
        "convection_coefficient=10.nc",
        "convection_coefficient=20.nc",
    ]
    stamps = {f: f.stat().st_mtime_ns for f in files}
    seen = []
    again = gd.sweep(
        gd.rectangle(*SMALL),
        {"convection_coefficient": [10.0, 20.0, 30.0]},
        short(),
        client=client,
        keep_runs=keep,
        progress=lambda done, total: seen.append(done),
    )
    assert {f: f.stat().st_mtime_ns for f in files} == stamps  # not run again
    assert seen == [3]  # only the new run was computed (two were done before it)
    kept = again.healing_mean.sel(convection_coefficient=[10.0, 20.0])
    np.testing.assert_array_equal(kept.values, first.healing_mean.values)
    with gd.open_result(keep / "convection_coefficient=30.nc") as run:
        assert run.attrs["convection_coefficient"] == 30.0


def test_repeated_sweeps_on_one_client_keep_their_toolpath(client):
    """The same toolpath swept again while the client still releases its last copy: with a
    content-hashed key the new copy could be lost mid-replication and every run cancelled
    (about one sweep in 40-100 before the toolpath got a key of its own)."""
    toolpath = gd.rectangle(*SMALL)
    for _ in range(30):
        released = client.scatter(toolpath, broadcast=True)
        del released
        ds = gd.sweep(toolpath, {"cooldown": [1.0]}, short(), client=client, progress=False)
        assert ds.attrs["failed_runs"] == 0, ds.error.values


def test_a_killed_worker_has_its_run_completed(tmp_path):
    """Kill one of two worker processes while it runs: Dask reschedules its run and the
    sweep ends with every result."""
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    )
    with distributed.Client(cluster) as c:
        pids = c.run(os.getpid)  # worker address -> pid
        out = {}

        def run():
            out["ds"] = gd.sweep(
                gd.rectangle(5, 12, 10),
                {"convection_coefficient": [8.0, 12.0, 16.0, 20.0]},
                short(),
                client=c,
                progress=False,
            )

        thread = threading.Thread(target=run)
        thread.start()
        victim = None
        end = time.monotonic() + 60
        while victim is None and time.monotonic() < end:
            busy = [w for w, tasks in c.processing().items() if tasks]
            victim = busy[0] if busy else None
            time.sleep(0.05)
        assert victim is not None, "no worker ever ran a task"
        time.sleep(0.3)  # mid-run
        os.kill(pids[victim], signal.SIGKILL)
        thread.join(timeout=240)
        assert not thread.is_alive()
    cluster.close()
    ds = out["ds"]
    assert (ds.error.values == "").all(), ds.error.values
    assert np.isfinite(ds.healing_mean.values).all()


def test_vary_parsing():
    assert parse_vary("deposition_temperature=483:513:10").values == (483.0, 493.0, 503.0, 513.0)
    assert parse_vary("fan_convection_coefficient=0,25,50").values == (0.0, 25.0, 50.0)
    assert parse_vary("method=euler,heun+trbdf2").values == ("euler", "heun+trbdf2")
    assert parse_vary("radiation=true,false").values == (True, False)
    assert parse_vary("speed_factor=1.5:0.5:-0.5").values == (1.5, 1.0, 0.5)
    assert run_name({"deposition_temperature": 483.0, "method": "euler"}) == (
        "deposition_temperature=483_method=euler"
    )
    with pytest.raises(gd.GcodeDemError):
        Plan(axes=(Axis("speed_factor", (1,)), Axis("speed_factor", (2,))))


def test_speed_factor_keeps_dwells(tmp_path):
    """The speed factor divides every motion's duration, not a G4 pause."""
    path = tmp_path / "dwell.gcode"
    path.write_text(
        "M83\nG1 Z0.2 F600\nG1 X0 Y0 F6000\nG1 X20 E1 F1200\nG4 S5\nG1 Y20 E1\nG1 Z0.4\nG1 X0 E1\n"
    )
    tp = gd.read_gcode(path)
    fast = tp.at_speed(2.0)
    total, total_fast = tp.time[-1] - tp.time[0], fast.time[-1] - fast.time[0]
    assert total_fast == pytest.approx((total - 5.0) / 2 + 5.0, rel=1e-12)
    np.testing.assert_allclose(fast.feed_rate, 2 * tp.feed_rate)
    with pytest.raises(gd.ParameterError):
        tp.at_speed(0.0)


BAD = [
    (["--vary", "viscosity=1,2"], "unknown parameter"),
    (["--vary", "deposition_temperature=513:483:10"], "is empty"),
    (["--vary", "deposition_temperature=abc,500"], "must be a number"),
    (["--vary", "deposition_temperature=483:513"], "A:B:STEP"),
    (["--vary", "deposition_temperature"], "NAME=A:B:STEP"),
    (["--vary", "speed_factor=1,1"], "given twice"),
    (["--vary", "speed_factor=1,2", "--vary", "speed_factor=3"], "varied twice"),
    ([], "--vary"),
    (["--vary", "speed_factor=1,2", "--healed", "2"], "healed"),
    (["--vary", "speed_factor=1,2", "--workers", "0"], "--workers"),
    (["--table", "{dir}/missing.csv"], "cannot read"),
    (["--table", "{dir}/bad.csv"], "line 1: unknown parameter"),
    (["--vary", "speed_factor=1,2", "-o", "{dir}/nowhere/w.nc"], "does not exist"),
]


@pytest.mark.parametrize(("words", "message"), BAD, ids=[" ".join(w) or "none" for w, _ in BAD])
def test_cli_bad_input(tmp_path, words, message):
    (tmp_path / "bad.csv").write_text("nozzle,speed_factor\n1,2\n")
    args = [w.format(dir=tmp_path) for w in words]
    if "-o" not in args:
        args += ["-o", str(tmp_path / "w.nc")]
    r = run_cli("sweep", "--dataset", "1", *args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gcode-dem: error:") and message in lines[0]
    assert not (tmp_path / "w.nc").exists()


def test_cli_sweep_and_its_plot(tmp_path):
    """From the command line, on its own local cluster: the window, then its figures."""
    out = tmp_path / "window.nc"
    r = run_cli(
        "sweep",
        "--layers",
        "3",
        "--rows",
        "8",
        "--columns",
        "6",
        "--vary",
        "deposition_temperature=483:513:15",
        "--vary",
        "convection_coefficient=10,30",
        "--cooldown",
        "30",
        "--workers",
        "2",
        "--quiet",
        "-o",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    assert "6 runs over deposition_temperature, convection_coefficient, 0 failed" in r.stdout
    with gd.open_result(out) as ds:
        assert ds.attrs["gcode_dem_result"] == "sweep"
        assert ds.healing_p5.dims == ("deposition_temperature", "convection_coefficient", "kind")
    r = run_cli("plot", str(out), "-o", str(tmp_path / "figs"))
    assert r.returncode == 0, r.stderr
    names = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert names == ["window_healed_fraction.png", "window_healing_p5.png"]
    r = run_cli("plot", str(out), "-o", str(tmp_path / "figs"), "--summary", "nonsense")
    assert r.returncode == 2 and "unknown summary" in r.stderr


def test_cli_on_an_existing_scheduler(client, tmp_path):
    """--scheduler sends the sweep to a cluster that is already running (here the test's
    LocalCluster; a SLURM/PBS cluster from dask-jobqueue is reached the same way)."""
    out = tmp_path / "w.nc"
    address = client.scheduler.address
    r = run_cli(
        "sweep",
        "--dataset",
        "1",
        "--vary",
        "speed_factor=1,2",
        "--cooldown",
        "30",
        "--scheduler",
        address,
        "--quiet",
        "-o",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    with gd.open_result(out) as ds:
        assert (ds.error.values == "").all()
        assert float(ds.print_time.sel(speed_factor=1.0)) == pytest.approx(
            2 * float(ds.print_time.sel(speed_factor=2.0))
        )
    assert len(client.scheduler_info()["workers"]) == 2  # (the cluster is still there)


def test_cli_unreachable_scheduler(tmp_path):
    r = run_cli(
        "sweep",
        "--dataset",
        "1",
        "--vary",
        "speed_factor=1,2",
        "--scheduler",
        "tcp://127.0.0.1:9",
        "-o",
        str(tmp_path / "w.nc"),
    )
    assert r.returncode == 2 and "cannot connect" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
