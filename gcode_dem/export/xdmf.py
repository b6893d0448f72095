"""XDMF time series for ParaView (and VisIt): ``part.xdmf`` + ``part.h5``.

Two grids, each a temporal collection over the frames:

* ``beads``: each element a hexahedron of the bead it stands for (length along the road,
  bead width, layer height), so the part looks printed and ParaView's Slice and Clip cut
  beads rather than points; ``temperature`` and the per-element results are cell data.
* ``contacts``: a line cell per contact between the two element centres, with
  ``contact_kind`` (0 intrafilament, 1 intralayer, 2 interlayer), ``contact_bond_time``,
  ``contact_healing`` and the rest as cell data, ``temperature`` as point data.

The temperatures are not copied: each frame's attribute is a hyperslab of the result's
own HDF5 dataset ``/temperature`` (a NetCDF-4 file is an HDF5 file), referenced by a path
relative to the XDMF file. Only when they cannot be referenced (a partial result, a
NetCDF-3 file) or when asked are they copied into ``part.h5``. ``part.h5`` holds the
geometry, the codes of string fields and the per-element and per-contact results.

Neither meshio nor VTK writes an XDMF that points into another file's dataset (both write
their own heavy data), so the light XML is built here with ElementTree.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_paths
from ..errors import OutputError
from .result import Result

ELEMENT_FIELDS = (
    "layer",
    "road",
    "deposition_time",
    "deposition_temperature",
    "time_above_tg",
    "last_below_tg_time",
    "reheat_peak_temperature",
    "plate_contact",
)
CONTACT_FIELDS = (
    "contact_formed_time",
    "contact_peak_temperature",
    "contact_bond_time",
    "contact_time_to_last_below",
    "contact_healing",
)


@dataclass(frozen=True)
class _Heavy:
    """A dataset in an HDF5 file, as XDMF names it."""

    file: str  # relative to the XDMF file
    path: str
    shape: tuple[int, ...]
    dtype: np.dtype

    def item(self, parent: ET.Element, name: str | None = None) -> ET.Element:
        kind = {"f": "Float", "i": "Int", "u": "UInt"}[self.dtype.kind]
        attrs = {
            "Dimensions": " ".join(map(str, self.shape)),
            "NumberType": kind,
            "Precision": str(self.dtype.itemsize),
            "Format": "HDF",
        }
        if name:
            attrs["Name"] = name
        el = ET.SubElement(parent, "DataItem", attrs)
        el.text = f"{self.file}:{self.path}"
        return el


def write_xdmf(result: Result, output: Path, *, copy: bool = False, every: int = 1) -> list[Path]:
    """Write ``output`` (.xdmf) and its data file (same name, .h5); see the module doc."""
    data_path = output.with_suffix(".h5")
    if data_path.resolve() == result.path.resolve():
        raise OutputError(f"{output}: its data file {data_path} would replace the result")
    frames = np.arange(0, len(result.times), every)
    reference = result.frames_referencable() and not copy
    with atomic_paths([output, data_path]) as (tmp_xml, tmp_h5):
        heavy = _write_heavy(result, tmp_h5, data_path.name, copy_frames=not reference)
        if reference:
            source = os.path.relpath(result.path.resolve(), output.resolve().parent)
            enc = result.ds["temperature"].encoding
            heavy["temperature"] = _Heavy(
                source,
                "/temperature",
                (len(result.times), result.n_elements),
                np.dtype(enc["dtype"]),
            )
        tree = _xml(result, heavy, frames)
        ET.indent(tree)
        try:
            tree.write(tmp_xml, encoding="utf-8", xml_declaration=True)
        except OSError as exc:
            raise OutputError(f"{output}: cannot write ({exc.strerror or exc})") from None
    return [output, data_path]


def _write_heavy(result: Result, path: Path, name: str, *, copy_frames: bool) -> dict:
    """Geometry, codes, fields (and with ``copy_frames`` the temperatures) into ``path``."""
    import netCDF4

    n, m = result.n_elements, result.n_contacts
    arrays: dict[str, np.ndarray] = {
        "points": result.bead_corners().reshape(-1, 3).astype(np.float32),
        "hexahedra": np.arange(8 * n, dtype=np.int32).reshape(n, 8),
        "centres": result.centres.astype(np.float32),
        "feature_code": result.feature_codes()[0],
    }
    for f in ELEMENT_FIELDS:
        if f in result.ds.variables:
            arrays[f] = result.values(f)
    if m:
        arrays["contacts"] = result.contact_pairs().astype(np.int32)
        arrays["contact_kind"] = result.contact_kind_codes()[0].astype(np.int8)
        for f in CONTACT_FIELDS:
            if f in result.ds.variables:
                arrays[f] = result.values(f)
    heavy: dict[str, _Heavy] = {}
    try:
        with netCDF4.Dataset(path, "w", format="NETCDF4") as nc:
            for key, values in arrays.items():
                values = np.ascontiguousarray(values)
                if values.dtype.kind == "f" and values.dtype.itemsize == 8 and key != "points":
                    values = values.astype(np.float64)
                dims = []
                for k, size in enumerate(values.shape):
                    dim = f"{key}_{k}"
                    nc.createDimension(dim, size)
                    dims.append(dim)
                var = nc.createVariable(key, values.dtype, tuple(dims))
                var[...] = values
                heavy[key] = _Heavy(name, f"/{key}", values.shape, values.dtype)
            if copy_frames:
                heavy["temperature"] = _copy_frames(result, nc, name)
    except (OSError, RuntimeError) as exc:
        raise OutputError(f"{path}: cannot write ({exc})") from None
    return heavy


def _copy_frames(result: Result, nc, name: str) -> _Heavy:  # noqa: ANN001 - netCDF4.Dataset
    """Frames copied one at a time (a frame per chunk: ParaView reads a frame at a time)."""
    t, n = len(result.times), result.n_elements
    nc.createDimension("frame", t)
    nc.createDimension("element", n)
    var = nc.createVariable(
        "temperature", "f4", ("frame", "element"), zlib=True, complevel=1, chunksizes=(1, n)
    )
    for k in range(t):
        var[k, :] = result.frame(k).astype(np.float32)
    return _Heavy(name, "/temperature", (t, n), np.dtype("f4"))


def _xml(result: Result, heavy: dict[str, _Heavy], frames: np.ndarray) -> ET.ElementTree:
    root = ET.Element("Xdmf", {"Version": "2.0"})
    domain = ET.SubElement(root, "Domain")
    shared = {k: v for k, v in heavy.items() if k != "temperature"}
    for key, h in shared.items():
        h.item(domain, key)
    _legend(domain, result)
    beads = ET.SubElement(
        domain, "Grid", {"Name": "beads", "GridType": "Collection", "CollectionType": "Temporal"}
    )
    contacts = None
    if "contacts" in heavy:
        contacts = ET.SubElement(
            domain,
            "Grid",
            {"Name": "contacts", "GridType": "Collection", "CollectionType": "Temporal"},
        )
    n, m = result.n_elements, result.n_contacts
    temperature = heavy["temperature"]
    element_keys = [k for k in ("feature_code", *ELEMENT_FIELDS) if k in heavy]
    contact_keys = [k for k in ("contact_kind", *CONTACT_FIELDS) if k in heavy]
    for k in frames:
        time = f"{result.times[k]:.9g}"
        grid = _uniform(beads, time, "Hexahedron", n, ("hexahedra", "points"), heavy)
        _slab(grid, temperature, int(k), n, "Cell")
        for key in element_keys:
            _attribute(grid, key, heavy)
        if contacts is not None:
            grid = _uniform(contacts, time, "Polyline", m, ("contacts", "centres"), heavy)
            grid.find("Topology").set("NodesPerElement", "2")
            _slab(grid, temperature, int(k), n, "Node")
            for key in contact_keys:
                _attribute(grid, key, heavy)
    return ET.ElementTree(root)


def _legend(domain: ET.Element, result: Result) -> None:
    """What the integer codes stand for (ParaView shows Information in its panel)."""
    features = result.feature_codes()[1]
    kinds = result.contact_kind_codes()[1]
    text = "feature_code: " + ", ".join(f"{i} {s or '(untagged)'}" for i, s in enumerate(features))
    text += "; -1 untagged. contact_kind: " + ", ".join(f"{i} {s}" for i, s in enumerate(kinds))
    ET.SubElement(domain, "Information", {"Name": "codes", "Value": text})


def _ref(parent: ET.Element, key: str, heavy: dict[str, _Heavy]) -> ET.Element:
    """A reference to the shared item ``key`` (its dimensions repeated: XDMF 2's
    attributes ask for them)."""
    h = heavy[key]
    el = ET.SubElement(
        parent, "DataItem", {"Reference": "XML", "Dimensions": " ".join(map(str, h.shape))}
    )
    el.text = f'/Xdmf/Domain/DataItem[@Name="{key}"]'
    return el


def _uniform(
    parent: ET.Element,
    time: str,
    topology: str,
    cells: int,
    keys: tuple[str, str],
    heavy: dict[str, _Heavy],
) -> ET.Element:
    """One frame's grid: ``keys`` name the shared connectivity and points."""
    grid = ET.SubElement(parent, "Grid", {"Name": parent.get("Name"), "GridType": "Uniform"})
    ET.SubElement(grid, "Time", {"Value": time})
    topo = ET.SubElement(
        grid, "Topology", {"TopologyType": topology, "NumberOfElements": str(cells)}
    )
    _ref(topo, keys[0], heavy)
    geometry = ET.SubElement(grid, "Geometry", {"GeometryType": "XYZ"})
    _ref(geometry, keys[1], heavy)
    return grid


def _attribute(grid: ET.Element, key: str, heavy: dict[str, _Heavy]) -> None:
    """A per-cell field of the frame's grid (the same every frame: a reference)."""
    attr = ET.SubElement(
        grid, "Attribute", {"Name": key, "AttributeType": "Scalar", "Center": "Cell"}
    )
    _ref(attr, key, heavy)


def _slab(grid: ET.Element, frames: _Heavy, k: int, n: int, center: str) -> None:
    """Frame ``k`` of the (time, element) dataset as a hyperslab."""
    attr = ET.SubElement(
        grid, "Attribute", {"Name": "temperature", "AttributeType": "Scalar", "Center": center}
    )
    slab = ET.SubElement(attr, "DataItem", {"ItemType": "HyperSlab", "Dimensions": f"1 {n}"})
    select = ET.SubElement(slab, "DataItem", {"Dimensions": "3 2", "Format": "XML"})
    select.text = f"{k} 0 1 1 1 {n}"
    frames.item(slab)
