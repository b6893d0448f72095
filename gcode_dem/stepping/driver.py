"""Stepping a problem: pick the method, run the print, then the implicit cooldown.

Every method is an object called as ``method(problem, observers, state)``; it returns a
:class:`Stepper`, whose ``run()`` steps ``state`` from the first deposition and either
reaches the end (returns None) or hands over to
:class:`~gcode_dem.stepping.cooldown.Cooldown` (returns a
:class:`~gcode_dem.stepping.explicit.Handover`). A new integrator is one more entry in
:data:`METHODS`. A :class:`Run` can be snapshotted at the steppers' safe points and
resumed from the snapshot to the same result.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..errors import ParameterError
from ..network import Network
from ..parameters import Parameters
from .cooldown import Cooldown
from .events import EnergyBalance
from .explicit import Explicit, Handover
from .multirate import Multirate
from .problem import Observers, Problem
from .state import State


class Stepper(Protocol):
    """One run of a method: steps its state, and says where it is at a safe point."""

    def run(self) -> Handover | None: ...

    def snapshot(self) -> dict:
        """Where the run is (at a safe point: ``Observers.safe_point``), for
        :meth:`restore`; the state and records are snapshotted apart."""

    def restore(self, snapshot: dict) -> None: ...


@dataclass(frozen=True)
class Method:
    """A stepping method and the fraction of the stability limit its default step is."""

    run: Callable[[Problem, Observers, State], Stepper]
    stability_fraction: float
    #: used instead when the network radiates (the method is linear only)
    with_radiation: str | None = None


#: ``Parameters.method`` -> method. "euler": forward Euler throughout (the paper's, the
#: reference; a fifth of the limit). "euler+trbdf2": Euler while printing and 3 s more, then
#: the implicit cooldown (a fortieth: then within 0.25 K of a 0.5 ms run on the paper's
#: parts). "heun+trbdf2": the same with Heun's second-order steps (a tenth). "rk3+trbdf2":
#: the same with third-order Runge-Kutta steps (a fourth: closer to the fine run than
#: Heun's at a tenth, three flux evaluations a step against Heun's two; Heun's with
#: property tables or radiation). "multirate": Heun's steps for the newest elements,
#: TR-BDF2 for the rest (a fifth: its error is the fast-slow coupling's, the same at a
#: tenth, docs/performance.md).
METHODS: dict[str, Method] = {
    "euler": Method(Explicit("euler", implicit_cooldown=False), 5.0),
    "euler+trbdf2": Method(Explicit("euler", implicit_cooldown=True), 40.0),
    "heun+trbdf2": Method(Explicit("heun", implicit_cooldown=True), 10.0),
    "rk3+trbdf2": Method(Explicit("rk3", implicit_cooldown=True), 4.0, "heun+trbdf2"),
    "multirate": Method(Multirate(), 5.0, with_radiation="heun+trbdf2"),
}
#: With a property table the Euler methods step at most this fraction of the limit.
ENTHALPY_STABILITY_FRACTION = 40.0


def resolve_method(params: Parameters, n: int, intervals: np.ndarray | None = None) -> str:
    """``params.method`` made definite for a part of ``n`` elements: ``"auto"`` is
    ``"multirate"`` from ``multirate_min_elements`` on; below it, of the explicit methods
    that meet the bound at their steps, the one with fewer flux evaluations over the
    deposition ``intervals``, in units of the stability limit (the third-order one by
    default and on a tie: it is the closer to the fine run)."""
    if params.method != "auto":
        return params.method
    if n >= params.multirate_min_elements:
        return "multirate"
    if intervals is None or not len(intervals):
        return "rk3+trbdf2"

    def evaluations(name: str, stages: int) -> float:
        steps = np.ceil(intervals * METHODS[name].stability_fraction * (1 - 1e-12))
        return stages * float(steps.sum())

    rk3, heun = evaluations("rk3+trbdf2", 3), evaluations("heun+trbdf2", 2)
    return "rk3+trbdf2" if rk3 <= heun else "heun+trbdf2"


def method_name(problem: Problem) -> str:
    """The name of the method that steps ``problem`` (a linear-only one gives way to its
    ``with_radiation`` when the part radiates)."""
    name = resolve_method(problem.params, problem.n)
    fallback = METHODS[name].with_radiation
    return fallback if fallback is not None and problem.nonlinear else name


def method_of(problem: Problem) -> Method:
    """The method that steps ``problem``."""
    return METHODS[method_name(problem)]


class Run:
    """One run of ``problem``: the method's stepper, then the implicit cooldown.

    :meth:`snapshot` (called from ``observers.safe_point``) returns what the run needs to
    go on (state, stepper, phase; the records are the observers'); ``Run(problem,
    observers, snapshot)`` goes on from it, to the same result as a run not interrupted.
    """

    def __init__(self, problem: Problem, observers: Observers, snapshot: dict | None = None):
        self.problem, self.observers = problem, observers
        self.state = State(problem)
        self.stepper = method_of(problem).run(problem, observers, self.state)
        self.cooldown: Cooldown | None = None
        if snapshot is not None:
            self.state.restore(snapshot["state"])
            if snapshot["phase"] == "cooldown":
                self.cooldown = Cooldown(problem, observers, self.state)
                self.cooldown.restore(snapshot["stepper"])
            else:
                self.stepper.restore(snapshot["stepper"])

    def snapshot(self) -> dict:
        """See the class docstring (copies: the run may go on)."""
        import copy

        current = self.cooldown if self.cooldown is not None else self.stepper
        return {
            "phase": "cooldown" if self.cooldown is not None else "print",
            "state": self.state.snapshot(),
            "stepper": copy.deepcopy(current.snapshot()),
        }

    def run(self) -> tuple[EnergyBalance, int]:
        """Step to ``schedule.end``; returns the energy balance (tracked with the very
        fluxes of each step, so it closes to round-off) and the number of steps taken."""
        from threadpoolctl import threadpool_limits

        from . import heap

        # BLAS on one thread: its dot products over the slow set (> 10,000 elements) went to
        # both cores and the idle thread spun, a third of the CPU time for nothing, and the
        # frames' writer thread needs that core (docs/performance.md); a big part's
        # temporaries on a heap that is not given back between steps (heap.py)
        big = self.problem.n >= self.problem.params.compiled_min_elements
        with threadpool_limits(limits=1, user_api="blas"), heap.held(big):
            return self._run()

    def _run(self) -> tuple[EnergyBalance, int]:
        if self.cooldown is None:
            handover = self.stepper.run()
            if handover is not None:
                self.cooldown = Cooldown(self.problem, self.observers, self.state)
                self.cooldown.start(handover.time, handover.first_step)
        if self.cooldown is not None:
            self.cooldown.run()
        return self.state.energy(), self.state.steps


def run(problem: Problem, observers: Observers) -> tuple[EnergyBalance, int]:
    """Step ``problem`` from the first deposition to ``schedule.end`` (see :class:`Run`)."""
    return Run(problem, observers).run()


def choose_time_step(
    network: Network, nominal_interval: float, limit: float, params: Parameters
) -> float:
    """The largest step the stepper may take, s, on ``network`` of stability limit
    ``limit``, s (:meth:`Network.stability_limit` at the hottest deposition).

    ``params.time_step`` if set (refused above the stability limit), else the method's
    fraction of the stability limit (at the limit itself the fastest mode would flip sign
    every step; at a fifth its Euler factor stays above 0.6), for ``"euler"`` (the
    paper's) at most the nominal deposition interval. (Steps stop at every deposition
    anyway; capped at the median interval, every interval a little longer took two.)
    """
    if params.time_step is not None:
        if params.time_step > limit:
            raise ParameterError(
                "time_step",
                f"{params.time_step:g} s is above the forward-Euler stability limit "
                f"{limit:.4g} s of this part",
            )
        return float(params.time_step)
    method = METHODS.get(params.method)
    if method is not None and method.with_radiation and (network.nonlinear or params.radiation):
        method = METHODS[method.with_radiation]  # (what steps such a part: method_name)
    fraction = method.stability_fraction if method is not None else 40.0
    if network.nonlinear and params.method in ("euler", "euler+trbdf2"):
        # stepped by Euler throughout (first order): a fortieth of the limit keeps it
        # within 0.25 K of a fine run (1.07 K at a tenth; tests/test_enthalpy.py)
        fraction = max(fraction, ENTHALPY_STABILITY_FRACTION)
    if params.method == "euler":
        return float(min(nominal_interval, limit / fraction))
    return float(limit / fraction)
