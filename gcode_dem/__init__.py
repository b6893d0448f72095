"""gcode-dem: thermal history of FDM prints by the discrete element method.

>>> import gcode_dem as gd
>>> ds = gd.simulate(gd.rectangle(layers=6, rows=25, columns=10))  # doctest: +SKIP
"""

from __future__ import annotations

from ._version import __version__
from .bonds import bond_summary, reptation_time  # noqa: E402
from .calibration import calibrate  # noqa: E402
from .dataset import open_result, save  # noqa: E402
from .errors import GcodeDemError, OutputError, ParameterError  # noqa: E402
from .export import export  # noqa: E402
from .gcode import GcodeError, read_gcode  # noqa: E402
from .optimize import optimize  # noqa: E402
from .parameters import Parameters  # noqa: E402
from .simulation import build_model, run_model, simulate  # noqa: E402
from .sweep import sweep  # noqa: E402
from .toolpath import PAPER_DATASETS, Toolpath, paper_dataset, rectangle, write_gcode  # noqa: E402
from .view import view  # noqa: E402

__all__ = [
    "PAPER_DATASETS",
    "GcodeDemError",
    "GcodeError",
    "OutputError",
    "ParameterError",
    "Parameters",
    "Toolpath",
    "__version__",
    "bond_summary",
    "build_model",
    "calibrate",
    "export",
    "open_result",
    "optimize",
    "paper_dataset",
    "read_gcode",
    "rectangle",
    "reptation_time",
    "run_model",
    "save",
    "simulate",
    "sweep",
    "view",
    "write_gcode",
]
