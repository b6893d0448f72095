"""What the exporters read from a saved result: beads, contacts, frames and quantities.

Every exporter goes through :class:`Result`, so that "is this a gcode-dem result", the
choice of a frame and the per-element values of a quantity are decided in one place.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..contacts import KINDS
from ..errors import GcodeDemError

if TYPE_CHECKING:
    import xarray as xr

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"

# hexahedron corners as (along, side, up) signs, in VTK's order: bottom face
# counter-clockwise seen from above, then the top face
_CORNER_SIGNS = np.array(
    [
        [-1, -1, -1],
        [1, -1, -1],
        [1, 1, -1],
        [-1, 1, -1],
        [-1, -1, 1],
        [1, -1, 1],
        [1, 1, 1],
        [-1, 1, 1],
    ],
    dtype=np.float64,
)
# the 12 triangles of a box, outward (corner indices of _CORNER_SIGNS)
BOX_TRIANGLES = np.array(
    [
        [0, 3, 2], [0, 2, 1],  # bottom
        [4, 5, 6], [4, 6, 7],  # top
        [0, 1, 5], [0, 5, 4],  # side -
        [2, 3, 7], [2, 7, 6],  # side +
        [1, 2, 6], [1, 6, 5],  # along +
        [3, 0, 4], [3, 4, 7],  # along -
    ],
    dtype=np.int64,
)  # fmt: skip


@dataclass(frozen=True)
class Quantity:
    """A quantity an element can be coloured by."""

    name: str
    units: str
    label: str
    per: str  # "frame" (needs a time), "element" or "contact"
    variable: str  # in the result


QUANTITIES: dict[str, Quantity] = {
    q.name: q
    for q in (
        Quantity("temperature", "K", "temperature", "frame", "temperature"),
        Quantity("time_above_tg", "s", "time above Tg", "element", "time_above_tg"),
        Quantity(
            "reheat_peak_temperature", "K", "reheat peak", "element", "reheat_peak_temperature"
        ),
        Quantity("deposition_time", "s", "deposition time", "element", "deposition_time"),
        Quantity("layer", "1", "layer", "element", "layer"),
        Quantity("healing", "1", "degree of healing", "contact", "contact_healing"),
        Quantity("bond_time", "s", "bond time", "contact", "contact_bond_time"),
    )
}


def quantity(name: str) -> Quantity:
    """The quantity called ``name``, or a one-line error listing those there are."""
    try:
        return QUANTITIES[name]
    except KeyError:
        known = ", ".join(QUANTITIES)
        raise GcodeDemError(f"unknown quantity {name!r}; choose one of {known}") from None


class Result:
    """A saved result opened for export (lazily: frames are read one at a time)."""

    def __init__(self, path: str | Path) -> None:
        from ..dataset import open_result

        self.path = Path(path)
        ds = open_result(self.path)
        temperature = ds.variables.get("temperature")
        missing = [v for v in ("x", "y", "z", "layer") if v not in ds.variables]
        if temperature is None or temperature.dims != ("time", "element") or missing:
            ds.close()
            raise GcodeDemError(
                f"{self.path}: not a gcode-dem result (no temperature(time, element) "
                "or no element positions)"
            )
        if ds.sizes["time"] == 0:
            ds.close()
            raise GcodeDemError(f"{self.path}: the result holds no frames")
        self.ds: xr.Dataset = ds

    def __enter__(self) -> Result:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.ds.close()

    # ------------------------------------------------------------------ sizes, frames
    @property
    def n_elements(self) -> int:
        return self.ds.sizes["element"]

    @property
    def n_contacts(self) -> int:
        return self.ds.sizes.get("contact", 0)

    @cached_property
    def times(self) -> np.ndarray:
        return np.asarray(self.ds["time"].values, dtype=np.float64)

    @property
    def complete(self) -> bool:
        return int(self.ds.attrs.get("complete", 1)) == 1

    def frame_index(self, time: float | None) -> int:
        """The frame nearest ``time`` (s); None: the frame nearest the end of printing."""
        t = self.times
        if time is None:
            time = float(self.ds.attrs.get("print_end_time", t[-1]))
            time = min(max(time, t[0]), t[-1])
        spacing = float(np.max(np.diff(t))) if len(t) > 1 else 0.0
        if not (t[0] - spacing <= time <= t[-1] + spacing):
            raise GcodeDemError(
                f"{self.path}: time {time:g} s is outside the run's frames "
                f"({t[0]:g} to {t[-1]:g} s)"
            )
        return int(np.argmin(np.abs(t - time)))

    def frame(self, k: int) -> np.ndarray:
        """Temperatures of frame ``k``, K (NaN before deposition)."""
        return np.asarray(self.ds["temperature"][k].values, dtype=np.float64)

    def frames_referencable(self) -> bool:
        """Whether the temperatures lie in the file as one HDF5 dataset ``/temperature``
        of shape (time, element), unscaled: an XDMF file can then point into it."""
        if not self.path.is_file() or not self.complete:
            return False
        with open(self.path, "rb") as f:
            if f.read(8) != HDF5_SIGNATURE:
                return False
        enc = self.ds["temperature"].encoding
        return not {"scale_factor", "add_offset"} & set(enc) and enc.get("dtype") in (
            np.dtype("f4"),
            np.dtype("f8"),
        )

    # ------------------------------------------------------------------ geometry
    def values(self, name: str) -> np.ndarray:
        return np.asarray(self.ds[name].values)

    @cached_property
    def centres(self) -> np.ndarray:
        """Element centres, (n, 3) m."""
        return np.column_stack([self.values(c).astype(np.float64) for c in ("x", "y", "z")])

    @cached_property
    def bead_sizes(self) -> np.ndarray:
        """(n, 3): length, width, height of each bead, m. Results written before beads
        were recorded: cubes of the layer height."""
        names = ("bead_length", "bead_width", "bead_height")
        if all(v in self.ds.variables for v in names):
            return np.column_stack([self.values(v).astype(np.float64) for v in names])
        h = float(self.ds.attrs.get("layer_height", 0.0)) or _spacing_guess(self.centres)
        return np.full((self.n_elements, 3), h)

    @cached_property
    def directions(self) -> np.ndarray:
        """(n, 3) unit road directions (x where the result does not say)."""
        names = ("direction_x", "direction_y", "direction_z")
        if all(v in self.ds.variables for v in names):
            d = np.column_stack([self.values(v).astype(np.float64) for v in names])
        else:
            d = np.zeros((self.n_elements, 3))
        norm = np.linalg.norm(d, axis=1)
        d[norm < 1e-12] = (1.0, 0.0, 0.0)
        return d / np.linalg.norm(d, axis=1)[:, None]

    def bead_corners(self) -> np.ndarray:
        """(n, 8, 3) corners of each bead's box, m, in VTK's hexahedron order."""
        along = self.directions
        side = np.cross([0.0, 0.0, 1.0], along)
        flat = np.linalg.norm(side, axis=1) < 1e-9  # a vertical road: any side will do
        side[flat] = (0.0, 1.0, 0.0)
        side /= np.linalg.norm(side, axis=1)[:, None]
        up = np.cross(along, side)
        half = self.bead_sizes / 2
        axes = np.stack([along * half[:, :1], side * half[:, 1:2], up * half[:, 2:]], axis=1)
        return self.centres[:, None, :] + np.einsum("ca,nad->ncd", _CORNER_SIGNS, axes)

    # ------------------------------------------------------------------ labels, contacts
    def codes(self, variable: str, names: tuple[str, ...] | None = None) -> tuple[np.ndarray, list]:
        """Integer codes of a string variable and the names they stand for."""
        labels = np.asarray(self.ds[variable].values).astype(str)
        if names is None:
            names = tuple(sorted(set(labels.tolist())))
        lookup = {name: i for i, name in enumerate(names)}
        return np.array([lookup.get(s, -1) for s in labels], dtype=np.int16), list(names)

    def feature_codes(self) -> tuple[np.ndarray, list]:
        if "feature" not in self.ds.variables:
            return np.full(self.n_elements, -1, dtype=np.int16), []
        return self.codes("feature")

    def contact_pairs(self) -> np.ndarray:
        """(m, 2) element indices of each contact."""
        if not self.n_contacts:
            return np.empty((0, 2), dtype=np.int64)
        return np.column_stack(
            [self.values("contact_first"), self.values("contact_second")]
        ).astype(np.int64)

    def contact_kind_codes(self) -> tuple[np.ndarray, list]:
        return self.codes("contact_kind", KINDS)

    # ------------------------------------------------------------------ quantities
    def element_values(self, q: Quantity, frame: int | None = None) -> np.ndarray:
        """Per-element values of ``q``: a contact quantity becomes each element's weakest
        (least) value over the contacts it takes part in (NaN without contacts)."""
        if q.per == "frame":
            return self.frame(self.frame_index(None) if frame is None else frame)
        if q.per == "element":
            return self._variable(q).astype(np.float64)
        values = self._variable(q).astype(np.float64)
        pairs = self.contact_pairs()
        out = np.full(self.n_elements, np.inf)
        for side in (0, 1):
            np.fmin.at(out, pairs[:, side], values)
        out[~np.isfinite(out)] = np.nan
        return out

    def contact_values(self, q: Quantity) -> np.ndarray:
        return self._variable(q).astype(np.float64)

    def _variable(self, q: Quantity) -> np.ndarray:
        if q.variable not in self.ds.variables:
            raise GcodeDemError(
                f"{self.path}: has no {q.variable} (written by an older gcode-dem?)"
            )
        values = self.values(q.variable)
        if q.per == "contact" and not np.isfinite(values).any() and len(values):
            raise GcodeDemError(f"{self.path}: no bond results (simulated with track_bonds=false)")
        return values


def _spacing_guess(centres: np.ndarray) -> float:
    if len(centres) < 2:
        return 1e-3
    step = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    step = step[step > 0]
    return float(np.median(step)) if len(step) else 1e-3


def describe(result: Result, q: Quantity, values: np.ndarray, frame: int | None) -> dict[str, Any]:
    """The colour bar of ``values``: what, units, range (for a file's metadata)."""
    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
    meta: dict[str, Any] = {
        "quantity": q.name,
        "units": q.units,
        "colormap": "inferno",
        "range_min": lo,
        "range_max": hi,
        "source": str(result.path),
    }
    if q.per == "frame":
        meta["time_s"] = float(result.times[result.frame_index(None) if frame is None else frame])
    if q.per == "contact":
        meta["per_element"] = "least value over the element's contacts"
    return meta
