"""Shared fixtures and paths: the samples, the real slicer corpus beside the clone
(../shared/gcode, or $GCODE_DEM_CORPUS), the paper's results, the CLI run in-process."""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import gcode_dem as gd

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"
CORPUS = Path(os.environ.get("GCODE_DEM_CORPUS", ROOT.parent / "shared" / "gcode"))
CORPUS_FILES = sorted(CORPUS.glob("*.gcode")) if CORPUS.is_dir() else []
PRUSA_BOX = SAMPLES / "prusa_box4x10x2.4_lh0.4_abs_rect100.gcode"
CURA_BOX = SAMPLES / "cura_box4x10x2.4_lh0.4_rel_lines100.gcode"
BAMBU_FAN = SAMPLES / "bambustudio1.9.7_printsim_square_ring_plate_1.gcode"


@dataclass
class CliResult:
    returncode: int
    stdout: str
    stderr: str


def run_cli(*args: str) -> CliResult:
    """``gcode-dem ARGS`` in this process (``cli.main``): exit status and what it printed."""
    from gcode_dem import cli

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main([str(a) for a in args])
        except SystemExit as exc:  # argparse's own exits (--version, usage errors)
            code = exc.code if isinstance(exc.code, int) else 2
    return CliResult(code, out.getvalue(), err.getvalue())


def run_entry_point(*args: str) -> subprocess.CompletedProcess:
    """``python -m gcode_dem ARGS`` in a fresh interpreter (the installed entry point)."""
    return subprocess.run(
        [sys.executable, "-m", "gcode_dem", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture(scope="session")
def paper_results():
    """The paper's three datasets simulated once with the default parameters."""
    return {d: gd.simulate(gd.paper_dataset(d)) for d in (1, 2, 3)}


def frame_at(ds, t):
    """Temperatures (n,) of the frame saved exactly at ``t``."""
    k = int(np.argmin(np.abs(ds.time.values - t)))
    assert abs(ds.time.values[k] - t) < 1e-9, f"no frame at t = {t}"
    return ds.temperature.values[k]


def instant(ds, name):
    names = ds.attrs["instant_names"].split("; ")
    return float(np.atleast_1d(ds.attrs["instant_times"])[names.index(name)])


@pytest.fixture(scope="session")
def sliced_result(tmp_path_factory) -> Path:
    """A sliced part saved with features, bonds and every result field (1,656 elements,
    60 s of cooling)."""
    import dataclasses

    path = tmp_path_factory.mktemp("sliced") / "box.nc"
    params = dataclasses.replace(gd.Parameters(), cooldown=60.0)
    gd.simulate(PRUSA_BOX, params, output=path).close()
    return path
