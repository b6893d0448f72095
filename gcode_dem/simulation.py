"""The pipeline: toolpath -> elements -> contacts -> network -> stepping -> Dataset
(orchestration only: the schema of the result is :mod:`gcode_dem.dataset`'s)."""

from __future__ import annotations

import dataclasses
import itertools
import math
import time as _time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO, TextIO

import numpy as np

from .contacts import Contacts, find_contacts
from .elements import Elements, bead_width, place_elements
from .errors import GcodeDemError, OutputError
from .network import Network, build_network
from .parameters import FRAME_SPACING_COOLING, FRAME_SPACING_PRINTING, Parameters
from .records import REHEAT_TOLERANCE, ContactRecord, ElementRecord
from .stepping import (
    EVENT_RESOLUTION,
    Observers,
    Problem,
    Schedule,
    choose_time_step,
    make_schedule,
    run,
)
from .stepping.driver import Run, resolve_method
from .toolpath import Toolpath, check_toolpath

if TYPE_CHECKING:
    import xarray as xr


@dataclass(frozen=True, eq=False)
class Model:
    """Everything the stepper needs, built from a toolpath and parameters."""

    toolpath: Toolpath
    params: Parameters
    elements: Elements
    contacts: Contacts
    network: Network
    deposition_time: np.ndarray  # (n,) s from the first deposition
    deposition_temperature: np.ndarray  # (n,) K
    schedule: Schedule
    time_step: float
    convection: tuple[np.ndarray, np.ndarray] | None = None  # (times, h) with a part fan

    @cached_property
    def problem(self) -> Problem:
        """What the stepper solves (built once: its conductance matrix is cached)."""
        return Problem(
            self.network,
            self.deposition_time,
            self.deposition_temperature,
            self.schedule,
            self.params,
            self.time_step,
            self.convection,
        )


def build_model(toolpath: Toolpath, params: Parameters | None = None) -> Model:
    """Place elements, find contacts, build the network and the schedule.

    File settings (nozzle and bed temperatures, fan) apply unless the parameters say
    otherwise (``*_from_file``); the effective values end up in ``Model.params``.
    """
    params = params or Parameters()
    check_toolpath(toolpath)
    toolpath = toolpath.at_speed(params.speed_factor)
    plate_file = float(toolpath.metadata.get("plate_temperature_K", -1.0))
    if params.plate_temperature_from_file and plate_file > 0:
        params = dataclasses.replace(params, plate_temperature=plate_file)
    elements = place_elements(toolpath)
    contacts = find_contacts(elements, params.contact_tolerance, bead_width(elements))
    # (a rectangle extrudes exactly one sphere per element: both capacities agree there)
    network = build_network(elements, contacts, params, params.element_capacity)
    file_temp = elements.deposition_temperature
    if not params.deposition_temperature_from_file:
        file_temp = np.full(len(elements), np.nan)
    dep_temp = np.where(np.isfinite(file_temp), file_temp, params.deposition_temperature)
    if np.any(dep_temp <= params.ambient_temperature):
        raise GcodeDemError(
            f"{toolpath.source}: deposition temperature {dep_temp.min():g} K is not above "
            f"ambient {params.ambient_temperature:g} K"
        )
    rel_time = elements.deposition_time - elements.deposition_time[0]
    limit = network.stability_limit(float(dep_temp.max()))
    params = _resolve_numerics(params, len(elements), rel_time, limit)
    schedule = make_schedule(rel_time, params)
    dt = choose_time_step(network, _deposition_interval(elements), limit, params)
    convection = _fan_schedule(toolpath, elements.deposition_time[0], params)
    return Model(
        toolpath, params, elements, contacts, network, rel_time, dep_temp, schedule, dt, convection
    )


def _resolve_numerics(
    params: Parameters, n: int, deposition_time: np.ndarray, stability_limit: float
) -> Parameters:
    """Parameters with ``method = "auto"`` and automatic frame spacings made definite."""
    changes: dict = {}
    print_time = float(deposition_time[-1])
    if params.method == "auto":
        intervals = np.diff(np.unique(deposition_time)) / stability_limit
        changes["method"] = resolve_method(params, n, intervals)
    printing, cooling = params.output_interval_printing, params.output_interval_cooling
    if printing is None or cooling is None:
        base_p = printing or FRAME_SPACING_PRINTING
        base_c = cooling or FRAME_SPACING_COOLING
        values = n * (print_time / base_p + params.cooldown_duration() / base_c)
        factor = 1.0
        for k in itertools.count():  # 1, 2, 5, 10, 20, 50, ...
            factor = (1, 2, 5)[k % 3] * 10 ** (k // 3)
            if values / factor <= params.output_max_values:
                break
        changes["output_interval_printing"] = printing or base_p * factor
        changes["output_interval_cooling"] = cooling or base_c * factor
    return dataclasses.replace(params, **changes) if changes else params


def _fan_schedule(
    toolpath: Toolpath, t0: float, params: Parameters
) -> tuple[np.ndarray, np.ndarray] | None:
    """Convection coefficient in time from the part fan (M106/M107), or None without one."""
    fan = toolpath.fan
    if not np.any(fan > 0) or params.fan_convection_coefficient == 0:
        return None
    change = np.concatenate([[True], fan[1:] != fan[:-1]])
    times = toolpath.time[:-1][change] - t0
    values = params.convection_coefficient + params.fan_convection_coefficient * fan[change]
    times[0] = min(times[0], 0.0)
    return times, values


def _deposition_interval(elements: Elements) -> float:
    """Typical time between two elements of one road, s (median; inf if no road has two)."""
    same_road = elements.road[1:] == elements.road[:-1]
    gaps = np.diff(elements.deposition_time)[same_road]
    gaps = gaps[gaps > 0]
    return float(np.median(gaps)) if len(gaps) else float("inf")


def simulate(
    source: Toolpath | str | Path | BinaryIO | TextIO,
    params: Parameters | None = None,
    *,
    progress: Callable[[float], None] | None = None,
    output: str | Path | None = None,
    resume: bool = False,
) -> xr.Dataset:
    """Simulate the thermal history of a print.

    Parameters
    ----------
    source : Toolpath, path or stream
        A toolpath (:func:`gcode_dem.rectangle`, :func:`gcode_dem.paper_dataset`,
        :func:`gcode_dem.read_gcode`) or a G-code file to read.
    params : Parameters, optional
        Table 1 of the paper by default.
    progress : callable, optional
        Called with the simulated time (s) after each event.
    output : path, optional
        Stream the result to this NetCDF file and return it opened lazily. While it runs,
        checkpoints every ``params.checkpoint_interval`` s of wall time beside it (in
        ``output + ".partial"``; :func:`gcode_dem.open_result` reads them as a partial
        result).
    resume : bool
        Go on from the last checkpoint of a run writing ``output`` (see
        :func:`run_to_file`).

    Returns
    -------
    xarray.Dataset
        See :mod:`gcode_dem.dataset` for the layout.
    """
    if not isinstance(source, Toolpath):
        if not isinstance(source, str | Path) and not hasattr(source, "read"):
            raise GcodeDemError(
                f"cannot simulate a {type(source).__name__}; give a Toolpath or a G-code file"
            )
        from .gcode import read_gcode

        source = read_gcode(source, params)
    model = build_model(source, params)
    return run_model(model, progress=progress, output=output, resume=resume)


def run_model(
    model: Model,
    progress: Callable[[float], None] | None = None,
    output: str | Path | None = None,
    resume: bool = False,
) -> xr.Dataset:
    """Step a built model and return its Dataset.

    With ``output``, frames stream to that NetCDF file as they are computed (memory does
    not grow with the number of frames) and the file, renamed into place once complete, is
    returned opened lazily; without, the Dataset is assembled in memory.
    """
    from . import dataset as schema

    if output is not None:
        return schema.open_result(run_to_file(model, output, progress, resume=resume).path)
    if resume:
        raise GcodeDemError("resume needs the output file whose checkpoint to go on from")
    sink = schema.MemorySink((len(model.schedule.output_times), len(model.elements)))
    attrs, element_vars, contact_vars = _step(model, sink, progress)
    coords = schema.element_coords(model)
    return schema.build_dataset(sink, coords, attrs, element_vars, contact_vars)


class _Discard:
    """A frame sink that keeps nothing."""

    def write(self, time: float, temperature: np.ndarray, plate_temperature: float) -> None:
        pass


def run_without_frames(model: Model) -> tuple[dict, dict, dict]:
    """Step a built model keeping only what its records follow (for summaries such as a
    sweep's): the result's attributes, per-element and per-contact variables as
    ``name -> (values, units, long_name)``; no frame is kept."""
    return _step(model, _Discard(), None)


@dataclass(frozen=True)
class FileResult:
    """A result written to NetCDF, without opening it (no xarray): its path, global
    attributes, and the frame at the print's end (K, NaN before deposition)."""

    path: Path
    attrs: dict
    print_end_frame: np.ndarray


class _Watch:
    """A frame sink that passes frames on and keeps the one at ``time``."""

    def __init__(self, sink, time: float):  # noqa: ANN001 - any FrameSink
        self.sink, self.time, self.frame = sink, time, np.empty(0)

    def write(self, time: float, temperature: np.ndarray, plate_temperature: float) -> None:
        if abs(time - self.time) <= EVENT_RESOLUTION:
            self.frame = np.array(temperature)
        self.sink.write(time, temperature, plate_temperature)


def run_to_file(
    model: Model,
    output: str | Path,
    progress: Callable[[float], None] | None = None,
    *,
    resume: bool = False,
    log: TextIO | None = None,
) -> FileResult:
    """Step a built model, streaming its result to the NetCDF file ``output``.

    With ``checkpoint_interval > 0`` the run keeps checkpoints and its frames beside
    ``output`` until it ends (:mod:`gcode_dem.checkpoint`); ``resume`` goes on from the
    last one (refused if it is of another input or other parameters; without one, the
    run starts from the beginning, with a warning). ``log``: a plain progress line every
    :data:`LOG_EVERY` seconds of wall time to this stream.
    """
    from . import checkpoint as ck

    output = Path(output)
    if output.is_dir():
        raise OutputError(f"{output}: is a directory")
    if not output.parent.is_dir():
        raise OutputError(f"{output}: directory {output.parent} does not exist")
    saved = fingerprint = None
    if resume:
        directory = ck.partial_dir(output)
        saved = ck.load_checkpoint(directory)
        if saved is None:
            warnings.warn(
                f"{output}: no checkpoint to resume in {directory}; starting from the beginning",
                stacklevel=2,
            )
        else:
            fingerprint = ck.fingerprint(model)  # (hashed once: the run keeps it)
            ck.check_fingerprint(saved["fingerprint"], fingerprint, directory)
    if saved is None:
        ck.remove_partial(output)  # what a dead run of the same output left
    if log is not None:
        progress = _ProgressLog(model, log, progress, saved)
    if model.params.checkpoint_interval == 0 and saved is None:
        return _run_streaming(model, output, progress)
    return _Checkpointed(model, output, progress, saved, fingerprint).run()


def _run_streaming(
    model: Model, output: Path, progress: Callable[[float], None] | None
) -> FileResult:
    """Frames straight into the NetCDF file (no checkpoints)."""
    from . import dataset as schema

    p = model.params
    sink = schema.NetCDFSink(
        output, schema.element_coords(model), float32=p.output_float32, complevel=p.output_complevel
    )
    watch = _Watch(sink, model.schedule.print_end)
    try:
        attrs, element_vars, contact_vars = _step(model, watch, progress)
    except BaseException as exc:
        sink.abort(exc)
        raise
    path = sink.finish(element_vars, attrs, contact_vars)
    return FileResult(path, attrs, watch.frame)


class _Tee:
    """A frame sink writing to two."""

    def __init__(self, *sinks):  # noqa: ANN002 - FrameSinks
        self.sinks = sinks

    def write(self, time: float, temperature: np.ndarray, plate_temperature: float) -> None:
        for sink in self.sinks:
            sink.write(time, temperature, plate_temperature)


class _Checkpointed:
    """A run writing ``output`` with checkpoints (see :func:`run_to_file`).

    Frames go both into the NetCDF file (compressed as they come, as without checkpoints)
    and, raw, into the partial directory: the NetCDF file is not readable after a crash,
    the raw frames are up to the last checkpoint. A resumed run rebuilds its NetCDF file's
    first frames from them.
    """

    def __init__(
        self,
        model: Model,
        output: Path,
        progress,  # noqa: ANN001 - a progress callback
        saved: dict | None,
        fingerprint: dict | None = None,
    ):
        from . import checkpoint as ck
        from . import dataset as schema

        self.model, self.output, self.saved = model, output, saved
        self.directory = directory = ck.partial_dir(output)
        p = model.params
        try:
            directory.mkdir(exist_ok=True)
            self.frames = ck.FrameFile(
                directory / ck.FRAMES,
                len(model.elements),
                np.float32 if p.output_float32 else np.float64,
                *((saved["frames"], list(saved["times"]), list(saved["plates"])) if saved else ()),
            )
        except OSError as exc:
            raise ck.output_error(output, exc, None) from None
        self.sink = schema.NetCDFSink(
            output,
            schema.element_coords(model),
            float32=p.output_float32,
            complevel=p.output_complevel,
        )
        self.watch = _Watch(self.sink, model.schedule.print_end)
        self.record = saved["record"] if saved else _records(model)
        self.wall_before = saved["wall"] if saved else 0.0
        self.observers = Observers(_Tee(self.frames, self.watch), self.record, progress)
        self.done = saved.get("done") if saved else None
        self.fingerprint = fingerprint or ck.fingerprint(model)
        self.checkpointer = ck.Checkpointer(
            directory,
            p.checkpoint_interval or math.inf,
            self.frames,
            self._payload,
            lambda: schema.write_skeleton(directory / ck.SKELETON, model, self.record),
            saved_before=saved is not None,
        )
        self.observers.safe_point = self.checkpointer.safe_point
        if progress is not None and hasattr(progress, "checkpointer"):
            progress.checkpointer = self.checkpointer
        self.stepping = None
        if self.done is None:
            self.stepping = Run(model.problem, self.observers, saved["run"] if saved else None)
        self._start = _time.perf_counter()

    def _payload(self) -> dict:
        wall = self.wall_before + _time.perf_counter() - self._start
        state = {"run": self.stepping.snapshot()} if self.done is None else {"done": self.done}
        return {"fingerprint": self.fingerprint, "record": self.record, "wall": wall, **state}

    def run(self) -> FileResult:
        from . import checkpoint as ck
        from . import dataset as schema

        cp = self.checkpointer
        try:
            for k, frame in enumerate(self.frames.saved_frames(self.sink.rows)):  # (resumed)
                self.watch.write(self.frames.times[k], frame, self.frames.plates[k])
            if self.done is None:
                with cp.signals():
                    energy, steps = self.stepping.run()
                wall = self.wall_before + _time.perf_counter() - self._start
                self.done = {"energy": energy, "steps": steps, "wall": wall}
                if cp.saved:  # a kill while writing the result below loses no stepping
                    cp.save(self.model.schedule.end)
            attrs = schema.result_attrs(
                self.model, self.done["energy"], self.done["steps"], self.done["wall"]
            )
            if self.saved is not None:  # (stepping_wall_time is then of all the run's parts)
                attrs.update(
                    resumed_from_time=float(self.saved["time"]), resumed_from_time_units="s"
                )
            element_vars = schema.element_vars(self.model, self.record)
            contact_vars = schema.contact_vars(self.model, self.record.contacts)
        except BaseException as exc:
            self.sink.abort(exc)
            self.frames.close()
            if not cp.saved:
                ck.remove_partial(self.output)
            if isinstance(exc, OSError):  # (OutputError too: the sink's own)
                kept = (
                    None  # (the time of the checkpoint kept: this run's last, or the one resumed)
                )
                if cp.saved:
                    kept = cp.last_time if cp.last_time is not None else float(self.saved["time"])
                raise ck.output_error(self.output, exc, kept) from None
            raise
        path = self.sink.finish(element_vars, attrs, contact_vars)
        self.frames.close()
        ck.remove_partial(self.output)
        return FileResult(path, attrs, self.watch.frame)


#: Wall time between two lines of a progress log, s.
LOG_EVERY = 30.0


class TimeLeft:
    """Wall time left of a run (``time_left(t, wall)`` -> seconds, what they cover), from
    ``first`` on, or the first ``(t, wall)`` it is given (a resumed run's start included). While
    printing, the work still to come is weighed by the elements deposited, each counted
    from its deposition: a print's work grows with the part, and a constant rate would put
    the time left of a large print at a fraction of what it is. In the cooldown, the
    cooldown's own rate."""

    def __init__(self, model: Model, first: tuple[float, float] | None = None):
        self.dep = model.deposition_time
        self.print_end, self.end = float(model.schedule.print_end), float(model.schedule.end)
        self.cum_dep = np.concatenate([[0.0], np.cumsum(self.dep)])
        self.first = first  # (t, wall) counted from: the first call's by default
        self.cooling_from: tuple[float, float] | None = None  # (t, wall) at the print's end

    def printed(self, t: float) -> float:
        """Element-seconds of printing up to ``t``."""
        t = min(t, self.print_end)
        k = int(np.searchsorted(self.dep, t, side="right"))
        return t * k - float(self.cum_dep[k])

    def __call__(self, t: float, wall: float) -> tuple[float, str]:
        if self.first is None:
            self.first = (t, wall)
        if t < self.print_end:
            done = self.printed(t) - self.printed(self.first[0])
            rest = self.printed(self.print_end) - self.printed(t)
            elapsed = wall - self.first[1]
            return (elapsed * rest / done if done > 0 else math.nan), "of the print"
        if self.cooling_from is None:
            self.cooling_from = (t, wall)
        t_c, wall_c = self.cooling_from
        rate = (wall - wall_c) / (t - t_c) if t > t_c else math.nan
        return rate * (self.end - t), "of the cooldown"

    def text(self, t: float, wall: float) -> str:
        """``"about 90 s of the print left"``."""
        left, covers = self(t, wall)
        return f"{f'about {left:.0f} s' if math.isfinite(left) else 'time'} {covers} left"


class _ProgressLog:
    """A plain line every :data:`LOG_EVERY` s of wall time (where no progress bar shows:
    batch jobs, clusters, CI): simulated time, elements deposited, wall time, estimated
    time left, last checkpoint."""

    def __init__(self, model: Model, stream: TextIO, then, saved: dict | None):  # noqa: ANN001
        self.model, self.stream, self.then = model, stream, then
        self.checkpointer = None  # set by the run, if it checkpoints
        self.start = _time.perf_counter()
        self.t0 = float(saved["time"]) if saved else 0.0
        self.next = self.start + LOG_EVERY
        self.left = TimeLeft(model, first=(self.t0, 0.0))

    def __call__(self, t: float) -> None:
        if self.then is not None:
            self.then(t)
        now = _time.perf_counter()
        if now < self.next:
            return
        self.next = now + LOG_EVERY
        end, wall = float(self.model.schedule.end), now - self.start
        done = int(np.searchsorted(self.model.deposition_time, t, side="right"))
        cp = self.checkpointer
        last = (
            "none yet"
            if cp is None or cp.last_time is None
            else f"at t = {cp.last_time:.1f} s in {cp.directory}"
        )
        print(
            f"gcode-dem: t = {t:.1f} of {end:.1f} s simulated, {done} of "
            f"{len(self.model.elements)} elements deposited, wall {wall:.0f} s, "
            f"{self.left.text(t, wall)} (at the rate so far), last checkpoint {last}",
            file=self.stream,
            flush=True,
        )


def _records(model: Model) -> ElementRecord:
    """The element record (with the contacts' one when bonds are followed)."""
    p, c = model.params, model.contacts
    bonds = (
        ContactRecord(
            c.first, c.second, model.network.interface_weight, p, n_elements=len(model.elements)
        )
        if p.track_bonds
        else None
    )
    return ElementRecord(
        len(model.elements), p.glass_transition_temperature, REHEAT_TOLERANCE, bonds
    )


def _step(model: Model, sink, progress):  # noqa: ANN001, ANN202
    """Run the stepper with the records; returns the result's attributes, per-element and
    per-contact variables."""
    from . import dataset as schema

    record = _records(model)
    start = _time.perf_counter()
    energy, steps = run(model.problem, Observers(sink, record, progress))
    wall = _time.perf_counter() - start
    attrs = schema.result_attrs(model, energy, steps, wall)
    return attrs, schema.element_vars(model, record), schema.contact_vars(model, record.contacts)
