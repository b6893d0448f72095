"""Results out to where engineers look: ParaView (XDMF, PVD/VTU), any 3D viewer (PLY,
glTF) and, in :mod:`gcode_dem.view`, a browser page.

>>> gd.export("part.nc", "part.xdmf")  # doctest: +SKIP

The writer is chosen by the output's suffix from :data:`WRITERS` (one table, as
trimesh's loaders are). Nothing is left under the requested name when a write fails.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ..errors import GcodeDemError
from .result import QUANTITIES, Result


@dataclass(frozen=True)
class Options:
    """What the user asked of an export (each writer takes what applies to it)."""

    quantity: str | None = None  # meshes: what colours them (default temperature)
    time: float | None = None  # one frame: the frame nearest this time, s
    points: bool = False  # meshes: a point per element instead of bead boxes
    every: int = 1  # time series: every k-th frame
    copy: bool = False  # XDMF: copy the temperatures instead of referencing them


def _xdmf(result: Result, output: Path, o: Options) -> list[Path]:
    from .xdmf import write_xdmf

    _refuse(o, output, "quantity", "time", "points")
    return write_xdmf(result, output, copy=o.copy, every=o.every)


def _pvd(result: Result, output: Path, o: Options) -> list[Path]:
    from .vtu import write_pvd

    _refuse(o, output, "quantity", "time", "points", "copy")
    return write_pvd(result, output, every=o.every)


def _vtu(result: Result, output: Path, o: Options) -> list[Path]:
    from .vtu import write_vtu

    _refuse(o, output, "quantity", "points", "every", "copy")
    return write_vtu(result, output, time=o.time)


def _mesh(result: Result, output: Path, o: Options) -> list[Path]:
    from .mesh import write_mesh

    _refuse(o, output, "every", "copy")
    return write_mesh(
        result, output, quantity_name=o.quantity or "temperature", time=o.time, points=o.points
    )


Writer = Callable[[Result, Path, Options], list[Path]]
WRITERS: dict[str, Writer] = {
    ".xdmf": _xdmf,
    ".xmf": _xdmf,
    ".pvd": _pvd,
    ".vtu": _vtu,
    ".ply": _mesh,
    ".glb": _mesh,
    ".gltf": _mesh,
}

_DEFAULTS = Options()
_OPTION_FLAGS = {
    "quantity": "--quantity",
    "time": "--time",
    "points": "--points",
    "every": "--every",
    "copy": "--copy",
}


def _refuse(o: Options, output: Path, *names: str) -> None:
    """A one-line error for an option the output's format does not take."""
    for name in names:
        if getattr(o, name) != getattr(_DEFAULTS, name):
            raise GcodeDemError(
                f"{output}: {_OPTION_FLAGS[name]} does not apply to a {output.suffix} file"
            )


def export(result: str | Path | Result, output: str | Path, **options: object) -> list[Path]:
    """Export the saved result ``result`` (a path, or a :class:`Result` opened by the
    caller) to ``output``, the format chosen by its suffix (see :data:`WRITERS`);
    ``options`` are :class:`Options`' fields. Returns the paths written (an XDMF file and
    its ``.h5``; a PVD file and its folder of frames)."""
    output = Path(output)
    writer = WRITERS.get(output.suffix.lower())
    if writer is None:
        known = ", ".join(WRITERS)
        raise GcodeDemError(
            f"{output}: unknown export format {output.suffix!r}; use one of {known}"
        )
    try:
        opts = Options(**options)  # type: ignore[arg-type]
    except TypeError as exc:
        raise GcodeDemError(f"export: {exc}") from None
    if opts.quantity is not None and opts.quantity not in QUANTITIES:
        known = ", ".join(QUANTITIES)
        raise GcodeDemError(f"unknown quantity {opts.quantity!r}; choose one of {known}")
    if isinstance(opts.every, bool) or not isinstance(opts.every, int) or opts.every < 1:
        raise GcodeDemError(f"--every must be a positive whole number, got {opts.every!r}")
    if isinstance(result, Result):
        return _write(writer, result, output, opts)
    with Result(result) as r:
        return _write(writer, r, output, opts)


def _write(writer: Writer, r: Result, output: Path, opts: Options) -> list[Path]:
    if opts.time is not None:
        r.frame_index(opts.time)  # (a time outside the run: refused before writing)
    return writer(r, output, opts)


__all__ = ["QUANTITIES", "WRITERS", "Options", "Result", "export"]
