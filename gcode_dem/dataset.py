"""Results as an :class:`xarray.Dataset`, saved and opened as NetCDF (netCDF4 engine).

Public contract (later versions add to it, never rename):

* dims ``time``, ``element``;
* ``temperature(time, element)`` K, NaN before the element is deposited;
  ``plate_temperature(time)`` K;
* coordinates ``time`` (s from the first deposition), ``element`` (index in deposition
  order, 0-based) and on ``element``: ``x``, ``y``, ``z`` (m, centres), ``layer``
  (1 = on the plate), ``deposition_time`` (s), ``road``, ``deposition_temperature`` (K);
* attributes: every parameter and ``<name>_units``, ``print_end_time``, ``source``,
  ``gcode_dem_version``, the energy balance and the paper's six instants.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .atomic import atomic_path
from .errors import GcodeDemError, OutputError

if TYPE_CHECKING:
    import xarray as xr


class MemorySink:
    """Collects frames in memory (see :class:`gcode_dem.stepper.FrameSink`)."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self.frames: list[np.ndarray] = []
        self.plate: list[float] = []

    def write(self, time: float, temperature: np.ndarray, plate_temperature: float) -> None:
        self.times.append(time)
        self.frames.append(np.array(temperature, dtype=np.float64))
        self.plate.append(plate_temperature)


def build_dataset(
    sink: MemorySink,
    element_coords: dict[str, tuple[np.ndarray, str, str]],
    attrs: dict[str, Any],
) -> xr.Dataset:
    """Assemble the result.

    Parameters
    ----------
    sink : MemorySink
        The saved frames.
    element_coords : dict
        ``name -> (values of shape (n,), units, long_name)`` for coordinates on ``element``.
    attrs : dict
        Global attributes.
    """
    import xarray as xr

    n = len(next(iter(element_coords.values()))[0])
    temperature = np.stack(sink.frames) if sink.frames else np.empty((0, n))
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
    ds = xr.Dataset(
        {
            "temperature": (
                ("time", "element"),
                temperature,
                {"units": "K", "long_name": "element temperature (NaN before deposition)"},
            ),
            "plate_temperature": (
                "time",
                np.asarray(sink.plate),
                {"units": "K", "long_name": "build plate temperature"},
            ),
        },
        coords=coords,
        attrs=attrs,
    )
    return ds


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
    """Open a saved result (lazily, as xarray does)."""
    import xarray as xr

    path = Path(path)
    if not path.is_file():
        raise GcodeDemError(f"{path}: no such result file")
    try:
        return xr.open_dataset(path, engine="netcdf4")
    except (OSError, ValueError) as exc:
        raise GcodeDemError(f"{path}: not a gcode-dem NetCDF result ({exc})") from None
