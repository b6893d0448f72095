"""Checkpoints, resume and partial results: runs killed (SIGKILL), interrupted (SIGINT,
SIGTERM), crashed at chosen moments and starved of disk, each resumed and compared with the
same run not interrupted."""

from __future__ import annotations

import errno
import os
import pickle
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import PRUSA_BOX, run_cli

import gcode_dem as gd
from gcode_dem import checkpoint as ck

PART = (6, 20, 20)  # 2,400 elements: 1-2 s of stepping whatever the method
# "multirate, compiled": its fast set and records in numba's loops (a part of any size)
METHODS = ("euler", "euler+trbdf2", "heun+trbdf2", "rk3+trbdf2", "multirate", "multirate, compiled")
RESULTS = (
    "contact_bond_time",
    "contact_healing",
    "contact_peak_temperature",
    "contact_time_to_last_below",
    "time_above_tg",
    "last_below_tg_time",
    "reheat_peak_temperature",
)


def params(method: str, interval: float = 0.1) -> gd.Parameters:
    if method == "multirate, compiled":
        return gd.Parameters(
            method="multirate", checkpoint_interval=interval, compiled_min_elements=0
        )
    return gd.Parameters(method=method, checkpoint_interval=interval)


@pytest.fixture(scope="module")
def uninterrupted():
    """Each method's result in one go (in memory: no checkpoints)."""
    cache = {}

    def get(method: str):
        if method not in cache:
            cache[method] = gd.simulate(gd.rectangle(*PART), params(method, 0)).load()
        return cache[method]

    return get


def assert_same_result(ds, ref) -> None:
    """Temperatures within 1e-9 K at every frame (in the file's precision: the in-memory
    ``ref`` rounded to float32 by default), the same bond and element results, the energy
    balance closed over the whole run."""
    assert ds.attrs["complete"] == 1
    np.testing.assert_array_equal(ds.time.values, ref.time.values)
    a = ds.temperature.values
    b = ref.temperature.values.astype(a.dtype)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    assert np.nanmax(np.abs(a - b)) <= 1e-9
    for name in RESULTS:
        np.testing.assert_allclose(ds[name].values, ref[name].values, rtol=0, atol=1e-12)
    assert ds.attrs["n_steps"] == ref.attrs["n_steps"]
    assert ds.attrs["energy_balance_relative_error"] < 1e-8
    assert ds.attrs["energy_deposited"] == pytest.approx(ref.attrs["energy_deposited"], 1e-12)


def assert_valid_partial(out: Path, ref) -> float:
    """The partial result beside ``out`` opens, is marked incomplete, and its frames are
    the uninterrupted run's first frames; returns the time it reached."""
    part = gd.open_result(out)
    assert part.attrs["complete"] == 0
    reached = part.attrs["simulated_time"]
    times = part.time.values
    assert len(times) >= 1 and np.all(np.diff(times) > 0) and times[-1] <= reached + 1e-9
    temp = part.temperature.values
    deposited = part.deposition_time.values[None, :] <= times[:, None] - 1e-9
    assert not np.isnan(temp[deposited]).any()
    k = len(times)
    np.testing.assert_array_equal(temp, ref.temperature.values[:k].astype(temp.dtype))
    assert np.all(part.time_above_tg.values <= ref.time_above_tg.values + 1e-12)
    part.close()
    return reached


class Crash(BaseException):
    """What a crash looks like from inside: the run stops at once, nothing cleans up."""


def crash_after_checkpoint(monkeypatch, t_save: float, t_crash: float) -> None:
    """Make the run checkpoint at its first safe point from ``t_save`` on, go on, and die
    at the first from ``t_crash`` on (the frames written in between are not in the
    checkpoint)."""
    original = ck.Checkpointer.safe_point
    state = {"saved": False}

    def safe_point(self, t):
        original(self, t)
        if not state["saved"] and t >= t_save:
            self.save(t)
            state["saved"] = True
        elif state["saved"] and t >= t_crash:
            raise Crash

    monkeypatch.setattr(ck.Checkpointer, "safe_point", safe_point)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("phase", ["print", "cooldown"])
def test_crash_then_resume_is_the_uninterrupted_run(
    tmp_path, monkeypatch, uninterrupted, method, phase
):
    ref = uninterrupted(method)
    print_end = ref.attrs["print_end_time"]
    t_save = 0.4 * print_end if phase == "print" else print_end + 30.0
    out = tmp_path / "r.nc"
    with monkeypatch.context() as m:
        crash_after_checkpoint(m, t_save, t_save + 5.0)
        with pytest.raises(Crash):
            gd.simulate(gd.rectangle(*PART), params(method, 1e6), output=out)
    assert not out.exists()
    saved = ck.load_checkpoint(ck.partial_dir(out))
    assert (
        saved["run"]["phase"] == ("print" if phase == "print" else "cooldown") or method == "euler"
    )
    reached = assert_valid_partial(out, ref)
    assert reached == pytest.approx(t_save, abs=20.0)
    ds = gd.simulate(gd.rectangle(*PART), params(method, 1e6), output=out, resume=True)
    assert_same_result(ds, ref)
    ds.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.nc"]  # nothing left beside it


def _kill_at_random(out: Path, method: str, seed: int) -> subprocess.Popen:
    """A fresh interpreter runs the part writing ``out``; SIGKILL at a random moment after
    its first checkpoint."""
    code = (
        "import gcode_dem as gd\n"
        f"gd.simulate(gd.rectangle(*{PART}), gd.Parameters(method={method!r}, "
        f"checkpoint_interval=0.1), output={str(out)!r})\n"
    )
    rng = random.Random(seed)
    for _ in range(5):
        proc = subprocess.Popen([sys.executable, "-c", code])
        checkpoint = ck.partial_dir(out) / ck.CHECKPOINT
        while not checkpoint.exists() and proc.poll() is None:
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 0.8))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return proc
        out.unlink(missing_ok=True)  # it ended first: again, sooner
    pytest.fail("the run always ended before it could be killed")


@pytest.mark.parametrize(("method", "seed"), [("heun+trbdf2", 1), ("multirate", 2), ("euler", 3)])
def test_sigkill_then_resume(tmp_path, uninterrupted, method, seed):
    out = tmp_path / "k.nc"
    proc = _kill_at_random(out, method, seed)
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()
    ref = uninterrupted(method)
    assert_valid_partial(out, ref)
    ds = gd.simulate(gd.rectangle(*PART), params(method), output=out, resume=True)
    assert_same_result(ds, ref)
    ds.close()
    assert not ck.partial_dir(out).exists()


@pytest.mark.parametrize(("signum", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_writes_a_checkpoint_and_says_how_to_resume(tmp_path, uninterrupted, signum, status):
    out = tmp_path / "s.nc"
    args = ["rectangle", "--layers", "6", "--rows", "20", "--columns", "20", "-o", str(out)]
    args += ["--set", "method=heun+trbdf2", "--set", "checkpoint_interval=0.2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "gcode_dem", *args], stderr=subprocess.PIPE, text=True
    )
    while not (ck.partial_dir(out) / ck.CHECKPOINT).exists():  # stepping has begun
        assert proc.poll() is None
        time.sleep(0.01)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert "checkpoint written" in err and "--resume" in err and "Traceback" not in err
    assert not out.exists()
    again = err.strip().splitlines()[-1].split("go on with: ", 1)[1]
    assert again.endswith("--resume")
    res = run_cli(*args, "--resume")
    assert res.returncode == 0, res.stderr
    ds = gd.open_result(out)
    assert_same_result(ds, uninterrupted("heun+trbdf2"))
    ds.close()


def test_resume_refused_for_other_parameters_or_input(tmp_path, monkeypatch):
    out = tmp_path / "p.nc"
    gcode = tmp_path / "part.gcode"
    gcode.write_bytes(PRUSA_BOX.read_bytes())
    with monkeypatch.context() as m:
        crash_after_checkpoint(m, 5.0, 10.0)
        with pytest.raises(Crash):
            gd.simulate(gcode, params("heun+trbdf2", 1e6), output=out)
    res = run_cli(
        "simulate",
        gcode,
        "-o",
        out,
        "--set",
        "method=heun+trbdf2",
        "--resume",
        "--set",
        "convection_coefficient=20",
    )
    assert res.returncode == 2
    assert "convection_coefficient" in res.stderr and "now 20" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    lines = gcode.read_text().splitlines()
    first_move = next(i for i, line in enumerate(lines) if line.startswith("G1 X"))
    lines.insert(first_move, "G1 X1 Y1")  # one more travel: another toolpath
    gcode.write_text("\n".join(lines) + "\n")
    res = run_cli("simulate", gcode, "-o", out, "--set", "method=heun+trbdf2", "--resume")
    assert res.returncode == 2 and "another input" in res.stderr, res.stderr
    # the checkpoint is still there, and a fresh run (no --resume) replaces it
    assert (ck.partial_dir(out) / ck.CHECKPOINT).exists()
    res = run_cli("simulate", gcode, "-o", out, "--set", "method=heun+trbdf2", "--quiet")
    assert res.returncode == 0 and out.exists() and not ck.partial_dir(out).exists()


def test_resume_without_checkpoint_starts_over_with_a_warning(tmp_path):
    out = tmp_path / "w.nc"
    with pytest.warns(UserWarning, match="no checkpoint to resume"):
        ds = gd.simulate(gd.rectangle(2, 4, 4), output=out, resume=True)
    assert ds.attrs["complete"] == 1
    ds.close()
    with pytest.raises(gd.GcodeDemError, match="output file"):
        gd.simulate(gd.rectangle(2, 4, 4), resume=True)


def test_disk_full_keeps_the_last_checkpoint(tmp_path, monkeypatch, uninterrupted):
    out = tmp_path / "d.nc"
    ref = uninterrupted("heun+trbdf2")
    original = ck.FrameFile.write
    count = {"n": 0}

    def write(self, *args):
        count["n"] += 1
        if count["n"] == 300:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        original(self, *args)

    with monkeypatch.context() as m:
        m.setattr(ck.FrameFile, "write", write)
        crash_after_checkpoint(m, 10.0, float("inf"))
        with pytest.raises(gd.OutputError, match="No space left on device") as info:
            gd.simulate(gd.rectangle(*PART), params("heun+trbdf2", 1e6), output=out)
    message = str(info.value)
    assert "checkpoint at t = " in message and "kept" in message and "\n" not in message
    assert not out.exists()
    assert_valid_partial(out, ref)
    ds = gd.simulate(gd.rectangle(*PART), params("heun+trbdf2"), output=out, resume=True)
    assert_same_result(ds, ref)
    ds.close()


def test_disk_full_in_the_cli_is_one_line_exit_2(tmp_path, monkeypatch):
    def fail(self, *args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(ck.FrameFile, "write", fail)
    out = tmp_path / "e.nc"
    res = run_cli("rectangle", "--dataset", "1", "-o", out)
    assert res.returncode == 2 and "No space left on device" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_a_fresh_run_removes_what_a_dead_one_left(tmp_path):
    out = tmp_path / "g.nc"
    stale_dir = ck.partial_dir(out)
    stale_dir.mkdir()
    (stale_dir / ck.FRAMES).write_bytes(b"\0" * 1000)
    stale_tmp = tmp_path / ".g.nc.abc123.part"
    stale_tmp.write_bytes(b"garbage")
    other = tmp_path / ".other.nc.abc123.part"
    other.write_bytes(b"not ours")
    ds = gd.simulate(gd.rectangle(2, 4, 4), output=out)
    ds.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == [other.name, "g.nc"]


def test_checkpoint_is_a_pickle_of_the_whole_run(tmp_path, monkeypatch):
    out = tmp_path / "c.nc"
    with monkeypatch.context() as m:
        crash_after_checkpoint(m, 3.0, 4.0)
        with pytest.raises(Crash):
            gd.simulate(gd.paper_dataset(1), params("multirate", 1e6), output=out)
    with open(ck.partial_dir(out) / ck.CHECKPOINT, "rb") as f:
        saved = pickle.load(f)
    assert saved["format"] == ck.FORMAT and saved["run"]["phase"] == "print"
    assert {"T", "na", "lost_air"} <= set(saved["run"]["state"])
    assert {"t", "prev_T", "prev_quad"} <= set(saved["run"]["stepper"])
    assert saved["record"].contacts is not None
    assert saved["fingerprint"]["params"]["method"] == "multirate"
    assert "checkpoint_interval" not in saved["fingerprint"]["params"]


def test_progress_lines_where_no_terminal(tmp_path, monkeypatch):
    import io

    from gcode_dem import simulation

    monkeypatch.setattr(simulation, "LOG_EVERY", 0.0)
    model = gd.build_model(gd.paper_dataset(1))
    log = io.StringIO()
    simulation.run_to_file(model, tmp_path / "l.nc", log=log)
    lines = log.getvalue().splitlines()
    assert len(lines) > 10
    last = lines[-1]
    assert "simulated" in last and "elements deposited" in last and "left" in last
    assert "last checkpoint" in last
    assert any("of the print left" in line for line in lines)
    assert "of the cooldown left" in last


def test_time_left_grows_with_the_part():
    """A print's work grows with the elements deposited: half way through a uniform print
    three quarters of its element-seconds are still to come, three times the wall time so
    far (a constant rate would say once); in the cooldown, the cooldown's own rate."""
    from gcode_dem import simulation

    model = gd.build_model(gd.rectangle(4, 10, 10))
    time_left = simulation.TimeLeft(model)
    end_print, end = float(model.schedule.print_end), float(model.schedule.end)
    assert np.isnan(time_left(0.0, 0.0)[0])  # (nothing done yet)
    left, covers = time_left(0.5 * end_print, 10.0)
    assert covers == "of the print" and left == pytest.approx(30.0, rel=0.05)
    resumed = simulation.TimeLeft(model)  # from half way on: a quarter done in 10 s
    resumed(0.5 * end_print, 100.0)
    assert resumed(np.sqrt(0.5) * end_print, 110.0)[0] == pytest.approx(20.0, rel=0.05)
    assert time_left(end_print + 10.0, 100.0)[1] == "of the cooldown"
    left, _ = time_left(end_print + 20.0, 110.0)  # 10 s of wall per 10 s simulated
    assert left == pytest.approx(end - end_print - 20.0)
    assert time_left.text(end_print + 20.0, 110.0).endswith("s of the cooldown left")


def test_a_crash_while_writing_the_result_loses_no_stepping(tmp_path, monkeypatch, uninterrupted):
    from gcode_dem import dataset

    out = tmp_path / "f.nc"
    ref = uninterrupted("multirate")
    with monkeypatch.context() as m:
        crash_after_checkpoint(m, 20.0, float("inf"))

        original = dataset.NetCDFSink.finish

        def finish(self, *args, **kwargs):
            if self.path == out:  # (the result, not the skeleton)
                # the file closed, as a process that died leaves it: a handle left open
                # would be closed by the garbage collector, in whatever thread is running,
                # beside dask's reads of the next result (a segfault on CI)
                self.abort()
                raise Crash
            return original(self, *args, **kwargs)

        m.setattr(dataset.NetCDFSink, "finish", finish)
        with pytest.raises(Crash):
            gd.simulate(gd.rectangle(*PART), params("multirate", 1e6), output=out)
    saved = ck.load_checkpoint(ck.partial_dir(out))
    assert "done" in saved and "run" not in saved  # the last checkpoint: stepping over
    part = gd.open_result(out)
    assert part.attrs["complete"] == 0 and part.sizes["time"] == ref.sizes["time"]
    part.close()
    ds = gd.simulate(gd.rectangle(*PART), params("multirate"), output=out, resume=True)
    assert_same_result(ds, ref)
    assert ds.attrs["resumed_from_time"] == pytest.approx(ref.attrs["end_time"])
    ds.close()
