"""Time stepping of the network as elements appear (paper, eqs. 8-9).

``run(Problem(...), Observers(...))`` steps what is solved (:class:`Problem`) and tells
who observes it (:class:`Observers`: frame sink, records, progress); the method is
``Problem.params.method`` (:data:`~gcode_dem.stepping.driver.METHODS`). Modules, from the
bottom: :mod:`.events` (schedule, energy balance, plate and fan in time), :mod:`.problem`,
:mod:`.state` (the active network), :mod:`.kernels` (Heun, Euler, TR-BDF2, solvers), the
methods :mod:`.explicit`, :mod:`.multirate` and :mod:`.cooldown`, and :mod:`.driver`.
"""

from __future__ import annotations

from .driver import METHODS, choose_time_step, run
from .events import (
    EVENT_RESOLUTION,
    INSTANT_NAMES,
    EnergyBalance,
    FrameSink,
    Schedule,
    make_schedule,
    plate_temperature,
)
from .problem import Observers, Problem

__all__ = [
    "EVENT_RESOLUTION",
    "INSTANT_NAMES",
    "METHODS",
    "EnergyBalance",
    "FrameSink",
    "Observers",
    "Problem",
    "Schedule",
    "choose_time_step",
    "make_schedule",
    "plate_temperature",
    "run",
]
