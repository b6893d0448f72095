"""Parameter sweeps: the same toolpath simulated over a grid (or a table) of parameter
values on dask.distributed, summarised into one Dataset, the process window.

>>> window = gd.sweep("part.gcode", vary={"speed_factor": [0.5, 1, 2]})  # doctest: +SKIP

The toolpath is read once and scattered to the workers; each run is one task that never
raises for a bad combination (its one-line error is recorded and the sweep goes on); a
worker that dies has its run rescheduled by Dask. With ``keep_runs`` every run's result is
kept as NetCDF, named by its parameter values, and a sweep started again skips the runs
whose results are there. dask is imported only here, and only when a sweep runs.
"""

from __future__ import annotations

import csv
import itertools
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ._version import __version__
from .config import coerce
from .contacts import KINDS
from .errors import GcodeDemError, ParameterError
from .parameters import Parameters

if TYPE_CHECKING:
    import xarray as xr

    from .toolpath import Toolpath

STATISTICS = ("mean", "median", "p5", "min")
_FIELDS = {f.name: f for f in fields(Parameters)}


# --------------------------------------------------------------------------- the plan
@dataclass(frozen=True)
class Axis:
    """One varied parameter and its values."""

    name: str
    values: tuple

    def __post_init__(self) -> None:
        if self.name not in _FIELDS:
            raise ParameterError(self.name, "unknown parameter: cannot be varied")
        if not self.values:
            raise ParameterError(self.name, "no values to vary over")
        kind = _FIELDS[self.name].metadata["check"].kind
        values = tuple(coerce(self.name, v, kind) for v in self.values)
        if len(set(values)) != len(values):
            raise ParameterError(self.name, f"a value is given twice in {list(values)}")
        object.__setattr__(self, "values", values)


def parse_vary(text: str) -> Axis:
    """``NAME=A:B:STEP`` (A to B inclusive) or ``NAME=V1,V2,...``, as ``--vary`` takes it."""
    name, sep, spec = text.partition("=")
    name, spec = name.strip(), spec.strip()
    if not sep or not name or not spec:
        raise ParameterError(text, "expected NAME=A:B:STEP or NAME=V1,V2,...")
    if name not in _FIELDS:
        raise ParameterError(name, "unknown parameter: cannot be varied")
    if ":" in spec:
        return Axis(name, _range(name, spec))
    return Axis(name, tuple(v.strip() for v in spec.split(",")))


def _range(name: str, spec: str) -> tuple[float, ...]:
    parts = spec.split(":")
    try:
        start, stop, step = (float(p) for p in parts)
    except ValueError:
        raise ParameterError(name, f"range {spec!r} is not A:B:STEP of three numbers") from None
    if not all(math.isfinite(v) for v in (start, stop, step)) or step == 0:
        raise ParameterError(name, f"range {spec!r}: STEP must be a non-zero number")
    count = math.floor((stop - start) / step + 1e-9) + 1
    if count < 1:
        raise ParameterError(name, f"range {spec!r} is empty")
    if count > 10_000:
        raise ParameterError(name, f"range {spec!r} has {count} values (at most 10,000)")
    return tuple(float(np.round(start + k * step, 12)) for k in range(count))


@dataclass(frozen=True)
class Plan:
    """What a sweep runs: a grid over ``axes`` or the rows of a table."""

    axes: tuple[Axis, ...] = ()
    table: tuple[dict, ...] = ()  # combinations, each name -> value

    def __post_init__(self) -> None:
        if bool(self.axes) == bool(self.table):
            raise GcodeDemError("a sweep needs either varied parameters or a table, not both")
        names = [a.name for a in self.axes]
        if len(set(names)) != len(names):
            raise GcodeDemError(f"a parameter is varied twice: {', '.join(names)}")

    @property
    def names(self) -> list[str]:
        return [a.name for a in self.axes] if self.axes else list(self.table[0])

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(a.values) for a in self.axes) if self.axes else (len(self.table),)

    def combinations(self) -> list[dict]:
        if self.table:
            return [dict(row) for row in self.table]
        return [
            dict(zip(self.names, values, strict=True))
            for values in itertools.product(*(a.values for a in self.axes))
        ]


def read_table(path: str | Path) -> Plan:
    """A CSV file of combinations: a header of parameter names, a row per run."""
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise GcodeDemError(f"{path}: cannot read ({exc.strerror or exc})") from None
    rows = [r for r in rows if any(c.strip() for c in r)]
    if len(rows) < 2:
        raise GcodeDemError(f"{path}: needs a header of parameter names and at least one row")
    header = [h.strip() for h in rows[0]]
    for name in header:
        if name not in _FIELDS:
            raise GcodeDemError(f"{path}, line 1: unknown parameter {name!r}")
    table = []
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise GcodeDemError(f"{path}, line {line}: {len(row)} values for {len(header)} columns")
        combo = {}
        for name, value in zip(header, row, strict=True):
            try:
                combo[name] = coerce(name, value.strip(), _FIELDS[name].metadata["check"].kind)
            except ParameterError as exc:
                raise GcodeDemError(f"{path}, line {line}: {exc}") from None
        table.append(combo)
    return Plan(table=tuple(table))


def run_name(combo: dict) -> str:
    """A run's file name from its values: ``deposition_temperature=483_speed_factor=1.5``."""

    def fmt(v: Any) -> str:
        return f"{v:g}" if isinstance(v, float) else str(v).lower()

    return "_".join(f"{k}={fmt(v)}" for k, v in combo.items())


# --------------------------------------------------------------------------- one run
def run_one(
    toolpath: Toolpath, base: Parameters, combo: dict, healed: float, keep: str | None
) -> dict:
    """Simulate one combination and summarise it (on a worker). Never raises for what the
    user can cause: a bad combination comes back with its error. Without ``keep`` no
    frame is saved (the summary needs none)."""
    from .simulation import build_model, run_to_file, run_without_frames

    start = time.perf_counter()
    try:
        params = base.with_overrides(combo)
        if keep:
            path = Path(keep) / f"{run_name(combo)}.nc"
            if not path.is_file():
                model = build_model(toolpath, params)
                resume = (path.parent / f"{path.name}.partial" / "checkpoint.pkl").is_file()
                run_to_file(model, path, None, resume=resume)  # (after a killed worker: resumed)
            summary = summarize_file(path, healed)
        else:
            attrs, element_vars, contact_vars = run_without_frames(build_model(toolpath, params))
            fields = {k: v[0] for k, v in (element_vars | contact_vars).items()}
            summary = summarize(attrs, fields, healed)
        return {**summary, "wall_time": time.perf_counter() - start}
    except GcodeDemError as exc:
        return {"error": str(exc), "wall_time": time.perf_counter() - start}
    except Exception as exc:  # a bug: recorded as well, the sweep goes on
        return {"error": f"{type(exc).__name__}: {exc}", "wall_time": time.perf_counter() - start}


_READ = ("contact_kind", "contact_healing", "contact_bond_time", "reheat_peak_temperature")


def summarize_file(path: Path, healed: float) -> dict:
    """:func:`summarize` of a saved result (read with netCDF4: no frame is read)."""
    import netCDF4

    from .dataset import hdf5_lock

    # (a worker of several threads, a cluster of the user's, may write other frames meanwhile)
    with hdf5_lock(), netCDF4.Dataset(path) as nc:
        attrs = {k: nc.getncattr(k) for k in nc.ncattrs()}
        fields = {name: np.ma.filled(nc[name][:], np.nan) for name in _READ}
    return summarize(attrs, fields, healed)


def summarize(attrs: dict, fields: dict, healed: float) -> dict:
    """What a sweep compares of one run: per contact kind the statistics of healing and
    bond time, the healed fraction of interlayer contacts, the highest reheat peak, print
    time, wall time of the stepping, energy balance error."""
    kind = np.asarray(fields["contact_kind"]).astype(str)
    healing = np.asarray(fields["contact_healing"], dtype=float)
    bond = np.asarray(fields["contact_bond_time"], dtype=float)
    reheat = np.asarray(fields["reheat_peak_temperature"], dtype=float)
    out: dict[str, Any] = {"error": ""}
    for quantity, values in (("healing", healing), ("bond_time", bond)):
        for stat in STATISTICS:
            out[f"{quantity}_{stat}"] = [_stat(values[kind == k], stat) for k in KINDS]
    inter = healing[kind == "interlayer"]
    out["healed_fraction"] = float(np.mean(inter >= healed)) if len(inter) else math.nan
    finite = reheat[np.isfinite(reheat)]
    out["max_reheat_peak_temperature"] = float(finite.max()) if len(finite) else math.nan
    out["print_time"] = float(attrs["print_end_time"])
    out["stepping_wall_time"] = float(attrs["stepping_wall_time"])
    out["energy_balance_error"] = float(attrs["energy_balance_relative_error"])
    out["elements"] = len(reheat)
    return out


def _stat(values: np.ndarray, stat: str) -> float:
    values = values[np.isfinite(values)]
    if not len(values):
        return math.nan
    if stat == "mean":
        return float(values.mean())
    if stat == "median":
        return float(np.median(values))
    if stat == "p5":
        return float(np.percentile(values, 5))
    return float(values.min())


# --------------------------------------------------------------------------- the sweep
SUMMARY_UNITS = {
    "healing": ("1", "degree of healing"),
    "bond_time": ("s", "time above the bonding threshold"),
}
SCALARS = {
    "healed_fraction": ("1", "fraction of interlayer contacts healed to at least `healed`"),
    "max_reheat_peak_temperature": ("K", "highest reheat peak of any element"),
    "print_time": ("s", "print time (first to last deposition)"),
    "stepping_wall_time": ("s", "wall time of the run's stepping"),
    "wall_time": ("s", "wall time of the run on its worker (build, step, write)"),
    "energy_balance_error": ("1", "relative energy balance error"),
    "elements": ("1", "elements"),
}


def sweep(
    source: Toolpath | str | Path,
    vary: dict[str, Sequence] | Plan | None = None,
    params: Parameters | None = None,
    *,
    client: Any = None,
    healed: float = 0.9,
    keep_runs: str | Path | None = None,
    workers: int | None = None,
    progress: Callable[[int, int], None] | bool = True,
) -> xr.Dataset:
    """Simulate ``source`` for every combination of ``vary`` and summarise each run.

    Parameters
    ----------
    source : Toolpath or path
        A toolpath, or a G-code file (read once, here).
    vary : dict or Plan
        ``{name: values}`` (a grid over all of them), or a :class:`Plan` (a grid or a
        table from :func:`read_table`). Any :class:`Parameters` field, ``speed_factor``
        included.
    params : Parameters, optional
        What the runs share (Table 1 by default).
    client : dask.distributed.Client, optional
        Where to run; by default a LocalCluster of ``workers`` processes (one per core),
        started for this sweep and closed after it.
    healed : float
        Threshold of ``healed_fraction``.
    keep_runs : path, optional
        Keep every run's result here as ``NAME=VALUE_....nc``; runs already there are
        not repeated.
    progress : bool or callable
        A progress bar of finished runs, or ``progress(done, total)``.

    Returns
    -------
    xarray.Dataset
        One dimension per varied parameter (``run`` for a table) and ``kind``; the
        summaries of :data:`SCALARS` and per contact kind ``healing_*``/``bond_time_*``
        (mean, median, p5, min); ``error`` ("" where the run succeeded).
    """
    from .gcode import read_gcode

    plan = (
        vary
        if isinstance(vary, Plan)
        else Plan(axes=tuple(Axis(k, tuple(v)) for k, v in (vary or {}).items()))
    )
    if not 0.0 <= healed <= 1.0:
        raise GcodeDemError(f"healed must be between 0 and 1, got {healed!r}")
    base = params or Parameters()
    toolpath = read_gcode(source, base) if isinstance(source, str | Path) else source
    keep = _keep_dir(keep_runs)
    combos = plan.combinations()
    results: list[dict | None] = [None] * len(combos)
    todo = []
    for i, combo in enumerate(combos):
        done = keep and (Path(keep) / f"{run_name(combo)}.nc").is_file()
        if done:
            results[i] = {
                **summarize_file(Path(keep) / f"{run_name(combo)}.nc", healed),
                "wall_time": math.nan,  # (not run by this sweep)
            }
        else:
            todo.append(i)
    report = _progress(progress, len(combos), len(combos) - len(todo))
    if todo:
        with _client(client, workers) as c:
            _submit_all(c, toolpath, base, combos, todo, healed, keep, results, report)
    report(None)
    return _assemble(plan, results, toolpath, base, healed, keep)


def _keep_dir(keep_runs: str | Path | None) -> str | None:
    if keep_runs is None:
        return None
    path = Path(keep_runs)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise GcodeDemError(f"{path}: cannot create ({exc.strerror or exc})") from None
    return str(path.resolve())


class _client:
    """The user's client, or a LocalCluster of one single-threaded worker process per
    core for this sweep."""

    def __init__(self, client: Any, workers: int | None) -> None:
        self.given, self.workers = client, workers
        self.cluster = self.client = None

    def __enter__(self) -> Any:
        if self.given is not None:
            return self.given
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise GcodeDemError(
                "sweeps need dask.distributed: pip install 'gcode-dem[sweep]'"
            ) from None
        import dask

        n = self.workers or os.cpu_count() or 1
        # forked workers start with gcode_dem, numpy and scipy imported (a second less to
        # start a sweep here); spawned where fork is not the platform's way
        method = "fork" if sys.platform.startswith("linux") else "spawn"
        from . import simulation  # noqa: F401 - (imported before the fork)

        with dask.config.set({"distributed.worker.multiprocessing-method": method}):
            self.cluster = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0"
            )
        self.client = Client(self.cluster)
        return self.client

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            self.client.close()
            self.cluster.close()


def _submit_all(c, toolpath, base, combos, todo, healed, keep, results, report) -> None:  # noqa: ANN001
    from dask.distributed import as_completed

    # read once, sent once per worker; under a key of its own, since a content-hashed key
    # that a previous sweep on this client is still releasing can be lost mid-replication
    shared = c.scatter(toolpath, broadcast=True, hash=False)
    futures = {
        c.submit(
            run_one,
            shared,
            base,
            combos[i],
            healed,
            keep,
            pure=False,
            key=f"run-{i}-{os.getpid()}-{time.time_ns()}",
        ): i
        for i in todo
    }
    for future in as_completed(futures):
        i = futures[future]
        try:
            results[i] = future.result()
        except Exception as exc:  # (KilledWorker: it killed every worker it was sent to)
            results[i] = {"error": f"{type(exc).__name__}: {exc}", "wall_time": math.nan}
        report(1)


def _progress(progress: Any, total: int, done: int) -> Callable[[int | None], None]:
    """``report(k)``: k more runs finished; ``report(None)``: the end."""
    if callable(progress):
        state = {"done": done}

        def call(k: int | None) -> None:
            if k:
                state["done"] += k
                progress(state["done"], total)

        return call
    if not progress:
        return lambda k: None
    from tqdm import tqdm

    bar = tqdm(total=total, initial=done, unit="run", desc="sweep")

    def update(k: int | None) -> None:
        if k is None:
            bar.close()
        else:
            bar.update(k)

    return update


def _assemble(
    plan: Plan, results: list, toolpath: Toolpath, base: Parameters, healed: float, keep: str | None
) -> xr.Dataset:
    import xarray as xr

    shape = plan.shape
    dims = tuple(plan.names) if plan.axes else ("run",)
    data: dict[str, Any] = {}
    for quantity, (units, label) in SUMMARY_UNITS.items():
        for stat in STATISTICS:
            name = f"{quantity}_{stat}"
            values = np.array([r.get(name, [math.nan] * len(KINDS)) for r in results], dtype=float)
            data[name] = (
                (*dims, "kind"),
                values.reshape(*shape, len(KINDS)),
                {"units": units, "long_name": f"{label}: {stat} per contact kind"},
            )
    for name, (units, label) in SCALARS.items():
        values = np.array([r.get(name, math.nan) for r in results], dtype=float)
        data[name] = (dims, values.reshape(shape), {"units": units, "long_name": label})
    errors = np.array([r.get("error", "") for r in results], dtype=object).reshape(shape)
    data["error"] = (dims, errors, {"long_name": "the run's error ('' where it succeeded)"})
    coords: dict[str, Any] = {"kind": ("kind", list(KINDS))}
    if plan.axes:
        for a in plan.axes:
            coords[a.name] = (
                a.name,
                np.array(a.values),
                {"units": _FIELDS[a.name].metadata["unit"]},
            )
    else:
        coords["run"] = ("run", np.arange(len(plan.table)))
        for name in plan.names:
            coords[name] = (
                "run",
                np.array([row[name] for row in plan.table]),
                {"units": _FIELDS[name].metadata["unit"]},
            )
    attrs = dict(base.as_attrs())  # what the runs share; the varied ones are coordinates
    for name in plan.names:
        attrs.pop(name, None)
        attrs.pop(f"{name}_units", None)
    attrs |= {
        "title": "gcode-dem parameter sweep",
        "gcode_dem_result": "sweep",
        "source": toolpath.source,
        "varied": " ".join(plan.names),
        "healed": healed,
        "runs": len(results),
        "failed_runs": int(sum(1 for r in results if r.get("error"))),
        "kept_runs": keep or "",
        "gcode_dem_version": __version__,
    }
    return xr.Dataset(data, coords=coords, attrs=attrs)


def iter_failed(ds: xr.Dataset) -> Iterable[tuple[dict, str]]:
    """(combination, error) of every failed run."""
    flat = ds["error"].stack(_run=ds["error"].dims) if ds["error"].ndim > 1 else ds["error"]
    for item in flat:
        if str(item.values):
            combo = {k: item[k].values.item() for k in ds.attrs["varied"].split()}
            yield combo, str(item.values)
