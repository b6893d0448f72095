"""VTK XML files through meshio: one frame as ``.vtu``, or every frame as a ParaView
collection ``part.pvd`` + ``part/frame_NNNNN.vtu``.

Each ``.vtu`` holds the beads (hexahedra, as in :mod:`.xdmf`) with the frame's
temperature and the per-element results as cell data. Unlike the XDMF export this copies
geometry and temperatures into every frame's file, so it suits small parts; the XDMF
export suits all.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import GcodeDemError, OutputError
from .result import Result
from .xdmf import ELEMENT_FIELDS


def _meshio():
    try:
        import meshio
    except ImportError:
        raise GcodeDemError("VTU/PVD export needs meshio: pip install 'gcode-dem[view]'") from None
    return meshio


class _Beads:
    """The geometry and static fields shared by every frame's file."""

    def __init__(self, result: Result) -> None:
        n = result.n_elements
        self.points = result.bead_corners().reshape(-1, 3)
        self.cells = [("hexahedron", np.arange(8 * n, dtype=np.int64).reshape(n, 8))]
        self.fields = {f: result.values(f) for f in ELEMENT_FIELDS if f in result.ds.variables}
        self.fields["feature_code"] = result.feature_codes()[0]

    def write(self, path: Path, temperature: np.ndarray) -> None:
        meshio = _meshio()
        data = {k: [np.asarray(v, dtype=np.float64)] for k, v in self.fields.items()}
        data["temperature"] = [temperature]
        mesh = meshio.Mesh(self.points, self.cells, cell_data=data)
        try:
            meshio.write(path, mesh, file_format="vtu", binary=True, compression="zlib")
        except OSError as exc:
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None


def write_vtu(result: Result, output: Path, *, time: float | None = None) -> list[Path]:
    """The frame nearest ``time`` (default: the end of printing) as one ``.vtu``."""
    k = result.frame_index(time)
    beads = _Beads(result)
    with atomic_path(output) as tmp:
        beads.write(tmp, result.frame(k))
    return [output]


def write_pvd(result: Result, output: Path, *, every: int = 1) -> list[Path]:
    """Every ``every``-th frame as ``output.stem/frame_NNNNN.vtu`` and the collection
    ``output`` (.pvd) whose timesteps are the frames' times."""
    folder = output.with_suffix("")
    if folder.exists() and not _ours(folder):
        raise OutputError(f"{folder}: exists and holds other files than frames; not replacing it")
    beads = _Beads(result)
    frames = np.arange(0, len(result.times), every)
    directory = output.parent if str(output.parent) else Path(".")
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".part", dir=directory))
    except OSError as exc:
        raise OutputError(f"{output}: cannot write here ({exc.strerror})") from None
    try:
        root = ET.Element("VTKFile", {"type": "Collection", "version": "0.1"})
        collection = ET.SubElement(root, "Collection")
        for k in frames:
            name = f"frame_{k:05d}.vtu"
            beads.write(staging / name, result.frame(int(k)))
            ET.SubElement(
                collection,
                "DataSet",
                {
                    "timestep": f"{result.times[k]:.9g}",
                    "part": "0",
                    "file": f"{folder.name}/{name}",
                },
            )
        tree = ET.ElementTree(root)
        ET.indent(tree)
        with atomic_path(output) as tmp:
            tree.write(tmp, encoding="utf-8", xml_declaration=True)
            if folder.exists():
                shutil.rmtree(folder)
            os.replace(staging, folder)
    finally:
        with contextlib.suppress(OSError):
            shutil.rmtree(staging)
    return [output, folder]


def _ours(folder: Path) -> bool:
    """A folder a previous PVD export wrote: nothing but frame files."""
    return folder.is_dir() and all(
        p.is_file() and p.name.startswith("frame_") and p.suffix == ".vtu" for p in folder.iterdir()
    )
