"""Results as an :class:`xarray.Dataset`, saved and opened as NetCDF (netCDF4 engine).

Public contract (later versions add to it, never rename):

* dims ``time``, ``element``;
* ``temperature(time, element)`` K, NaN before the element is deposited;
  ``plate_temperature(time)`` K;
* coordinates ``time`` (s from the first deposition), ``element`` (index in deposition
  order, 0-based) and on ``element``: ``x``, ``y``, ``z`` (m, centres), ``layer``
  (1 = on the plate), ``deposition_time`` (s), ``road``, ``deposition_temperature`` (K);
* attributes: every parameter and ``<name>_units``, ``print_end_time``, ``source``,
  ``gcode_dem_version``, the energy balance and the paper's six instants;
* dim ``contact`` with ``contact_first``, ``contact_second`` (element indices),
  ``contact_kind``, ``contact_face`` (face of the first element), ``contact_formed_time`` and
  the bond results ``contact_peak_temperature``, ``contact_bond_time``,
  ``contact_time_to_last_below``, ``contact_healing``, ``contact_cover_temperature``;
  ``plate_contact`` on ``element``.
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ._version import __version__
from .atomic import atomic_path
from .contacts import FACES, KINDS
from .elements import bead_width
from .errors import GcodeDemError, OutputError
from .stepping.driver import method_name
from .stepping.events import INSTANT_NAMES
from .stepping.multirate import multirate_times

if TYPE_CHECKING:
    import xarray as xr


#: A frames array this large (bytes) has its pages touched on the second core while the
#: run fills it from the start (a fresh page costs ~9 us on first write here: 1.06 s of the
#: 24,500-element block's stepping in memory was that).
PREFAULT_BYTES = 64 * 2**20
#: Rows the prefault thread touches at a time.
PREFAULT_ROWS = 16


class MemorySink:
    """Collects frames in memory (see :class:`gcode_dem.stepping.FrameSink`).

    Given ``shape = (frames, elements)``, frames go into one array allocated once (no
    copy when the Dataset is assembled); else into a list. A large array's pages are
    touched by a thread from its end backwards while frames fill it from its start: the
    thread claims a few rows at a time beyond the last written one, and a frame that
    reaches a claimed row waits for it (only where the two meet).
    """

    def __init__(self, shape: tuple[int, int] | None = None) -> None:
        self.times: list[float] = []
        self.plate: list[float] = []
        self._array = None if shape is None else np.empty(shape)
        self._list: list[np.ndarray] = []
        self._turn = threading.Condition()
        self._claim: tuple[int, int] | None = None  # rows the thread is zeroing
        self._prefault: threading.Thread | None = None
        if self._array is not None and self._array.nbytes >= PREFAULT_BYTES:
            self._prefault = threading.Thread(target=self._touch, daemon=True)
            self._prefault.start()

    def _touch(self) -> None:
        """Zero the array's rows from the end back to the last one written (numpy lets go
        of the GIL while it fills)."""
        assert self._array is not None
        stop = len(self._array)
        while True:
            with self._turn:
                start = max(stop - PREFAULT_ROWS, len(self.times))
                self._claim = (start, stop) if start < stop else None
                self._turn.notify_all()
                if self._claim is None:
                    return
            self._array[start:stop] = 0.0
            stop = start

    def write(self, time: float, temperature: np.ndarray, plate_temperature: float) -> None:
        with self._turn:
            k = len(self.times)
            while self._claim is not None and self._claim[0] <= k < self._claim[1]:
                self._turn.wait()
            if self._array is not None and k < len(self._array):
                self._array[k] = temperature
            else:
                self._list.append(np.array(temperature, dtype=np.float64))
            self.times.append(time)
            self.plate.append(plate_temperature)

    @property
    def frames(self) -> np.ndarray:
        """The frames written, shape (frames, elements)."""
        if self._prefault is not None:
            self._prefault.join()
        if self._array is None:
            return np.array(self._list) if self._list else np.empty((0, 0))
        head = self._array[: min(len(self.times), len(self._array))]
        return np.concatenate([head, np.array(self._list)]) if self._list else head


TEMPERATURE_ATTRS = {"units": "K", "long_name": "element temperature (NaN before deposition)"}
PLATE_ATTRS = {"units": "K", "long_name": "build plate temperature"}
TIME_ATTRS = {"units": "s", "long_name": "time since the first deposition"}
ELEMENT_ATTRS = {"units": "1", "long_name": "element index in deposition order"}

Fields = dict[str, tuple[np.ndarray, str, str]]  # name -> (values (n,), units, long_name)

_OWN_LOCK = threading.Lock()


@contextlib.contextmanager
def hdf5_lock() -> Iterator[None]:
    """Held around every netCDF4 call of the sinks: netCDF-C and HDF5 are not thread-safe,
    even across files, and netCDF4 releases the GIL in them (a frames' writer thread and a
    checkpoint's skeleton file crashed the process without a lock).

    The frame writer's thread runs beside the caller's, who may be reading another result
    through xarray (dask's threads); once xarray is loaded, the lock its netCDF4 reads
    take is taken too (xarray's combination of its two: it orders them, so taking them one
    by one could deadlock with a read), so that the two never call the libraries at once.
    (xarray is not imported for it: a run to NetCDF from the CLI needs none.)
    """
    with _OWN_LOCK:
        locks = sys.modules.get("xarray.backends.locks")
        try:
            theirs = locks.combine_locks([locks.NETCDFC_LOCK, locks.HDF5_LOCK])
        except AttributeError:  # (xarray not loaded, or its locks laid out otherwise)
            theirs = contextlib.nullcontext()
        with theirs:
            yield


class NetCDFSink:
    """Writes frames to a NetCDF file as they come (see :class:`gcode_dem.stepping.FrameSink`).

    Frames are buffered a chunk row at a time (at most ~32 MB a buffer, two buffers,
    whatever the run's length), so memory does not grow with the number of frames; the
    time dimension is unlimited, temperatures are chunked along time and element (8192
    elements) and zlib-compressed. A full chunk row is compressed and written by a thread
    of its own while the stepping fills the other buffer (netCDF4 releases the GIL in the C
    library, so the second core does it; one write at a time, and every netCDF4 call of the
    sinks under :func:`hdf5_lock`). The file lives under a temporary name until
    :meth:`finish` renames it; :meth:`abort` removes it.
    """

    CHUNK_BYTES = 32 << 20
    ELEMENT_CHUNK = 8192

    def __init__(
        self,
        path: str | Path,
        element_coords: Fields,
        *,
        float32: bool = False,
        complevel: int = 4,
    ) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise OutputError(f"{self.path}: is a directory")
        self._atomic = atomic_path(self.path)
        self._tmp = self._atomic.__enter__()
        n = len(next(iter(element_coords.values()))[0])
        dtype = np.float32 if float32 else np.float64
        self._dtype = dtype
        self.rows = self._rows = max(
            1, min(256, self.CHUNK_BYTES // max(1, n * np.dtype(dtype).itemsize))
        )  # frames per chunk
        with hdf5_lock():
            self._create(n, element_coords, complevel)
        self._buffer = np.empty((self._rows, n), dtype)
        self._spare: np.ndarray | None = None  # the other buffer, once a write is in flight
        self._times: list[float] = []
        self._plates: list[float] = []
        self._written = 0
        self._writer: Any = None  # a one-thread executor, started on the first full row
        self._pending: Any = None  # the write in flight (a Future)

    def _create(self, n: int, element_coords: Fields, complevel: int) -> None:
        import netCDF4

        dtype = self._dtype
        try:
            nc = netCDF4.Dataset(self._tmp, "w", format="NETCDF4")
        except OSError as exc:
            self._atomic.__exit__(type(exc), exc, None)
            raise OutputError(f"{self.path}: cannot write ({exc})") from None
        self._nc = nc
        nc.createDimension("time", None)
        nc.createDimension("element", n)
        t = nc.createVariable("time", "f8", ("time",), chunksizes=(1024,))
        t.setncatts(TIME_ATTRS)
        e = nc.createVariable("element", "i8", ("element",))
        e.setncatts(ELEMENT_ATTRS)
        e[:] = np.arange(n)
        names = list(element_coords)
        for name, (values, units, long_name) in element_coords.items():
            values = np.asarray(values)
            if values.dtype == object:
                var = nc.createVariable(name, str, ("element",))
                var[:] = values.astype(object)
            else:
                var = nc.createVariable(name, values.dtype, ("element",))
                var[:] = values
            var.setncatts({"units": units, "long_name": long_name})
        self._coordinates = " ".join(names)
        kw = {
            "zlib": complevel > 0,
            "complevel": max(complevel, 1),
            "shuffle": True,
            "fill_value": dtype(np.nan),
        }
        # chunks along both: a frame and an element's history each read a fraction
        chunks = (self._rows, min(n, self.ELEMENT_CHUNK))
        self._temp = nc.createVariable(
            "temperature", dtype, ("time", "element"), chunksizes=chunks, **kw
        )
        self._temp.setncatts({**TEMPERATURE_ATTRS, "coordinates": self._coordinates})
        self._plate = nc.createVariable("plate_temperature", "f8", ("time",), chunksizes=(1024,))
        self._plate.setncatts(PLATE_ATTRS)

    def write(self, time: float, temperature: np.ndarray, plate_temperature: float) -> None:
        self._buffer[len(self._times)] = temperature
        self._times.append(time)
        self._plates.append(plate_temperature)
        if len(self._times) == self._rows:
            self._flush(background=True)

    def _flush(self, background: bool = False) -> None:
        """Write the buffered frames: in the writer thread (the buffers swapped) or here."""
        self._wait()
        k = len(self._times)
        if not k:
            return
        job = (self._buffer, k, self._written, np.asarray(self._times), np.asarray(self._plates))
        self._written += k
        self._times.clear()
        self._plates.clear()
        if not background:
            self._write_rows(*job)
            return
        if self._writer is None:
            from concurrent.futures import ThreadPoolExecutor

            self._writer = ThreadPoolExecutor(1, thread_name_prefix="gcode-dem-frames")
        self._pending = self._writer.submit(self._write_rows, *job)
        if self._spare is None:
            self._spare = np.empty_like(self._buffer)
        self._buffer, self._spare = self._spare, self._buffer

    def _write_rows(
        self, buffer: np.ndarray, k: int, lo: int, times: np.ndarray, plates: np.ndarray
    ) -> None:
        try:
            with hdf5_lock():
                self._temp[lo : lo + k, :] = buffer[:k]
                self._nc.variables["time"][lo : lo + k] = times
                self._plate[lo : lo + k] = plates
                self._nc.sync()
        except RuntimeError as exc:  # netCDF4's HDF errors: a full disk, a removed file
            raise OutputError(f"{self.path}: cannot write ({exc})") from None

    def _wait(self) -> None:
        """Let the write in flight end; its error, if any, is raised here."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def _stop_writer(self) -> None:
        """End the writer thread after the write in flight (its error left unraised)."""
        if self._writer is not None:
            self._writer.shutdown(wait=True)
            self._writer = self._pending = None

    def finish(
        self, element_vars: Fields, attrs: dict[str, Any], contact_vars: Fields | None = None
    ) -> Path:
        """Write per-element and per-contact results and attributes, close, rename into
        place."""
        try:
            self._flush()
            self._stop_writer()
            with hdf5_lock():
                self._write_results(element_vars, contact_vars)
                self._nc.setncatts(attrs)
                self._nc.close()
        except BaseException as exc:
            self.abort(exc)
            raise
        self._atomic.__exit__(None, None, None)
        return self.path

    def _write_results(self, element_vars: Fields, contact_vars: Fields | None) -> None:
        for name, (values, units, long_name) in element_vars.items():
            values = np.asarray(values)
            if values.dtype.kind == "f":
                var = self._nc.createVariable(name, "f8", ("element",), fill_value=np.nan)
            else:
                var = self._nc.createVariable(name, values.dtype, ("element",))
            var[:] = values
            var.setncatts(
                {"units": units, "long_name": long_name, "coordinates": self._coordinates}
            )
        if contact_vars:
            m = len(next(iter(contact_vars.values()))[0])
            self._nc.createDimension("contact", m)
            kw = {"zlib": True, "complevel": 4, "shuffle": True} if m else {}
            for name, (values, units, long_name) in contact_vars.items():
                values = np.asarray(values)
                if values.dtype == object or values.dtype.kind == "U":
                    var = self._nc.createVariable(name, str, ("contact",))
                    var[:] = values.astype(object)
                elif values.dtype.kind == "f":
                    var = self._nc.createVariable(name, "f8", ("contact",), fill_value=np.nan, **kw)
                    var[:] = values
                else:
                    var = self._nc.createVariable(name, values.dtype, ("contact",), **kw)
                    var[:] = values
                var.setncatts({"units": units, "long_name": long_name})

    def abort(self, exc: BaseException | None = None) -> None:
        """Close and remove the temporary file."""
        with contextlib.suppress(BaseException):
            self._stop_writer()  # (no other thread may touch the file when it closes)
        with hdf5_lock(), contextlib.suppress(Exception):
            self._nc.close()
        err = exc or RuntimeError("aborted")
        with contextlib.suppress(BaseException):
            self._atomic.__exit__(type(err), err, None)


def build_dataset(
    sink: MemorySink,
    element_coords: Fields,
    attrs: dict[str, Any],
    element_vars: Fields | None = None,
    contact_vars: Fields | None = None,
) -> xr.Dataset:
    """Assemble the result in memory.

    Parameters
    ----------
    sink : MemorySink
        The saved frames.
    element_coords : dict
        ``name -> (values of shape (n,), units, long_name)`` for coordinates on ``element``.
    attrs : dict
        Global attributes.
    element_vars : dict, optional
        Per-element data variables, same form.
    contact_vars : dict, optional
        Per-contact data variables on a ``contact`` dimension, same form.
    """
    import xarray as xr

    n = len(next(iter(element_coords.values()))[0])
    temperature = sink.frames if sink.times else np.empty((0, n))
    coords: dict[str, Any] = {
        "time": (
            "time",
            np.asarray(sink.times),
            {"units": "s", "long_name": "time since the first deposition"},
        ),
        "element": (
            "element",
            np.arange(n),
            {"units": "1", "long_name": "element index in deposition order"},
        ),
    }
    for name, (values, units, long_name) in element_coords.items():
        coords[name] = ("element", values, {"units": units, "long_name": long_name})
    data = {
        "temperature": (("time", "element"), temperature, dict(TEMPERATURE_ATTRS)),
        "plate_temperature": ("time", np.asarray(sink.plate, dtype=np.float64), dict(PLATE_ATTRS)),
    }
    for name, (values, units, long_name) in (element_vars or {}).items():
        data[name] = ("element", values, {"units": units, "long_name": long_name})
    for name, (values, units, long_name) in (contact_vars or {}).items():
        data[name] = ("contact", values, {"units": units, "long_name": long_name})
    return xr.Dataset(data, coords=coords, attrs=attrs)


def save(ds: xr.Dataset, path: str | Path) -> Path:
    """Write ``ds`` to NetCDF at ``path`` atomically (temporary file, then rename)."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: is a directory")
    with atomic_path(path) as tmp:
        try:
            ds.to_netcdf(tmp, engine="netcdf4")
        except PermissionError as exc:
            raise OutputError(f"{path}: cannot write ({exc.strerror})") from None
    return path


def open_result(path: str | Path) -> xr.Dataset:
    """Open a saved result lazily: nothing is read until used; with dask installed, as
    dask arrays in the file's chunks (so results larger than memory can be reduced).

    If ``path`` does not exist but a run writing it left a checkpoint
    (``path.partial``, :mod:`gcode_dem.checkpoint`), the frames and records up to that
    checkpoint, marked ``complete = 0`` with ``simulated_time`` the time reached.
    """
    import importlib.util

    import xarray as xr

    from .checkpoint import CHECKPOINT, partial_dir

    path = Path(path)
    if not path.is_file():
        if (partial_dir(path) / CHECKPOINT).is_file():
            return open_partial(path)
        raise GcodeDemError(f"{path}: no such result file")
    chunks = {} if importlib.util.find_spec("dask") is not None else None
    try:
        return xr.open_dataset(path, engine="netcdf4", chunks=chunks)
    except (OSError, ValueError) as exc:
        raise GcodeDemError(f"{path}: not a gcode-dem NetCDF result ({exc})") from None


def open_partial(path: str | Path) -> xr.Dataset:
    """The partial result of a run writing ``path`` that has not ended (see
    :func:`open_result`); frames memory-mapped."""
    import xarray as xr

    from .checkpoint import FRAMES, SKELETON, load_checkpoint, partial_dir, read_frames

    directory = partial_dir(path)
    saved = load_checkpoint(directory)
    if saved is None:
        raise GcodeDemError(f"{path}: no such result file, and no checkpoint in {directory}")
    try:
        with xr.open_dataset(directory / SKELETON, engine="netcdf4") as skeleton:
            ds = skeleton.load()
    except (OSError, ValueError) as exc:
        raise GcodeDemError(f"{directory / SKELETON}: unreadable ({exc})") from None
    n, count = ds.sizes["element"], int(saved["frames"])
    dtype = np.float32 if int(ds.attrs.get("output_float32", 0)) else np.float64
    frames = read_frames(directory / FRAMES, n, dtype, count)
    ds = ds.drop_vars(["temperature", "plate_temperature", "time"])
    ds = ds.assign_coords(time=("time", np.asarray(saved["times"])[:count], TIME_ATTRS))
    ds["temperature"] = (("time", "element"), frames, dict(TEMPERATURE_ATTRS))
    ds["plate_temperature"] = ("time", np.asarray(saved["plates"])[:count], dict(PLATE_ATTRS))
    record = saved["record"]
    fields = record_vars(record)
    if "contact" in ds.dims:
        fields.update(bond_vars(record.contacts, ds.sizes["contact"]))
    for name, (values, units, long_name) in fields.items():
        ds[name] = (ds[name].dims, np.asarray(values), {"units": units, "long_name": long_name})
    ds.attrs.update({"complete": 0, "simulated_time": float(saved["time"])})
    ds.attrs["simulated_time_units"] = "s"
    return ds


def write_skeleton(path: Path, model: Any, record: Any) -> None:
    """The result without frames, energies or bond results (a partial result's frame:
    :func:`open_partial`). (The contact record is not asked for its results: that would
    reorder the rows it follows during a run.)"""
    from .stepping import EnergyBalance

    nan = float("nan")
    attrs = result_attrs(model, EnergyBalance(nan, nan, nan, nan), 0, nan)
    sink = NetCDFSink(path, element_coords(model), float32=model.params.output_float32)
    sink.finish(element_vars(model, record), attrs, contact_vars(model, None))


# --------------------------------------------------------------------------- schema
def _feature_labels(model: Any) -> np.ndarray:
    names = np.array([*model.toolpath.feature_names, ""], dtype=object)
    return names[model.elements.feature.astype(np.int64)]  # -1 -> ""


def element_coords(model: Any) -> Fields:
    """Coordinates on ``element`` of a :class:`gcode_dem.simulation.Model`'s result."""
    el = model.elements
    return {
        "x": (el.position[:, 0], "m", "element centre x"),
        "y": (el.position[:, 1], "m", "element centre y"),
        "z": (el.position[:, 2], "m", "element centre z"),
        "layer": (el.layer.astype(np.int32), "1", "layer (1 = on the plate)"),
        "deposition_time": (
            model.deposition_time,
            "s",
            "deposition time since the first deposition",
        ),
        "road": (el.road.astype(np.int64), "1", "index of the continuous extrusion (road)"),
        "deposition_temperature": (model.deposition_temperature, "K", "temperature at deposition"),
        "feature": (_feature_labels(model), "1", "slicer feature tag (;TYPE:/;FEATURE:)"),
    }


def element_vars(model: Any, record: Any) -> Fields:
    """Per-element results (an :class:`~gcode_dem.records.ElementRecord`'s), plate contact
    and the bead each element stands for (what :mod:`gcode_dem.export` draws)."""
    return {
        **record_vars(record),
        "plate_contact": (
            model.contacts.plate.astype(np.int8),
            "1",
            "1 where the element's down face lies on the build plate",
        ),
        **bead_vars(model.elements),
    }


def bead_vars(elements: Any) -> Fields:
    """The box of road each element stands for: its share of the road's length, the
    bead's width and height, and the road's direction there."""
    t = elements.tangent
    return {
        "bead_length": (elements.spacing, "m", "length of road the element stands for"),
        "bead_width": (bead_width(elements), "m", "bead width (extruded cross-section / height)"),
        "bead_height": (elements.height, "m", "bead height (layer height)"),
        "direction_x": (t[:, 0], "1", "road direction at the element, x"),
        "direction_y": (t[:, 1], "1", "road direction at the element, y"),
        "direction_z": (t[:, 2], "1", "road direction at the element, z"),
    }


def record_vars(record: Any) -> Fields:
    """What an :class:`~gcode_dem.records.ElementRecord` followed, per element."""
    return {
        "time_above_tg": (
            record.time_above_tg,
            "s",
            "time at or above the glass transition temperature (full step resolution)",
        ),
        "last_below_tg_time": (
            record.last_below_tg,
            "s",
            "time of the last crossing below the glass transition (NaN: still above)",
        ),
        "reheat_peak_temperature": (
            record.reheat_peak,
            "K",
            "peak temperature when reheated by later deposits (NaN: never reheated)",
        ),
    }


def contact_vars(model: Any, bonds: Any) -> Fields:
    """Per-contact description and bond results (a
    :class:`~gcode_dem.records.ContactRecord`, or None when bonds were not followed)."""
    c = model.contacts
    kinds = np.array(KINDS, dtype=object)[c.kind.astype(np.int64)]
    faces = np.array(FACES, dtype=object)
    return {
        "contact_first": (c.first.astype(np.int64), "1", "earlier element of the contact"),
        "contact_second": (c.second.astype(np.int64), "1", "later element of the contact"),
        "contact_kind": (kinds, "1", "intrafilament, intralayer or interlayer"),
        "contact_face": (faces[c.face_first], "1", "face of the earlier element"),
        "contact_face_second": (faces[c.face_second], "1", "face of the later element"),
        "contact_formed_time": (
            model.deposition_time[c.second],
            "s",
            "time the contact formed (deposition of the later element)",
        ),
        **bond_vars(bonds, len(c)),
    }


def bond_vars(bonds: Any, m: int) -> Fields:
    """A :class:`~gcode_dem.records.ContactRecord`'s results per contact (NaN without)."""
    if bonds is None:  # track_bonds off: not followed
        nan = np.full(m, np.nan)
        r = {"peak": nan, "time_above": nan, "time_to_last_below": nan, "healing": nan}
        r["cover_temperature"] = nan
    else:
        r = bonds.results()
    threshold = "the bonding threshold (attribute bond_threshold)"
    return {
        "contact_peak_temperature": (r["peak"], "K", "peak interface temperature"),
        "contact_bond_time": (r["time_above"], "s", f"time of the interface above {threshold}"),
        "contact_time_to_last_below": (
            r["time_to_last_below"],
            "s",
            f"from formation to the last fall below {threshold} (NaN: still above)",
        ),
        "contact_healing": (
            r["healing"],
            "1",
            "degree of healing min(1, (integral dt / t_rep)^(1/4)) (reptation model)",
        ),
        "contact_cover_temperature": (
            r["cover_temperature"],
            "K",
            "temperature of the earlier element when the later one was laid",
        ),
    }


def result_attrs(model: Any, energy: Any, steps: int, wall: float) -> dict:
    """Global attributes: parameters with units, provenance, the energy balance, the six
    instants, the toolpath's metadata."""
    attrs = dict(model.params.as_attrs())
    attrs.update(
        {
            "title": "gcode-dem thermal history",
            "source": model.toolpath.source,
            "gcode_dem_version": __version__,
            "Conventions": "CF-1.8",
            "print_end_time": model.schedule.print_end,
            "print_end_time_units": "s",
            "end_time": model.schedule.end,
            "time_step_used": model.time_step,
            "time_step_used_units": "s",
            "stability_limit": model.problem.stability_limit,
            "stability_limit_units": "s",
            "n_steps": steps,
            "stepping_wall_time": wall,
            "stepping_wall_time_units": "s",
            "instant_times": model.schedule.instants,
            "instant_names": "; ".join(INSTANT_NAMES),
            "n_contacts": len(model.contacts),
            "n_plate_contacts": int(model.contacts.plate.sum()),
            "energy_deposited": energy.deposited,
            "energy_stored": energy.stored,
            "energy_lost_to_air": energy.lost_to_air,
            "energy_from_plate": energy.from_plate,
            "energy_units": "J",
            "energy_balance_relative_error": energy.relative_error,
            "bond_threshold": model.params.bond_threshold(),
            "bond_threshold_units": "K",
            "warnings": "; ".join(model.toolpath.warnings),
            "complete": 1,  # 0: a partial result of a run that has not ended (open_result)
        }
    )
    attrs["method"] = method_name(model.problem)  # (what ran: radiation needs heun+trbdf2)
    if attrs["method"] == "multirate":
        macro, window, rings = multirate_times(model.params, model.problem.stability_limit)
        attrs.update(
            {
                "multirate_step_used": macro,
                "multirate_step_used_units": "s",
                "hot_window_used": window,
                "hot_window_used_units": "s",
                "ring_window_used": rings,
                "ring_window_used_units": "s",
            }
        )
    for key, value in model.toolpath.metadata.items():
        attrs[f"toolpath_{key}"] = value
    return attrs
