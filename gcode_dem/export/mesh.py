"""Coloured meshes and point clouds through trimesh: ``.ply``, ``.glb`` (and ``.gltf``).

Each element becomes the box of its bead (12 triangles) coloured by one quantity, or
with ``points=True`` a point at its centre. Colours come from matplotlib's ``inferno``
map over the finite values' range; NaN (not yet deposited, no contacts) is grey. The
colour bar (quantity, units, range, map, frame time) travels in the file: a glTF file's
scene ``extras``, a PLY file's header comments ``comment gcode-dem KEY VALUE``; a PLY mesh
(not a point cloud: trimesh's have no vertex properties) also carries the values as a
vertex property named after the quantity.
Coordinates are in metres (glTF's unit).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_path
from ..errors import GcodeDemError, OutputError
from .result import BOX_TRIANGLES, Result, describe, quantity

NAN_RGBA = (128, 128, 128, 255)


def _trimesh():
    try:
        import trimesh
    except ImportError:
        raise GcodeDemError("PLY/GLB export needs trimesh: pip install 'gcode-dem[view]'") from None
    return trimesh


def colours(values: np.ndarray, lo: float, hi: float, cmap: str = "inferno") -> np.ndarray:
    """RGBA uint8 of ``values`` on ``cmap`` over [lo, hi]; NaN grey."""
    try:
        from matplotlib import colormaps
    except ImportError:
        raise GcodeDemError("colouring needs matplotlib: pip install 'gcode-dem[view]'") from None
    span = hi - lo if hi > lo else 1.0
    scaled = np.clip((values - lo) / span, 0.0, 1.0)
    rgba = (colormaps[cmap](np.nan_to_num(scaled)) * 255).round().astype(np.uint8)
    rgba[~np.isfinite(values)] = NAN_RGBA
    return rgba


def write_mesh(
    result: Result,
    output: Path,
    *,
    quantity_name: str = "temperature",
    time: float | None = None,
    points: bool = False,
) -> list[Path]:
    """Write ``output`` (.ply, .glb or .gltf) coloured by ``quantity_name``."""
    trimesh = _trimesh()
    q = quantity(quantity_name)
    frame = result.frame_index(time) if q.per == "frame" else None
    if time is not None and q.per != "frame":
        raise GcodeDemError(f"--time goes with temperature, not with {q.name} (not per frame)")
    values = result.element_values(q, frame)
    meta = describe(result, q, values, frame)
    rgba = colours(values, meta["range_min"], meta["range_max"], meta["colormap"])
    if points:
        geometry = trimesh.PointCloud(result.centres, colors=rgba)
        per_vertex = values
    else:
        n = result.n_elements
        faces = (BOX_TRIANGLES[None, :, :] + 8 * np.arange(n)[:, None, None]).reshape(-1, 3)
        per_vertex = np.repeat(values, 8)
        geometry = trimesh.Trimesh(
            result.bead_corners().reshape(-1, 3),
            faces,
            vertex_colors=np.repeat(rgba, 8, axis=0),
            process=False,
        )
    meta.update({"length_units": "m", "elements": result.n_elements, "points": int(points)})
    suffix = output.suffix.lower()
    with atomic_path(output) as tmp:
        if suffix == ".ply":
            data = _ply(geometry, q.name, per_vertex, meta, points)
        else:
            scene = trimesh.Scene(geometry)
            scene.metadata.update(meta)
            data = scene.export(file_type="glb" if suffix == ".glb" else "gltf")
            if isinstance(data, dict):  # .gltf: trimesh gives file name -> bytes
                data = _embedded_gltf(data)
        try:
            tmp.write_bytes(data)
        except OSError as exc:
            raise OutputError(f"{output}: cannot write ({exc.strerror or exc})") from None
    return [output]


def _ply(geometry: Any, name: str, values: np.ndarray, meta: dict, points: bool) -> bytes:
    """Binary PLY with the values as a vertex property and the colour bar in comments."""
    from trimesh.exchange.ply import export_ply

    if points:
        data = geometry.export(file_type="ply")
    else:
        geometry.vertex_attributes[name] = values.astype(np.float32)
        data = export_ply(geometry, encoding="binary", include_attributes=True)
    head, sep, body = data.partition(b"end_header\n")
    lines = head.split(b"\n")
    comments = [f"comment gcode-dem {k} {v}".encode() for k, v in meta.items()]
    # after "ply" and "format ...": comments may stand anywhere in the header
    return b"\n".join([*lines[:2], *comments, *lines[2:]]) + sep + body


def _embedded_gltf(files: dict[str, bytes]) -> bytes:
    """One ``.gltf`` with its buffers inlined as data URIs (nothing beside it)."""
    import base64
    import json

    tree = json.loads(files["model.gltf"])
    for buffer in tree.get("buffers", []):
        uri = buffer.get("uri")
        if uri and uri in files:
            buffer["uri"] = "data:application/octet-stream;base64," + base64.b64encode(
                files[uri]
            ).decode("ascii")
    return json.dumps(tree).encode()
