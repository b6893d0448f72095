"""Exports read back by readers that are not the writers: VTK's own XDMF and VTU readers,
trimesh for PLY/glTF, a plain parse of the PVD index and the PLY header."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

import gcode_dem as gd

vtk_numpy = pytest.importorskip("vtkmodules.util.numpy_support")
trimesh = pytest.importorskip("trimesh")


@pytest.fixture(scope="module")
def sliced(sliced_result) -> Path:
    return sliced_result


@pytest.fixture(scope="module")
def nc(sliced):
    with gd.open_result(sliced) as ds:
        yield ds.load()


def _xdmf_reader(path: Path):
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline
    from vtkmodules.vtkIOXdmf2 import vtkXdmfReader

    reader = vtkXdmfReader()
    reader.SetFileName(str(path))
    reader.UpdateInformation()
    times = reader.GetOutputInformation(0).Get(vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    return reader, np.array(times)


def _blocks(reader, time: float) -> dict:
    reader.UpdateTimeStep(time)
    out = reader.GetOutputDataObject(0)
    return {
        out.GetMetaData(b).Get(out.NAME()): out.GetBlock(b) for b in range(out.GetNumberOfBlocks())
    }


def _array(data, name: str) -> np.ndarray:
    array = data.GetArray(name)
    assert array is not None, f"no array {name}"
    return vtk_numpy.vtk_to_numpy(array)


def _cell_volumes(grid) -> np.ndarray:
    from vtkmodules.vtkFiltersVerdict import vtkCellSizeFilter

    f = vtkCellSizeFilter()
    f.SetInputData(grid)
    f.SetComputeVolume(True)
    f.Update()
    return vtk_numpy.vtk_to_numpy(f.GetOutput().GetCellData().GetArray("Volume"))


def test_xdmf_read_by_vtk(sliced, nc, tmp_path):
    out = tmp_path / "part.xdmf"
    r = run_cli("export", str(sliced), "-o", str(out))
    assert r.returncode == 0, r.stderr
    reader, times = _xdmf_reader(out)
    np.testing.assert_allclose(times, nc.time.values, rtol=1e-8)  # the slider is the print
    n, m = nc.sizes["element"], nc.sizes["contact"]
    for k in (len(times) // 3, len(times) - 1):  # two frames
        blocks = _blocks(reader, times[k])
        beads, contacts = blocks["beads"], blocks["contacts"]
        assert (beads.GetNumberOfCells(), beads.GetNumberOfPoints()) == (n, 8 * n)
        assert (contacts.GetNumberOfCells(), contacts.GetNumberOfPoints()) == (m, n)
        expect = nc.temperature.values[k]
        np.testing.assert_array_equal(_array(beads.GetCellData(), "temperature"), expect)
        np.testing.assert_array_equal(_array(contacts.GetPointData(), "temperature"), expect)
    cells = beads.GetCellData()
    for name in ("layer", "deposition_time", "time_above_tg", "reheat_peak_temperature"):
        np.testing.assert_array_equal(_array(cells, name), nc[name].values)
    codes = _array(cells, "feature_code")
    names = sorted(set(nc.feature.values.astype(str)))
    np.testing.assert_array_equal(np.array(names)[codes], nc.feature.values.astype(str))
    lines = contacts.GetCellData()
    for name in ("contact_bond_time", "contact_healing"):
        np.testing.assert_array_equal(_array(lines, name), nc[name].values)
    kinds = np.array(["intrafilament", "intralayer", "interlayer"])
    np.testing.assert_array_equal(kinds[_array(lines, "contact_kind")], nc.contact_kind.values)
    ends = vtk_numpy.vtk_to_numpy(contacts.GetCells().GetConnectivityArray()).reshape(-1, 2)
    np.testing.assert_array_equal(ends[:, 0], nc.contact_first.values)
    np.testing.assert_array_equal(ends[:, 1], nc.contact_second.values)
    # the boxes are the beads: positive volumes of length x width x height
    volume = nc.bead_length.values * nc.bead_width.values * nc.bead_height.values
    np.testing.assert_allclose(_cell_volumes(beads), volume, rtol=1e-4)


def test_xdmf_references_the_temperatures(sliced, nc, tmp_path):
    """The temperatures stay in the result: the .h5 beside the XDMF does not hold them,
    and the XDMF points into the result's /temperature; --copy copies them instead."""
    import netCDF4

    paths = gd.export(sliced, tmp_path / "ref.xdmf")
    assert [p.name for p in paths] == ["ref.xdmf", "ref.h5"]
    with netCDF4.Dataset(tmp_path / "ref.h5") as h5:
        assert "temperature" not in h5.variables
    text = (tmp_path / "ref.xdmf").read_text()
    assert f"{Path('..') / sliced.parent.name / sliced.name}:/temperature" in text or (
        f"{sliced.name}:/temperature" in text
    )
    gd.export(sliced, tmp_path / "copy.xdmf", copy=True)
    with netCDF4.Dataset(tmp_path / "copy.h5") as h5:
        assert h5["temperature"].shape == nc.temperature.shape
    reader, times = _xdmf_reader(tmp_path / "copy.xdmf")
    k = len(times) // 2
    beads = _blocks(reader, times[k])["beads"]
    got = _array(beads.GetCellData(), "temperature")  # float32 copy
    np.testing.assert_allclose(got, nc.temperature.values[k], rtol=1e-6)


def test_xdmf_of_a_netcdf3_result_copies(nc, tmp_path):
    """A result that is no HDF5 file (NetCDF-3) cannot be pointed into: copied."""
    path = tmp_path / "classic.nc"
    nc.drop_vars(["feature"]).to_netcdf(path, format="NETCDF3_64BIT")
    gd.export(path, tmp_path / "classic.xdmf", every=7)
    reader, times = _xdmf_reader(tmp_path / "classic.xdmf")
    np.testing.assert_allclose(times, nc.time.values[::7], rtol=1e-8)
    beads = _blocks(reader, times[-1])["beads"]
    got = _array(beads.GetCellData(), "temperature")
    np.testing.assert_allclose(got, nc.temperature.values[::7][-1], rtol=1e-6)


def test_pvd_collection(sliced, nc, tmp_path):
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

    out = tmp_path / "series.pvd"
    r = run_cli("export", str(sliced), "-o", str(out), "--every", "50")
    assert r.returncode == 0, r.stderr
    sets = ET.parse(out).getroot().find("Collection").findall("DataSet")
    frames = np.arange(0, nc.sizes["time"], 50)
    np.testing.assert_allclose([float(d.get("timestep")) for d in sets], nc.time.values[frames])
    for d, k in list(zip(sets, frames, strict=True))[1::3]:
        reader = vtkXMLUnstructuredGridReader()
        reader.SetFileName(str(tmp_path / d.get("file")))
        reader.Update()
        grid = reader.GetOutput()
        assert grid.GetNumberOfCells() == nc.sizes["element"]
        got = _array(grid.GetCellData(), "temperature")
        np.testing.assert_array_equal(got, nc.temperature.values[k])
    # a second export replaces its own frames; a folder of other files is not touched
    assert run_cli("export", str(sliced), "-o", str(out), "--every", "400").returncode == 0
    assert len(list((tmp_path / "series").iterdir())) == len(range(0, nc.sizes["time"], 400))
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    r = run_cli("export", str(sliced), "-o", str(tmp_path / "mine.pvd"))
    assert r.returncode == 2 and "not replacing" in r.stderr
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"
    assert not (tmp_path / "mine.pvd").exists()


def test_vtu_one_frame(sliced, nc, tmp_path):
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

    t = float(nc.attrs["print_end_time"]) / 2
    out = tmp_path / "half.vtu"
    assert run_cli("export", str(sliced), "-o", str(out), "--time", str(t)).returncode == 0
    reader = vtkXMLUnstructuredGridReader()
    reader.SetFileName(str(out))
    reader.Update()
    k = int(np.argmin(np.abs(nc.time.values - t)))
    got = _array(reader.GetOutput().GetCellData(), "temperature")
    np.testing.assert_array_equal(got, nc.temperature.values[k])


def _ply_comments(path: Path) -> dict[str, str]:
    head = path.read_bytes().split(b"end_header")[0].decode()
    pairs = [
        ln.split(maxsplit=3)[2:] for ln in head.splitlines() if ln.startswith("comment gcode-dem")
    ]
    return {k: v for k, v in pairs}


def test_ply_mesh_coloured_by_temperature(sliced, nc, tmp_path):
    out = tmp_path / "t.ply"
    r = run_cli("export", str(sliced), "-o", str(out), "--quantity", "temperature")
    assert r.returncode == 0, r.stderr
    mesh = trimesh.load(out, process=False)
    n = nc.sizes["element"]
    assert (len(mesh.vertices), len(mesh.faces)) == (8 * n, 12 * n)
    assert mesh.is_winding_consistent
    meta = _ply_comments(out)
    k = int(np.argmin(np.abs(nc.time.values - nc.attrs["print_end_time"])))  # the default
    frame = nc.temperature.values[k]
    assert meta["quantity"] == "temperature" and meta["units"] == "K"
    assert float(meta["range_min"]) == pytest.approx(np.nanmin(frame))
    assert float(meta["range_max"]) == pytest.approx(np.nanmax(frame))
    assert float(meta["time_s"]) == pytest.approx(nc.time.values[k])
    values = mesh.metadata["_ply_raw"]["vertex"]["data"]["temperature"]
    np.testing.assert_allclose(values[::8], frame, rtol=1e-6)  # float32 per vertex
    # colours follow the values: the hottest bead has the map's top colour
    from matplotlib import colormaps

    rgba = mesh.visual.vertex_colors[::8]
    top = (np.array(colormaps["inferno"](1.0)) * 255).round()
    np.testing.assert_array_equal(rgba[np.nanargmax(frame)], top)
    assert len(np.unique(rgba, axis=0)) > 50


def test_glb_healing_and_points(sliced, nc, tmp_path):
    out = tmp_path / "heal.glb"
    r = run_cli("export", str(sliced), "-o", str(out), "--quantity", "healing")
    assert r.returncode == 0, r.stderr
    scene = trimesh.load(out)
    healing = nc.contact_healing.values
    assert scene.metadata["quantity"] == "healing"
    assert scene.metadata["range_min"] == pytest.approx(np.nanmin(healing))
    (mesh,) = scene.geometry.values()
    assert len(mesh.vertices) == 8 * nc.sizes["element"]
    out = tmp_path / "pts.glb"
    r = run_cli("export", str(sliced), "-o", str(out), "--quantity", "time_above_tg", "--points")
    assert r.returncode == 0, r.stderr
    scene = trimesh.load(out)
    (cloud,) = scene.geometry.values()
    assert isinstance(cloud, trimesh.PointCloud) and len(cloud.vertices) == nc.sizes["element"]
    np.testing.assert_allclose(
        np.sort(cloud.vertices[:, 2]), np.sort(nc.z.values), rtol=1e-6
    )  # (glTF keeps metres)
    assert scene.metadata["range_max"] == pytest.approx(nc.time_above_tg.max())


def test_weakest_contact_per_element(sliced, nc):
    from gcode_dem.export import QUANTITIES, Result

    with Result(sliced) as r:
        per_element = r.element_values(QUANTITIES["healing"])
    first, second = nc.contact_first.values, nc.contact_second.values
    healing = nc.contact_healing.values
    for e in (0, 500, nc.sizes["element"] - 1):
        mine = (first == e) | (second == e)
        assert per_element[e] == pytest.approx(np.nanmin(healing[mine]))


def test_older_result_drawn_as_cubes(nc, tmp_path):
    """A result written before beads were recorded: cubes of the layer height."""
    path = tmp_path / "old.nc"
    drop = [v for v in nc.variables if v.startswith(("bead_", "direction_"))]
    nc.drop_vars(drop).to_netcdf(path)
    gd.export(path, tmp_path / "old.ply", points=False)
    mesh = trimesh.load(tmp_path / "old.ply", process=False)
    h = nc.attrs["layer_height"]
    np.testing.assert_allclose(np.ptp(mesh.vertices[:8], axis=0), [h, h, h], rtol=1e-5)


BAD = [
    (["export", "{txt}", "-o", "{out}/a.xdmf"], "not a gcode-dem NetCDF result"),
    (["export", "{other}", "-o", "{out}/a.xdmf"], "not a gcode-dem result"),
    (["export", "{out}/missing.nc", "-o", "{out}/a.xdmf"], "no such result file"),
    (["export", "{res}", "-o", "{out}/a.ply", "--quantity", "viscosity"], "unknown quantity"),
    (["export", "{res}", "-o", "{out}/a.ply", "--time", "1e6"], "outside the run's frames"),
    (["export", "{res}", "-o", "{out}/a.vtu", "--time", "-50"], "outside the run's frames"),
    (["export", "{res}", "-o", "{out}/a.stl"], "unknown export format"),
    (["export", "{res}", "-o", "{out}/a.xdmf", "--quantity", "healing"], "does not apply"),
    (["export", "{res}", "-o", "{out}/a.xdmf", "--every", "0"], "--every"),
    (["export", "{res}", "-o", "{txt}/a.xdmf"], "does not exist"),
    (["view", "{res}", "-o", "{out}/a.png"], ".html"),
    (["view", "{res}", "-o", "{txt}/a.html"], "does not exist"),
    (["view", "{other}", "-o", "{out}/a.html"], "not a gcode-dem result"),
    (["view", "{res}", "-o", "{out}/a.html", "--max-points", "0"], "max_points"),
]


@pytest.mark.parametrize(("words", "message"), BAD, ids=[" ".join(w[:1] + w[3:]) for w, _ in BAD])
def test_bad_input_one_line_nothing_left(sliced, tmp_path, words, message):
    import netCDF4

    txt = tmp_path / "notes.txt"
    txt.write_text("not a result")
    other = tmp_path / "other.nc"
    with netCDF4.Dataset(other, "w") as d:
        d.createDimension("a", 3)
        d.createVariable("v", "f8", ("a",))[:] = 1.0
    out = tmp_path / "out"
    out.mkdir()
    args = [w.format(txt=txt, other=other, out=out, res=sliced) for w in words]
    r = run_cli(*args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gcode-dem: error:") and message in lines[0]
    assert "Traceback" not in r.stderr
    assert list(out.iterdir()) == []  # nothing left behind, not even a temporary file


def test_ply_at_another_frame(sliced, nc, tmp_path):
    t = float(nc.time.values[len(nc.time) // 4])
    out = tmp_path / "early.ply"
    assert run_cli("export", str(sliced), "-o", str(out), "--time", str(t)).returncode == 0
    values = trimesh.load(out, process=False).metadata["_ply_raw"]["vertex"]["data"]
    frame = nc.temperature.values[len(nc.time) // 4]
    np.testing.assert_allclose(values["temperature"][::8], frame, rtol=1e-6)  # NaN: not laid
    assert float(_ply_comments(out)["time_s"]) == pytest.approx(t)


def test_partial_result_exported(tmp_path, monkeypatch):
    """A run that died after a checkpoint: its frames so far are exported (copied, as
    they are a raw file), and the CLI and the page say the result is partial."""
    from test_checkpoint import Crash, crash_after_checkpoint

    out = tmp_path / "r.nc"
    params = gd.Parameters(checkpoint_interval=1e6)
    with monkeypatch.context() as m:
        crash_after_checkpoint(m, 20.0, 25.0)
        with pytest.raises(Crash):
            gd.simulate(gd.rectangle(3, 10, 10), params, output=out)
    with gd.open_result(out) as part:
        part = part.load()
    r = run_cli("export", str(out), "-o", str(tmp_path / "p.xdmf"))
    assert r.returncode == 0 and "partial result" in r.stderr
    reader, times = _xdmf_reader(tmp_path / "p.xdmf")
    np.testing.assert_allclose(times, part.time.values, rtol=1e-8)
    beads = _blocks(reader, times[-1])["beads"]
    got = _array(beads.GetCellData(), "temperature")
    np.testing.assert_allclose(got, part.temperature.values[-1], rtol=1e-6)
    r = run_cli("view", str(out), "-o", str(tmp_path / "p.html"))
    assert r.returncode == 0 and "partial result" in (tmp_path / "p.html").read_text()
