"""Checkpoints of a run written to a file, and its frames kept crash-safe until it ends.

A run with ``output = OUT`` and ``checkpoint_interval > 0`` keeps, beside ``OUT``, the
directory ``OUT.partial`` (the naming convention :func:`partial_dir`; docs/reliability.md):

* ``frames.bin``: the frames so far, raw rows of ``n`` values (float32, or float64 without
  ``output_float32``) appended as they come. An append-only file survives a crash up to
  its last ``fsync``; HDF5 (NetCDF-4) does not survive one while open.
* ``checkpoint.pkl``: at the first safe point after every ``checkpoint_interval`` seconds
  of wall time, the whole run (state, the stepper's own state, the records of elements and
  contacts, how many frames are durable, their times), replaced atomically (written
  beside, synced, renamed).
* ``skeleton.nc``: the result without frames (coordinates, contact descriptions,
  attributes), written at the first checkpoint; with the two above it is a readable
  partial result (:func:`gcode_dem.dataset.open_result`).

The frames also go into ``OUT``'s temporary NetCDF file as they come (compressed), which
is renamed to ``OUT`` at the end and the directory removed; a resumed run rebuilds that
file's first frames from ``frames.bin``.
A checkpoint belongs to one input and one set of parameters (:func:`fingerprint`).
Checkpoint files are pickles: resume only your own runs' checkpoints.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import shutil
import signal
import time
from collections.abc import Callable, Iterator
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from ._version import __version__
from .errors import GcodeDemError, OutputError

PARTIAL_SUFFIX = ".partial"
CHECKPOINT, FRAMES, SKELETON = "checkpoint.pkl", "frames.bin", "skeleton.nc"
FORMAT = 3  # 2: the contact record keeps the log of the healing rate; 3: and when it healed
#: parameters that do not change the result, so a run may resume with other values
NOT_FINGERPRINTED = ("checkpoint_interval", "output_complevel")
SIGNAL_EXIT = {signal.SIGINT: 130, signal.SIGTERM: 143}


def partial_dir(output: str | Path) -> Path:
    """Where the checkpoint and frames of a run writing ``output`` live."""
    output = Path(output)
    return output.with_name(output.name + PARTIAL_SUFFIX)


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped a run after writing a checkpoint at ``time`` (s simulated)."""

    def __init__(self, signum: int, time: float, directory: Path):
        self.signum, self.time, self.directory = signum, time, directory
        self.exit_status = SIGNAL_EXIT.get(signum, 130)
        super().__init__(f"{signal.Signals(signum).name} at t = {time:.3f} s")


# --------------------------------------------------------------------------- identity
def fingerprint(model: Any) -> dict:
    """What a checkpoint belongs to: the input (a hash of the toolpath's contents; its
    metadata, the slicer's and our time estimates, changes nothing the effective parameters
    do not show), the effective parameters, the version of gcode-dem."""
    digest = hashlib.sha256()
    tp = model.toolpath
    for f in fields(tp):
        if f.name in ("source", "warnings", "metadata"):
            continue
        value = getattr(tp, f.name)
        digest.update(f.name.encode())
        if isinstance(value, np.ndarray):
            digest.update(str(value.dtype).encode())
            digest.update(np.ascontiguousarray(value).data)
        else:
            digest.update(repr(value).encode())
    params = {
        f.name: getattr(model.params, f.name)
        for f in fields(model.params)
        if f.name not in NOT_FINGERPRINTED
    }
    return {
        "version": __version__,
        "input": digest.hexdigest(),
        "source": tp.source,
        "params": params,
    }


def check_fingerprint(saved: dict, now: dict, directory: Path) -> None:
    """Refuse to resume from a checkpoint of another input, parameters or version."""
    where = f"cannot resume from {directory}"
    if saved["version"] != now["version"]:
        raise GcodeDemError(
            f"{where}: written by gcode-dem {saved['version']}, this is {now['version']}"
        )
    changed = [
        f"{name}={saved['params'].get(name)!r} (now {value!r})"
        for name, value in now["params"].items()
        if saved["params"].get(name) != value
    ]
    if changed:
        raise GcodeDemError(f"{where}: it was made with other parameters: {', '.join(changed)}")
    if saved["input"] != now["input"]:
        raise GcodeDemError(
            f"{where}: it is of another input ({saved['source'] or 'a toolpath'}, "
            f"sha256 {saved['input'][:12]}; now {now['source'] or 'a toolpath'}, "
            f"sha256 {now['input'][:12]})"
        )


# --------------------------------------------------------------------------- frames
class FrameFile:
    """Frames appended raw to ``path`` (a :class:`~gcode_dem.stepping.FrameSink`);
    durable up to the last :meth:`sync`. ``keep``: go on after that many frames of an
    earlier run (with their ``times`` and ``plates``), dropping any written after them."""

    def __init__(
        self,
        path: Path,
        n: int,
        dtype: type,
        keep: int = 0,
        times: list[float] | None = None,
        plates: list[float] | None = None,
    ):
        self.path, self.n, self.dtype = path, n, np.dtype(dtype)
        self.times: list[float] = list(times or [])[:keep]
        self.plates: list[float] = list(plates or [])[:keep]
        mode = "r+b" if keep else "wb"
        self._file = open(path, mode)  # noqa: SIM115 - open for the run's length
        self._file.truncate(keep * n * self.dtype.itemsize)
        self._file.seek(0, os.SEEK_END)

    def write(self, time: float, temperature: np.ndarray, plate_temperature: float) -> None:
        self._file.write(np.ascontiguousarray(temperature, self.dtype).data)  # (no copy)
        self.times.append(time)
        self.plates.append(plate_temperature)

    def sync(self) -> int:
        """Make the frames so far durable; returns their number."""
        self._file.flush()
        os.fsync(self._file.fileno())
        return len(self.times)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._file.close()

    def saved_frames(self, rows: int) -> Iterator[np.ndarray]:
        """The frames of the earlier run this one goes on from, read ``rows`` at a time
        (read, not mapped: the pages of a big run would count in the process's memory)."""
        count, size = len(self.times), self.n * self.dtype.itemsize
        if not count:
            return
        self._file.flush()
        with open(self.path, "rb") as f:
            for lo in range(0, count, rows):
                k = min(rows, count - lo)
                yield from np.frombuffer(f.read(k * size), self.dtype).reshape(k, self.n)


def read_frames(path: Path, n: int, dtype: Any, count: int) -> np.ndarray:
    """``count`` raw frames of ``n`` values from ``path``, memory-mapped."""
    if count == 0 or n == 0:
        return np.empty((count, n), dtype)
    return np.memmap(path, dtype=dtype, mode="r", shape=(count, n))


# --------------------------------------------------------------------------- checkpoints
def load_checkpoint(directory: Path) -> dict | None:
    """The checkpoint in ``directory``, or None if there is none."""
    path = directory / CHECKPOINT
    if not path.is_file():
        return None
    try:
        with open(path, "rb") as f:
            saved = pickle.load(f)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError) as exc:
        raise GcodeDemError(f"{path}: not a readable checkpoint ({exc})") from None
    if not isinstance(saved, dict) or saved.get("format") != FORMAT:
        raise GcodeDemError(f"{path}: not a checkpoint of this version of gcode-dem")
    return saved


def write_atomic(path: Path, write: Callable[[Any], None]) -> None:
    """``write(file)`` into a file beside ``path``, synced, then renamed to ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


class Checkpointer:
    """Writes checkpoints at the run's safe points (``Observers.safe_point``) every
    ``interval`` seconds of wall time, and when a signal asks the run to stop.

    ``payload()`` returns what to save besides the frame count and times (the run's
    snapshot and records); ``first_save()`` runs before the first checkpoint (it writes
    the skeleton).
    """

    def __init__(
        self,
        directory: Path,
        interval: float,
        frames: FrameFile,
        payload: Callable[[], dict],
        first_save: Callable[[], None],
        saved_before: bool = False,
    ):
        self.directory, self.interval, self.frames = directory, interval, frames
        self.payload, self.first_save = payload, first_save
        self.pending: int | None = None  # a signal asking to stop
        self.last_time: float | None = None  # simulated time of the last checkpoint
        self.saved = saved_before
        self._due = time.monotonic() + interval

    def safe_point(self, t: float) -> None:
        if self.pending is not None:
            self.save(t)
            raise Interrupted(self.pending, t, self.directory)
        if time.monotonic() >= self._due:
            self.save(t)

    def save(self, t: float) -> None:
        if not self.saved:
            self.first_save()
        count = self.frames.sync()
        payload = {
            "format": FORMAT,
            "time": t,
            "frames": count,
            "times": np.asarray(self.frames.times),
            "plates": np.asarray(self.frames.plates),
            **self.payload(),
        }
        write_atomic(self.directory / CHECKPOINT, lambda f: pickle.dump(payload, f, protocol=5))
        self.saved, self.last_time = True, t
        self._due = time.monotonic() + self.interval

    @contextlib.contextmanager
    def signals(self) -> Iterator[None]:
        """SIGINT and SIGTERM ask for a checkpoint and a stop at the next safe point (a
        second one stops at once); only in the main thread, where Python takes signals."""
        previous = {}

        def ask(signum: int, frame: object) -> None:
            if self.pending is not None:
                raise KeyboardInterrupt
            self.pending = signum

        try:
            for s in SIGNAL_EXIT:
                previous[s] = signal.signal(s, ask)
        except ValueError:  # not the main thread
            pass
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


def remove_partial(output: Path) -> None:
    """Remove what a run of ``output`` left: its partial directory and the temporary
    files of an unfinished final write (``.OUT.*.part``)."""
    shutil.rmtree(partial_dir(output), ignore_errors=True)
    for stale in output.parent.glob(f".{output.name}.*.part"):
        with contextlib.suppress(OSError):
            stale.unlink()


def output_error(output: Path, exc: OSError, saved: float | None) -> OutputError:
    """One line for a failed write during a run, saying what is kept."""
    kept = (
        f"; the checkpoint at t = {saved:.3f} s is kept in {partial_dir(output)} (resume it)"
        if saved is not None
        else ""
    )
    what = (
        str(exc)
        if isinstance(exc, OutputError)
        else f"{output}: cannot write ({exc.strerror or exc})"
    )
    return OutputError(what + kept)
