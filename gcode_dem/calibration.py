"""Calibration: fit parameters to measured temperature histories (thermocouples, IR lines).

>>> fit = gd.calibrate("part.gcode", "probe.csv", ["convection_coefficient"])  # doctest: +SKIP

Measurements are a CSV file with the columns ``time`` (s since the first deposition),
``x``, ``y``, ``z`` (mm, in the G-code's frame) and ``temperature`` (K), a row per sample;
samples at one position make one probe. The model's temperature at a probe is the
inverse-distance weighted mean of its ``NEIGHBOURS`` nearest elements' temperatures among
those deposited, linear in time between saved frames; samples before any of them is
deposited are left out (the probe measured air or plate then). The fit is
``scipy.optimize.least_squares`` (trust region reflective, within bounds) on the residuals
model - measured, each evaluation one simulation; 95 % confidence intervals come from the
Jacobian at the solution, ``cov = s^2 (J^T J)^-1`` with ``s^2`` the residual variance.
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import GcodeDemError, ParameterError
from .parameters import Parameters

if TYPE_CHECKING:
    from .simulation import Model
    from .toolpath import Toolpath

NEIGHBOURS = 4
COLUMNS = ("time", "x", "y", "z", "temperature")
_FIELDS = {f.name: f for f in fields(Parameters)}


@dataclass(frozen=True)
class Probe:
    """One measured position and its samples."""

    position_mm: tuple[float, float, float]
    time: np.ndarray  # s since the first deposition
    temperature: np.ndarray  # K
    lines: np.ndarray  # the CSV lines of the samples

    @property
    def label(self) -> str:
        x, y, z = self.position_mm
        return f"({x:g}, {y:g}, {z:g}) mm"


def read_measurements(path: str | Path) -> list[Probe]:
    """Probes of a measurement CSV file (see the module doc); one-line errors naming the
    file and line."""
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise GcodeDemError(
            f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})"
        ) from None
    if not rows:
        raise GcodeDemError(f"{path}: empty")
    header = [h.strip().lower() for h in rows[0]]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise GcodeDemError(
            f"{path}, line 1: missing column(s) {', '.join(missing)} (needs {', '.join(COLUMNS)})"
        )
    index = [header.index(c) for c in COLUMNS]
    values, lines = [], []
    for line, row in enumerate(rows[1:], start=2):
        if not any(c.strip() for c in row):
            continue
        if len(row) < len(header):
            raise GcodeDemError(f"{path}, line {line}: {len(row)} values for {len(header)} columns")
        try:
            numbers = [float(row[i]) for i in index]
        except ValueError:
            raise GcodeDemError(f"{path}, line {line}: not a number in {','.join(row)!r}") from None
        if not all(math.isfinite(v) for v in numbers):
            raise GcodeDemError(f"{path}, line {line}: not a finite number")
        if numbers[4] <= 0:
            raise GcodeDemError(
                f"{path}, line {line}: temperature {numbers[4]:g} K is not positive (kelvin?)"
            )
        values.append(numbers)
        lines.append(line)
    if not values:
        raise GcodeDemError(f"{path}: no samples")
    data, lines = np.array(values), np.array(lines)
    keys = np.round(data[:, 1:4], 6)
    probes = []
    for key in np.unique(keys, axis=0):
        mine = np.all(keys == key, axis=1)
        order = np.argsort(data[mine, 0], kind="stable")
        probes.append(
            Probe(
                tuple(float(v) for v in key),
                data[mine, 0][order],
                data[mine, 4][order],
                lines[mine][order],
            )
        )
    return probes


class Sampler:
    """The model's temperature at the probes' samples, from its saved frames."""

    def __init__(self, model: Model, probes: list[Probe], source: str) -> None:
        from scipy.spatial import cKDTree

        centres = model.elements.position
        size = float(np.max(model.elements.height)) if len(centres) else 0.0
        k = min(NEIGHBOURS, len(centres))
        tree = cKDTree(centres)
        end = float(model.schedule.end)
        self.probes, self.rows = probes, []
        for p in probes:
            point = np.array(p.position_mm) * 1e-3
            dist, idx = tree.query(point, k=k)
            dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
            if dist[0] > 2.0 * size:
                raise GcodeDemError(
                    f"{source}, line {p.lines[0]}: probe at {p.label} is outside the part "
                    f"(nearest element {dist[0] * 1e3:.2f} mm away)"
                )
            outside = np.flatnonzero((p.time < -1e-9) | (p.time > end + 1e-9))
            if len(outside):
                k = outside[0]
                raise GcodeDemError(
                    f"{source}, line {int(p.lines[k])}: time {p.time[k]:g} s is outside the run "
                    f"(0 to {end:g} s)"
                )
            weights = 1.0 / np.maximum(dist, 1e-9)
            self.rows.append((idx, weights))
        self.deposition = model.deposition_time

    def sample(self, times: np.ndarray, frames: np.ndarray) -> list[np.ndarray]:
        """Per probe, the model temperature at its sample times (NaN: nothing there yet)."""
        out = []
        for p, (idx, w) in zip(self.probes, self.rows, strict=True):
            history = np.column_stack([np.interp(p.time, times, frames[:, i]) for i in idx])
            laid = self.deposition[idx][None, :] <= p.time[:, None] + 1e-9
            # (frames are NaN before deposition; np.interp of NaN neighbours is NaN)
            laid &= np.isfinite(history)
            weight = np.where(laid, w[None, :], 0.0)
            total = weight.sum(axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                value = np.where(
                    total > 0, (np.nan_to_num(history) * weight).sum(axis=1) / total, np.nan
                )
            out.append(value)
        return out


def model_histories(
    toolpath: Toolpath, params: Parameters, probes: list[Probe], source: str
) -> list[np.ndarray]:
    """The model's temperature at every probe's samples (one simulation)."""
    from .simulation import build_model, run_model

    model = build_model(toolpath, params)
    sampler = Sampler(model, probes, source)
    ds = run_model(model)
    return sampler.sample(ds["time"].values, ds["temperature"].values)


@dataclass(frozen=True)
class Calibration:
    """What a fit found."""

    names: tuple[str, ...]
    initial: np.ndarray
    values: np.ndarray
    stderr: np.ndarray
    interval: np.ndarray  # (p, 2): the 95 % confidence interval
    probes: list[Probe]
    fitted: list[np.ndarray]  # model at the samples, fitted parameters
    before: list[np.ndarray]  # model at the samples, initial parameters
    evaluations: int
    wall_time: float
    params: Parameters  # the fitted parameters in full
    message: str

    def residual_rms(self) -> list[float]:
        """RMS of model - measured per probe, K (samples the model covers)."""
        return [rms(f - p.temperature) for f, p in zip(self.fitted, self.probes, strict=True)]

    def to_toml(self, path: str | Path) -> Path:
        """A parameters file every command takes with ``--config``."""
        from .atomic import atomic_path

        path = Path(path)
        lines = ["# gcode-dem calibrate: fitted parameters (95 % confidence intervals in comments)"]
        from .materials import MATERIAL_FIELDS, MATERIALS

        material = self.params.material
        if material in MATERIALS and material != Parameters().material:
            lines.append(f'material = "{material}"')
        elif material not in MATERIALS:  # a user's material file: its values, not its name
            lines.append(f"# material {material!r}:")
            for name in MATERIAL_FIELDS:
                value = getattr(self.params, name)
                if name not in self.names and value is not None:
                    text = repr(value) if isinstance(value, float) else f'"{value}"'
                    lines.append(f"{name} = {text}")
        for name, value, (lo, hi) in zip(self.names, self.values, self.interval, strict=True):
            unit = _FIELDS[name].metadata["unit"]
            lines.append(f"{name} = {float(value)!r}  # [{lo:.6g}, {hi:.6g}] {unit}")
        with atomic_path(path) as tmp:
            tmp.write_text("\n".join(lines) + "\n")
        return path

    def to_dataset(self):  # noqa: ANN201 - an xarray Dataset
        """Measured, initial and fitted temperatures per sample, for ``gcode-dem plot``."""
        import xarray as xr

        probe = np.concatenate([np.full(len(p.time), k) for k, p in enumerate(self.probes)])
        cat = np.concatenate
        return xr.Dataset(
            {
                "measured": ("sample", cat([p.temperature for p in self.probes]), {"units": "K"}),
                "initial": ("sample", cat(self.before), {"units": "K"}),
                "fitted": ("sample", cat(self.fitted), {"units": "K"}),
                "fitted_value": ("parameter", self.values),
                "initial_value": ("parameter", self.initial),
                "interval_low": ("parameter", self.interval[:, 0]),
                "interval_high": ("parameter", self.interval[:, 1]),
                "probe_x": ("probe", [p.position_mm[0] for p in self.probes], {"units": "mm"}),
                "probe_y": ("probe", [p.position_mm[1] for p in self.probes], {"units": "mm"}),
                "probe_z": ("probe", [p.position_mm[2] for p in self.probes], {"units": "mm"}),
                "residual_rms": ("probe", self.residual_rms(), {"units": "K"}),
            },
            coords={
                "time": ("sample", cat([p.time for p in self.probes]), {"units": "s"}),
                "sample_probe": ("sample", probe),
                "parameter": ("parameter", list(self.names)),
            },
            attrs={
                "gcode_dem_result": "calibration",
                "evaluations": self.evaluations,
                "wall_time": self.wall_time,
                "message": self.message,
            },
        )


def rms(r: np.ndarray) -> float:
    r = r[np.isfinite(r)]
    return float(np.sqrt(np.mean(r**2))) if len(r) else math.nan


def parse_bounds(texts: list[str]) -> dict[str, tuple[float, float]]:
    """``NAME=LOW:HIGH`` pairs."""
    out = {}
    for text in texts:
        name, sep, spec = text.partition("=")
        lo, colon, hi = spec.partition(":")
        try:
            low, high = float(lo), float(hi)
        except ValueError:
            raise ParameterError(text, "expected NAME=LOW:HIGH") from None
        if not sep or not colon or not low < high:
            raise ParameterError(text, "expected NAME=LOW:HIGH with LOW < HIGH")
        out[name.strip()] = (low, high)
    return out


def _check_fit(
    fit: list[str], base: Parameters, bounds: dict
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not fit:
        raise GcodeDemError("name at least one parameter to fit")
    if len(set(fit)) != len(fit):
        raise GcodeDemError(f"a parameter is named twice in {','.join(fit)}")
    for name in [*fit, *bounds]:
        if name not in _FIELDS:
            raise ParameterError(name, "unknown parameter")
        if _FIELDS[name].metadata["check"].kind != "number":
            raise ParameterError(name, "only numbers can be fitted")
    for name in bounds:
        if name not in fit:
            raise ParameterError(name, "has bounds but is not fitted")
    x0 = np.array([float(getattr(base, n)) for n in fit])
    lo, hi = [], []
    for name, value in zip(fit, x0, strict=True):
        check = _FIELDS[name].metadata["check"]
        low, high = bounds.get(
            name, (value / 10 if value > 0 else -1.0, value * 10 if value > 0 else 1.0)
        )
        if check.low is not None:
            low = max(low, check.low + (1e-12 if check.low_open else 0.0))
        if check.high is not None:
            high = min(high, check.high)
        if not low < value < high:
            raise ParameterError(
                name, f"starting value {value:g} is not inside the bounds [{low:g}, {high:g}]"
            )
        lo.append(low)
        hi.append(high)
    return x0, np.array(lo), np.array(hi)


def calibrate(
    source: Toolpath | str | Path,
    measured: str | Path | list[Probe],
    fit: list[str],
    params: Parameters | None = None,
    *,
    bounds: dict[str, tuple[float, float]] | None = None,
    max_evaluations: int = 200,
    progress: Any = None,
) -> Calibration:
    """Fit ``fit`` (parameter names) so that the model matches ``measured``; see the
    module doc. ``params`` holds everything else (and the starting values)."""
    from scipy import optimize, stats

    from .gcode import read_gcode

    base = params or Parameters()
    bounds = dict(bounds or {})
    x0, lo, hi = _check_fit(list(fit), base, bounds)
    toolpath = read_gcode(source, base) if isinstance(source, str | Path) else source
    label = str(measured) if not isinstance(measured, list) else "measurements"
    probes = measured if isinstance(measured, list) else read_measurements(measured)
    fit = list(fit)
    count = {"n": 0}
    start = time.perf_counter()

    def at(x: np.ndarray) -> Parameters:
        return base.with_overrides(dict(zip(fit, (float(v) for v in x), strict=True)))

    before = model_histories(toolpath, base, probes, label)
    used = [np.isfinite(b) for b in before]
    if not sum(int(u.sum()) for u in used):
        raise GcodeDemError(f"{label}: no sample falls where and when the model has material")

    def residual(x: np.ndarray) -> np.ndarray:
        count["n"] += 1
        if progress:
            progress(count["n"])
        model = model_histories(toolpath, at(x), probes, label)
        r = np.concatenate(
            [(m - p.temperature)[u] for m, p, u in zip(model, probes, used, strict=True)]
        )
        return np.nan_to_num(r, nan=0.0)  # (a sample the model no longer covers adds nothing)

    sol = optimize.least_squares(
        residual,
        x0,
        bounds=(lo, hi),
        x_scale=np.abs(x0) + 1e-12,
        diff_step=1e-3,
        max_nfev=max_evaluations,
        method="trf",
    )
    m, p = len(sol.fun), len(x0)
    dof = max(m - p, 1)
    s2 = float(sol.fun @ sol.fun) / dof
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2
        stderr = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        stderr = np.full(p, np.inf)  # (a parameter the data do not see)
    half = stats.t.ppf(0.975, dof) * stderr
    interval = np.column_stack([sol.x - half, sol.x + half])
    fitted_params = at(sol.x)
    fitted = model_histories(toolpath, fitted_params, probes, label)
    return Calibration(
        tuple(fit),
        x0,
        sol.x,
        stderr,
        interval,
        probes,
        fitted,
        before,
        count["n"] + 2,
        time.perf_counter() - start,
        fitted_params,
        sol.message,
    )
