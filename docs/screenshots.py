"""The README's pictures, made from a real result: the HTML page in headless chromium
and the XDMF export rendered by VTK off screen (as ParaView draws it: beads coloured by
temperature, a clip through the part). Run by ``make screenshots``.

usage: python docs/screenshots.py [RESULT.nc]   (default: simulates the Prusa sample)
"""

from __future__ import annotations

import io
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import gcode_dem as gd

ROOT = Path(__file__).resolve().parents[1]
IMAGES = ROOT / "docs" / "images"
SAMPLE = ROOT / "samples" / "prusa_box4x10x2.4_lh0.4_abs_rect100.gcode"


def page_screenshot(result: Path, work: Path, out: Path) -> None:
    from PIL import Image
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    page = work / "part.html"
    gd.view(result, page)
    options = webdriver.ChromeOptions()
    options.binary_location = "/usr/bin/chromium"
    for flag in ("--headless=new", "--no-sandbox", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", "--disable-background-networking",
                 "--window-size=1400,1000"):  # fmt: skip
        options.add_argument(flag)
    driver = webdriver.Chrome(options=options, service=Service("/usr/bin/chromedriver"))
    try:
        driver.get(page.as_uri())
        time.sleep(4)
        Image.open(io.BytesIO(driver.get_screenshot_as_png())).convert("RGB").save(out)
    finally:
        driver.quit()


def paraview_like(result: Path, work: Path, out: Path) -> None:
    """The XDMF export read by VTK's reader, clipped through the middle, coloured by
    temperature at the end of printing, rendered off screen."""
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401 - the render window's backend
    from vtkmodules.vtkCommonDataModel import vtkPlane
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline
    from vtkmodules.vtkFiltersCore import vtkThreshold
    from vtkmodules.vtkFiltersGeneral import vtkTableBasedClipDataSet
    from vtkmodules.vtkIOImage import vtkPNGWriter
    from vtkmodules.vtkIOXdmf2 import vtkXdmfReader
    from vtkmodules.vtkRenderingAnnotation import vtkScalarBarActor
    from vtkmodules.vtkRenderingCore import (
        vtkActor,
        vtkDataSetMapper,
        vtkRenderer,
        vtkRenderWindow,
        vtkWindowToImageFilter,
    )

    xdmf = work / "part.xdmf"
    gd.export(result, xdmf)
    with gd.open_result(result) as ds:
        t_end = float(ds.attrs["print_end_time"])
        x_mid = float(ds.x.mean())
    reader = vtkXdmfReader()
    reader.SetFileName(str(xdmf))
    reader.UpdateInformation()
    times = np.array(
        reader.GetOutputInformation(0).Get(vtkStreamingDemandDrivenPipeline.TIME_STEPS())
    )
    reader.UpdateTimeStep(float(times[np.argmin(np.abs(times - t_end))]))
    beads = reader.GetOutputDataObject(0).GetBlock(0)
    printed = vtkThreshold()  # NaN (not yet printed) fails every threshold
    printed.SetInputData(beads)
    printed.SetInputArrayToProcess(0, 0, 0, 1, "temperature")
    printed.SetLowerThreshold(0.0)
    printed.SetUpperThreshold(1e4)
    clip = vtkTableBasedClipDataSet()
    clip.SetInputConnection(printed.GetOutputPort())
    plane = vtkPlane()
    plane.SetOrigin(x_mid, 0, 0)
    plane.SetNormal(-1, 0, 0)
    clip.SetClipFunction(plane)
    clip.Update()
    lo, hi = clip.GetOutput().GetCellData().GetArray("temperature").GetRange()
    mapper = vtkDataSetMapper()
    mapper.SetInputConnection(clip.GetOutputPort())
    mapper.SetScalarModeToUseCellFieldData()
    mapper.SelectColorArray("temperature")
    mapper.SetScalarRange(lo, hi)
    lut = mapper.GetLookupTable()
    lut.SetHueRange(0.667, 0.0)
    lut.Build()
    actor = vtkActor()
    actor.SetMapper(mapper)
    actor.GetProperty().EdgeVisibilityOn()
    actor.GetProperty().SetEdgeColor(0.2, 0.2, 0.2)
    bar = vtkScalarBarActor()
    bar.SetLookupTable(lut)
    bar.SetTitle("temperature (K)")
    bar.SetNumberOfLabels(5)
    bar.SetLabelFormat("%.0f")
    bar.SetWidth(0.08)
    bar.SetHeight(0.6)
    renderer = vtkRenderer()
    renderer.AddActor(actor)
    renderer.AddViewProp(bar)
    renderer.SetBackground(0.32, 0.34, 0.43)  # ParaView's
    b = clip.GetOutput().GetBounds()
    centre = np.array([(b[0] + b[1]) / 2, (b[2] + b[3]) / 2, (b[4] + b[5]) / 2])
    size = max(b[1] - b[0], b[3] - b[2])
    camera = renderer.GetActiveCamera()
    camera.SetFocalPoint(*centre)
    camera.SetPosition(*(centre + size * np.array([1.1, -0.9, 0.8])))  # onto the cut face
    camera.SetViewUp(0, 0, 1)
    renderer.ResetCamera()
    camera.Zoom(1.5)
    window = vtkRenderWindow()
    window.SetOffScreenRendering(True)
    window.AddRenderer(renderer)
    window.SetSize(1200, 800)
    window.Render()
    grab = vtkWindowToImageFilter()
    grab.SetInput(window)
    grab.Update()
    writer = vtkPNGWriter()
    writer.SetFileName(str(out))
    writer.SetInputConnection(grab.GetOutputPort())
    writer.Write()


def main(argv: list[str]) -> int:
    IMAGES.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        result = Path(argv[0]) if argv else work / "box.nc"
        if not argv:
            gd.simulate(SAMPLE, output=result).close()
        page_screenshot(result, work, IMAGES / "view.png")
        paraview_like(result, work, IMAGES / "xdmf_vtk.png")
    print(f"wrote {IMAGES / 'view.png'}, {IMAGES / 'xdmf_vtk.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
