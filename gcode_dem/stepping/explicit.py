"""Explicit methods: ``"euler"``, ``"euler+trbdf2"``, ``"heun+trbdf2"`` and ``"rk3+trbdf2"``.

Between events (depositions, saved frames, the plate reaching ambient, fan changes, the
end) the time is cut into equal steps no longer than the problem's ``time_step``, so every
event lands exactly. Only the deposited prefix of the rows is computed.

``"euler"`` takes forward-Euler steps throughout, as the paper (after the last deposition
each step is one sparse product ``T <- A T + b(t)`` on an augmented state that carries the
energy accounts). ``"rk3+trbdf2"``, ``"heun+trbdf2"`` and ``"euler+trbdf2"`` take
third-order Runge-Kutta, Heun's or Euler's steps while printing and for
:data:`EXPLICIT_COOLDOWN` seconds more, then hand over to the implicit cooldown
(:mod:`gcode_dem.stepping.cooldown`). With radiation (not linear) every step is explicit
Euler's, to the end.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..records import ElementRecord
from .events import EVENT_RESOLUTION, merge_times, plate_temperature
from .kernels import (
    NUMPY_LOOPS,
    ImplicitLoops,
    Operator,
    augmented_step_matrix,
    conduction_adder,
    euler_steps,
    heun_steps,
    heun_steps_tabled,
    product_adder,
    rk3_steps,
)
from .problem import Observers, Problem
from .state import State

#: Explicit steps go on this long after the last deposition, until the freshest elements'
#: fast cooling is over, s; then the implicit cooldown starts at IMPLICIT_FIRST_STEP, s.
EXPLICIT_COOLDOWN = 3.0
IMPLICIT_FIRST_STEP = 0.25


def load_compiled(record: ElementRecord | None) -> Callable | None:
    """The compiled explicit stepper's factory, ``f(K, rk3=False)`` -> a ``heun_steps``
    (``rk3_steps`` with ``rk3``) for operators of ``K`` (:mod:`gcode_dem.stepping.compiled`),
    and the record's compiled step set; None, with a warning, where numba cannot be
    imported. (numba is imported here, only by the
    steppers of parts of ``compiled_min_elements`` or more.)"""
    try:
        from .compiled import RECORD_KERNELS, CompiledHeun
    except ImportError as err:  # (numba is a dependency: a platform without it)
        warnings.warn(f"numba not usable ({err}): stepping in numpy", stacklevel=2)
        return None
    if record is not None:  # (the cooldown's steps after the print use it too)
        record.kernels = RECORD_KERNELS
        if record.contacts is not None:
            record.contacts.kernels = RECORD_KERNELS
    return CompiledHeun


def implicit_loops(compiled: bool) -> ImplicitLoops:
    """The implicit steps' compiled element-wise passes where asked for (parts of
    ``compiled_min_elements`` or more) and numba can be imported, else numpy's."""
    if compiled:
        try:
            from .compiled import COMPILED_LOOPS
        except ImportError:  # (the explicit steppers warn)
            return NUMPY_LOOPS
        return COMPILED_LOOPS
    return NUMPY_LOOPS


@dataclass(frozen=True)
class Handover:
    """Where a print method stops and the implicit cooldown goes on: at ``time`` (its
    frame written), with a first step of ``first_step``, s."""

    time: float
    first_step: float


@dataclass(frozen=True)
class Explicit:
    """An explicit print method: ``scheme`` "rk3", "heun" or "euler" steps, then the
    implicit cooldown or not (see the module docstring)."""

    scheme: str
    implicit_cooldown: bool

    def __call__(self, problem: Problem, observers: Observers, state: State) -> _ExplicitRun:
        return _ExplicitRun(self, problem, observers, state)


class _ExplicitRun:
    def __init__(self, method: Explicit, problem: Problem, observers: Observers, state: State):
        self.problem, self.observers, self.state = problem, observers, state
        self.use_radiation = problem.radiation
        self.nonlinear = problem.nonlinear
        # property tables: Heun's (or Euler's) kernel on the enthalpy, then the implicit
        # cooldown as without them; radiation: Euler's steps to the end
        # (with a table or radiation "rk3+trbdf2" gives way to "heun+trbdf2": method_name)
        self.euler = method.scheme == "euler" or self.use_radiation
        self.tabled = problem.network.nonlinear and not self.use_radiation
        self.implicit_cooldown = method.implicit_cooldown and not self.use_radiation
        p, sched, eps = problem.params, problem.schedule, EVENT_RESOLUTION
        self.cooling_done = sched.print_end + p.plate_cooling_duration()
        gap = p.plate_temperature - p.ambient_temperature
        self.plate_slope = -math.copysign(p.plate_cooling_rate, gap) if gap else 0.0
        dep = problem.deposition_time
        self.times = times = merge_times(
            np.concatenate([dep, sched.output_times, problem.hard_times])
        )
        ev_of_elem = np.searchsorted(times, dep - eps, side="left")
        self.group = np.searchsorted(ev_of_elem, np.arange(len(times) + 1), side="left")
        self.is_output = np.zeros(len(times), bool)
        self.is_output[np.searchsorted(times, sched.output_times - eps, side="left")] = True
        self.K = problem.conductance_matrix
        self.add_k = product_adder(self.K)
        rk3 = method.scheme == "rk3"
        self.explicit_steps: Callable = rk3_steps if rk3 else heun_steps
        if not self.euler and not self.tabled and problem.n >= p.compiled_min_elements:
            factory = load_compiled(observers.record)
            if factory is not None:
                self.explicit_steps = factory(self.K, rk3=rk3)
        # ((dt, slope), A T adder) of the augmented Euler step after the print
        self.cached: tuple[tuple[float, float], Callable] | None = None
        self.k = 0  # the next event

    def snapshot(self) -> dict:
        return {"k": self.k}

    def restore(self, snapshot: dict) -> None:
        self.k, self.cached = int(snapshot["k"]), None

    def run(self) -> Handover | None:
        st, obs, problem = self.state, self.observers, self.problem
        sched, eps = problem.schedule, EVENT_RESOLUTION
        times, record = self.times, obs.record
        last_event = len(times) - 1
        for k in range(self.k, len(times)):
            t_k = times[k]
            self.k = k
            if obs.safe_point is not None:
                obs.safe_point(float(t_k))
            if st.set_convection(float(t_k)):
                self.cached = None
            a, b = int(self.group[k]), int(self.group[k + 1])
            if b > a:
                st.deposit(b)
                if record is not None:
                    record.activate(slice(a, b), st.T, float(t_k))
            if self.is_output[k]:
                obs.sink.write(float(t_k), st.shown(), problem.plate(float(t_k)))
            if obs.progress is not None:
                obs.progress(float(t_k))
            if k == last_event:
                break
            cooling = t_k >= sched.print_end
            implicit = t_k >= sched.print_end + EXPLICIT_COOLDOWN - eps
            if cooling and self.implicit_cooldown and implicit:
                # from here on the network is fixed: growing TR-BDF2 steps to the end
                return Handover(float(t_k), max(problem.time_step, IMPLICIT_FIRST_STEP))
            interval = times[k + 1] - t_k
            m = max(1, math.ceil(interval / problem.time_step * (1 - 1e-12)))
            dt = interval / m
            # only the deposited elements (a prefix) change; after the print all of them
            na = int(self.group[k + 1])
            if cooling and not self.nonlinear and self.euler:
                self._augmented(t_k, dt, m)
            else:
                self._steps(t_k, dt, m, na, cooling)
            st.steps += m
        return None

    def _steps(self, t_k: float, dt: float, m: int, na: int, cooling: bool) -> None:
        """``m`` explicit steps of the method's scheme on the first ``na`` elements."""
        st, problem = self.state, self.problem
        p = problem.params
        t_amb = p.ambient_temperature
        offsets = dt * np.arange(m + 1)
        tp = (
            plate_temperature(t_k + offsets, problem.schedule.print_end, p)
            if cooling
            else np.full(m + 1, p.plate_temperature)
        )  # at the start and end of every step
        c_air = st.air(na)
        net = problem.network
        rad = net.face_radiation[:na] * st.n_open[:na] if self.use_radiation else None
        heat = None if net.enthalpy is None else (net.enthalpy, net.mass[:na])
        conduction = None if net.conductivity_table is None else conduction_adder(net, na)
        op = Operator(
            self.add_k,
            na,
            st.w,
            st.diag[:na],
            c_air * t_amb,
            st.gp[:na],
            c_air,
            t_amb,
            radiation=rad,
            enthalpy=heat,
            conduction=conduction,
        )
        record = self.observers.record
        if not self.euler and self.tabled:
            lost, gained = heun_steps_tabled(op, st.T, tp, offsets, float(t_k), record, not cooling)
        elif not self.euler:
            lost, gained, _ = self.explicit_steps(
                op, st.T, tp, offsets, float(t_k), record, not cooling
            )
        else:
            lost, gained = euler_steps(op, st.T, tp, t_k, dt, record, not cooling)
        st.lost_air += lost
        st.from_plate += gained

    def _augmented(self, t_k: float, dt: float, m: int) -> None:
        """``m`` forward-Euler steps of the fixed linear network after the print: one sparse
        product per step on the augmented state ``[T, E_air, E_plate, T_plate, 1]``."""
        st, problem, record = self.state, self.problem, self.observers.record
        n, t_amb = problem.n, problem.params.ambient_temperature
        slope = self.plate_slope if t_k < self.cooling_done - EVENT_RESOLUTION else 0.0
        if self.cached is None or self.cached[0] != (dt, slope):
            dtw, c_air = dt * st.w, st.air(n)
            matrix = augmented_step_matrix(self.K, st.diag, dtw, c_air, st.gp, t_amb, dt, slope)
            self.cached = ((dt, slope), product_adder(matrix))
        step = self.cached[1]
        tp0 = problem.plate(float(t_k))
        y = np.concatenate([st.T, [0.0, 0.0, tp0, 1.0]])
        out = np.empty_like(y)
        if record is not None:
            record.maybe_stop(st.T, tp0, t_amb)
        follow = record is not None and record.tracking_tg
        for s in range(m):
            out.fill(0.0)
            step(y, out)
            y, out = out, y
            if follow:
                record.step(t_k + s * dt, dt, out[:n], y[:n], printing=False)
        st.T = y[:n].copy()
        st.lost_air += float(y[n])
        st.from_plate += float(y[n + 1])
