"""The two objects a stepping method takes: what is solved, and who observes it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from ..network import Network
from ..parameters import Parameters
from .events import FrameSink, Schedule, hard_times, plate_temperature_at

if TYPE_CHECKING:
    from ..records import ElementRecord


@dataclass(frozen=True, eq=False)
class Problem:
    """What is solved: the network, when and how hot each element arrives, the schedule,
    the parameters and the largest explicit step.

    Attributes
    ----------
    deposition_time : ndarray, shape (n,)
        Sorted, s from the first deposition.
    deposition_temperature : ndarray, shape (n,)
        K.
    time_step : float
        Largest explicit step, s (:func:`gcode_dem.stepping.choose_time_step`).
    convection : (times, coefficients), optional
        Piecewise-constant convection coefficient, W/(m^2 K), from each time (s from the
        first deposition) on, e.g. a part fan switching; default: the network's own.
    """

    network: Network
    deposition_time: np.ndarray
    deposition_temperature: np.ndarray
    schedule: Schedule
    params: Parameters
    time_step: float
    convection: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def n(self) -> int:
        return self.network.n

    @property
    def radiation(self) -> bool:
        return bool(np.any(self.network.face_radiation > 0))

    @property
    def nonlinear(self) -> bool:
        """Radiation or a temperature-dependent property: explicit steps to the end."""
        return self.radiation or self.network.nonlinear

    def plate(self, t: float) -> float:
        """Plate temperature at ``t``, K."""
        return plate_temperature_at(float(t), self.schedule.print_end, self.params)

    @cached_property
    def hard_times(self) -> np.ndarray:
        """See :func:`gcode_dem.stepping.events.hard_times`."""
        return hard_times(self.schedule, self.params, self.convection)

    @cached_property
    def stability_limit(self) -> float:
        """The forward-Euler stability limit of the part, s (what scales its time steps)."""
        return self.network.stability_limit(float(self.deposition_temperature.max(initial=0.0)))

    @cached_property
    def conductance_matrix(self):  # noqa: ANN201 - scipy.sparse.csr_array
        return self.network.conductance_matrix()


@dataclass
class Observers:
    """Who watches a run: the frame sink, the records followed at every step, progress.

    Attributes
    ----------
    sink : FrameSink
        Gets every frame of ``schedule.output_times``.
    record : ElementRecord, optional
        Filled with each element's time above Tg, last crossing below it and reheat peak
        (and, through it, the contacts' bond records).
    progress : callable, optional
        Called with the simulated time after each event.
    macro_step : callable, optional
        Method ``"multirate"`` calls it with (fast-set size, deposited elements) at each
        macro step.
    safe_point : callable, optional
        Called with the simulated time wherever the run can be snapshotted and resumed
        (:meth:`gcode_dem.stepping.driver.Run.snapshot`): before each event, macro step or
        cooldown step. It may take a snapshot, and raise to stop the run.
    """

    sink: FrameSink
    record: ElementRecord | None = None
    progress: Callable[[float], None] | None = None
    macro_step: Callable[[int, int], None] | None = None
    safe_point: Callable[[float], None] | None = None
