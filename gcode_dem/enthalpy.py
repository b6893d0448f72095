"""Temperature-dependent specific heat: a table (T, cp) interpolated linearly, and the
specific enthalpy it integrates to, with its inverse.

Between the table's temperatures cp is linear, so the enthalpy ``h(T) = integral of cp dT``
is quadratic there and its inverse a root of a quadratic: both exact, vectorised. Outside
the table cp keeps its end values. The stepper advances each element's enthalpy by the heat
that flows in and reads its temperature back with :meth:`Enthalpy.temperature`, so the
energy balance closes whatever cp does (docs/materials.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import ParameterError


class Table:
    """A property against temperature (``temperatures`` K increasing, ``values`` > 0),
    linear between them and held at its end values beyond."""

    def __init__(self, temperatures: np.ndarray, values: np.ndarray) -> None:
        self.T = np.asarray(temperatures, dtype=float)
        self.values = np.asarray(values, dtype=float)

    def __call__(self, T: np.ndarray) -> np.ndarray:
        return np.interp(T, self.T, self.values)


class Enthalpy(Table):
    """``h(T)``, J/kg, from a cp table (J/(kg K)), zero at the table's first temperature."""

    def __init__(self, temperatures: np.ndarray, cp: np.ndarray) -> None:
        super().__init__(temperatures, cp)
        self.cp = self.values
        self.slope = np.diff(self.cp) / np.diff(self.T)
        dT = np.diff(self.T)
        self.h = np.concatenate([[0.0], np.cumsum(self.cp[:-1] * dT + 0.5 * self.slope * dT**2)])

    @property
    def minimum(self) -> float:
        """The smallest cp anywhere, J/(kg K) (what bounds the stable explicit step)."""
        return float(self.cp.min())

    def enthalpy(self, T: np.ndarray) -> np.ndarray:
        """Specific enthalpy at ``T``, J/kg."""
        T = np.asarray(T, dtype=float)
        k = np.searchsorted(self.T[1:-1], T, side="right")  # the piece, 0 .. len - 2
        x = T - self.T[k]
        inside = self.h[k] + self.cp[k] * x + 0.5 * self.slope[k] * x**2
        below = self.cp[0] * (T - self.T[0])
        above = self.h[-1] + self.cp[-1] * (T - self.T[-1])
        return np.where(T < self.T[0], below, np.where(T > self.T[-1], above, inside))

    def temperature(self, h: np.ndarray) -> np.ndarray:
        """The temperature whose specific enthalpy is ``h``, K (the inverse of
        :meth:`enthalpy`)."""
        h = np.asarray(h, dtype=float)
        k = np.searchsorted(self.h[1:-1], h, side="right")
        c, s, dh = self.cp[k], self.slope[k], h - self.h[k]
        with np.errstate(invalid="ignore", divide="ignore"):
            root = 2 * dh / (c + np.sqrt(np.maximum(c * c + 2 * s * dh, 0.0)))  # (stable form)
        inside = self.T[k] + root
        below = self.T[0] + h / self.cp[0]
        above = self.T[-1] + (h - self.h[-1]) / self.cp[-1]
        return np.where(h < 0.0, below, np.where(h > self.h[-1], above, inside))


def parse_table(text: str, name: str = "specific_heat_table") -> Enthalpy:
    """A table given as ``"T1:v1, T2:v2, ..."`` or as the path of a CSV file of two
    columns, temperature (K) and value (a header line is allowed); as an :class:`Enthalpy`
    (whose enthalpy a k table simply does not use)."""
    text = str(text).strip()
    if ":" in text and not Path(text).is_file():
        where = f"{name} {text!r}"
        pairs = [p.split(":") for p in text.replace(";", ",").split(",") if p.strip()]
        rows = [(where, i + 1, p) for i, p in enumerate(pairs)]
    else:
        path = Path(text)
        try:
            lines = path.read_text().splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise ParameterError(
                name, f"{path}: cannot read ({getattr(exc, 'strerror', exc)})"
            ) from None
        rows = []
        for i, line in enumerate(lines, start=1):
            cells = [c.strip() for c in line.replace(";", ",").split(",")]
            if not any(cells) or line.lstrip().startswith("#"):
                continue
            if i == 1 and not _numeric(cells[0]):
                continue  # a header
            rows.append((str(path), i, cells))
    temps, values = [], []
    for where, line, cells in rows:
        if len(cells) != 2 or not all(_numeric(c) for c in cells):
            raise ParameterError(name, f"{where}, entry {line}: expected TEMPERATURE, VALUE")
        t, v = float(cells[0]), float(cells[1])
        if not (np.isfinite(t) and np.isfinite(v) and t > 0 and v > 0):
            raise ParameterError(
                name, f"{where}, entry {line}: temperature and value must be positive"
            )
        temps.append(t)
        values.append(v)
    if len(temps) < 2:
        raise ParameterError(name, f"{text}: needs at least two points")
    if np.any(np.diff(temps) <= 0):
        raise ParameterError(name, f"{text}: temperatures must increase")
    return Enthalpy(np.array(temps), np.array(values))


def _numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
