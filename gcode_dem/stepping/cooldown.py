"""After the print: TR-BDF2 steps of the whole, now fixed, network.

Once the last deposits have relaxed, nothing changes fast: the part cools over minutes.
The steps start short and double up to ``cooldown_max_step``, independent of the spacing
of saved frames; a frame inside a step is the cubic Hermite interpolant of the step's end
values and rates (the rates from the fluxes), as accurate as the step itself. Implicit
systems are factorised once per step size that recurs (sparse LU up to
:data:`~gcode_dem.stepping.kernels.DIRECT_SOLVE_LIMIT` elements, conjugate gradients
beyond).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .events import EVENT_RESOLUTION
from .explicit import implicit_loops
from .kernels import TRBDF2_GAMMA, ImplicitSystem, cached_solver, trbdf2_step
from .problem import Observers, Problem
from .state import State

#: Steps grow up to this fraction of the time since the last deposition.
COOLDOWN_STEP_FRACTION = 0.2
#: Longest step while anything is above Tg, s: a slow crossing (0.6 K/s near the plate
#: temperature) moves by 0.1 s per 0.06 K, so crossings need shorter steps than temperatures.
TRACKING_MAX_STEP = 1.0
#: ... unless the steps' error is this small, K (the largest difference between a step's
#: trapezoidal stage and its cubic there): then twice, four times ... as long, while it
#: stays below (a part's core cools over minutes; a small part's crossings keep 1 s).
TRACKING_TOLERANCE = 1e-4
#: The records follow each step's cubic in this many pieces, each on the quadratic through
#: its ends and middle (the crossings where multirate's macro steps locate them): 2 put the
#: bond times as near the fine references as 4 chords did, or nearer, on the accuracy
#: cases, with half the record steps (docs/performance.md).
RECORD_PIECES = 2
#: Each step of the ladder is this many times the last, up to the longest allowed.
IMPLICIT_GROWTH = 2.0
#: With a cp table, capacities are refreshed (and the systems refactorised) once an
#: element's cp has moved this much since they were taken (1 % lets 0.7 K accumulate over
#: dataset 1's cooldown, 0.1 % keeps it within 0.16 K of a fine run).
CAPACITY_REFRESH = 0.001


class _Hermite:
    """The cubic with values ``x0``, ``x1`` and slopes ``r0``, ``r1`` at ``s = 0`` and ``h``."""

    def __init__(self, x0: np.ndarray, x1: np.ndarray, r0: np.ndarray, r1: np.ndarray, h: float):
        self.x0, self.x1, self.r0, self.r1, self.h = x0, x1, r0 * h, r1 * h, h

    def __call__(self, s: float) -> np.ndarray:
        u = s / self.h
        h00, h10 = (1 + 2 * u) * (1 - u) ** 2, u * (1 - u) ** 2
        h01, h11 = u * u * (3 - 2 * u), u * u * (u - 1)
        return h00 * self.x0 + h10 * self.r0 + h01 * self.x1 + h11 * self.r1


def _cap_after(h: float, error: float) -> float:
    """The longest step while tracking after a step ``h`` whose error was ``error``:
    TRACKING_MAX_STEP times the largest power of 2 whose step's error (growing as its
    cube) stays within TRACKING_TOLERANCE, at most twice ``h`` (steps recur: the
    direct solvers keep their factorisations)."""
    cap = TRACKING_MAX_STEP
    while cap <= h and error * (2 * cap / h) ** 3 <= TRACKING_TOLERANCE:
        cap *= 2
    return cap


class Cooldown:
    """Steps every element of ``state`` from ``t_start`` to the schedule's end (its frame
    at ``t_start``, if any, is the caller's); ``h_first`` is the first step, s."""

    def __init__(self, problem: Problem, observers: Observers, state: State):
        self.problem, self.observers, self.state = problem, observers, state
        self.solvers: dict[float, Callable[[np.ndarray], np.ndarray]] = {}
        self._prev: tuple[np.ndarray, float] | None = None
        self._cp: np.ndarray | None = None  # with a cp table: the cp the capacities hold
        self._k: np.ndarray | None = None  # with a k table: the k the conductances hold
        self._links: tuple | None = None  # (K, diag) at ``_k``
        self._tracking_cap = TRACKING_MAX_STEP
        self.loops = implicit_loops(problem.n >= problem.params.compiled_min_elements)

    def _capacity(self, T: np.ndarray) -> np.ndarray:
        """The capacities of this step, J/K: constant, or with a cp table ``m cp(T)`` taken
        again (and the factorisations dropped) once a cp moved by CAPACITY_REFRESH."""
        net = self.problem.network
        if net.enthalpy is None:
            return net.capacity
        cp = net.enthalpy(T)
        if self._cp is None or np.max(np.abs(cp / self._cp - 1.0)) > CAPACITY_REFRESH:
            self._cp = cp
            self.solvers.clear()
        return net.mass * self._cp

    def _longest(self, t: float) -> float:
        """Longest step at ``t``: the part cools more and more slowly, so steps grow up to
        a fraction of its age (shorter while anything is above Tg)."""
        p, record = self.problem.params, self.observers.record
        age = t - self.problem.schedule.print_end
        longest = min(p.cooldown_max_step, COOLDOWN_STEP_FRACTION * age)
        if record is not None and record.tracking_tg:
            longest = min(longest, self._tracking_cap)
        return longest

    def _conduction(self, T: np.ndarray) -> tuple:
        """``(K, diag)`` of this step: the network's, or with a k table the conductances at
        ``k(T)`` taken again (and the factorisations dropped) once a k moved by
        CAPACITY_REFRESH; symmetric either way, so the step conserves energy."""
        net = self.problem.network
        if net.conductivity_table is None:
            return self.problem.conductance_matrix, self.state.diag
        k = net.conductivity_table(T)
        if self._k is None or np.max(np.abs(k / self._k - 1.0)) > CAPACITY_REFRESH:
            self._k, self._links = k, None
            self.solvers.clear()
        if self._links is None:
            self._links = self._links_at(self._k)
        return self._links

    def _links_at(self, k: np.ndarray) -> tuple:
        net, st = self.problem.network, self.state
        g = net.conductance_at(k)
        degree = np.bincount(net.first, g, net.n) + np.bincount(net.second, g, net.n)
        return net.conductance_matrix(g), st.gp + st.hA * st.n_open + degree

    def _set_convection(self, t: float) -> None:
        if self.state.set_convection(t):
            self.solvers.clear()
            self._links = None  # (their diagonal holds the convection)

    def start(self, t_start: float, h_first: float) -> Cooldown:
        """Begin at ``t_start`` with a first step of ``h_first``, s."""
        self.t_start, self.t, self.h_target = float(t_start), float(t_start), float(h_first)
        self.k_frame = 0
        self.lost_air = self.from_plate = 0.0  # summed apart: they are small increments
        self._set_convection(self.t)
        return self

    _RUN_STATE = ("t_start", "t", "h_target", "k_frame", "lost_air", "from_plate", "_prev", "_cp")
    _RUN_STATE += ("_k", "_tracking_cap")

    def snapshot(self) -> dict:
        return {name: getattr(self, name) for name in self._RUN_STATE}

    def restore(self, snapshot: dict) -> None:
        for name in self._RUN_STATE:
            setattr(self, name, snapshot[name])
        self.solvers.clear()
        self._links = None

    def run(self) -> None:
        problem, st, eps = self.problem, self.state, EVENT_RESOLUTION
        end = problem.schedule.end
        hard = problem.hard_times
        hard = hard[(hard > self.t_start + eps) & (hard <= end + eps)]
        out = problem.schedule.output_times
        self.frames = out[out > self.t_start + eps]
        safe_point = self.observers.safe_point
        while True:
            t, h_target = self.t, self.h_target
            if safe_point is not None:
                safe_point(t)
            if t >= end - eps:
                break
            next_hard = float(hard[np.searchsorted(hard, t + eps, side="right")])
            h = next_hard - t if t + 1.5 * h_target >= next_hard else h_target
            ladder = h == h_target
            # factorise only steps that recur: not those of the growing ladder
            lost, gained = self._step(t, h, ladder and self._longest(t + h) <= h_target)
            self.lost_air += lost
            self.from_plate += gained
            t += h
            st.steps += 1
            if ladder:
                grown = max(h_target, min(IMPLICIT_GROWTH * h_target, self._longest(t)))
                if grown != h_target:
                    self.solvers.clear()  # shorter steps do not come back
                self.h_target = grown
            self.t = t
            self._set_convection(t)
            if self.observers.progress is not None:
                self.observers.progress(t)
        st.lost_air += self.lost_air
        st.from_plate += self.from_plate

    def _step(self, t: float, h: float, recurs: bool) -> tuple[float, float]:
        """One TR-BDF2 step from ``t``: frames inside it and the record; returns the energy
        lost to air and gained from the plate, J."""
        problem, st, obs = self.problem, self.state, self.observers
        (K, diag), capacity = self._conduction(st.T), self._capacity(st.T)
        eps, t_amb = EVENT_RESOLUTION, problem.params.ambient_temperature
        T, gp, c_air = st.T, st.gp, st.hA * st.n_open
        g = TRBDF2_GAMMA * h
        tp0, tp_mid, tp1 = problem.plate(t), problem.plate(t + g), problem.plate(t + h)
        solvers = self.solvers

        def solve(step: float, rhs: np.ndarray, guess: np.ndarray | None) -> np.ndarray:
            solver = cached_solver(solvers, K, diag, capacity, step, recurs, self.loops)
            return solver(rhs, guess)

        flux0 = K @ T - diag * T + c_air * t_amb + gp * tp0
        system = ImplicitSystem(capacity, c_air, gp, t_amb, solve, loops=self.loops)
        rate0 = flux0 / capacity
        guess = None
        if self._prev is not None:  # the trajectory's curvature from the last step
            accel = (rate0 - self._prev[0]) / self._prev[1]
            guess = tuple(T + s * (rate0 + 0.5 * s * accel) for s in (g, h))
        self._prev = (rate0, h)
        x_mid, x_end, lost, gained = trbdf2_step(
            system, T, h, (tp0, tp_mid, tp1), flux0, guess=guess
        )
        t1 = t + h
        frames, record = self.frames, obs.record
        tracking = record is not None and record.tracking_tg
        if tracking or (self.k_frame < len(frames) and frames[self.k_frame] < t1 - eps):
            # between the ends: the cubic with the step's end values and rates
            flux1 = K @ x_end - diag * x_end + c_air * t_amb + gp * tp1
            curve = _Hermite(T, x_end, rate0, flux1 / capacity, h)
        while self.k_frame < len(frames) and frames[self.k_frame] <= t1 + eps:
            tau = float(frames[self.k_frame])
            shown = x_end if abs(tau - t1) <= eps else curve(tau - t)
            obs.sink.write(tau, shown, problem.plate(tau))
            self.k_frame += 1
        if record is not None:
            record.maybe_stop(T, tp0, t_amb)
            if tracking:
                self._tracking_cap = _cap_after(h, float(np.max(np.abs(curve(g) - x_mid))))
                # crossings of Tg located on the curve, not on a chord of the step
                pieces = np.linspace(0.0, h, 2 * RECORD_PIECES + 1)
                at = [curve(s) for s in pieces]  # (each piece's end is the next's start)
                for i in range(0, 2 * RECORD_PIECES, 2):
                    s0 = pieces[i]
                    ds = pieces[i + 2] - s0
                    record.step(t + s0, ds, at[i], at[i + 2], False, mid=at[i + 1])
        heat = problem.network.enthalpy
        if heat is not None:  # the heat the step moved, C (x - T), goes into the enthalpy
            h1 = heat.enthalpy(T) + (capacity / problem.network.mass) * (x_end - T)
            x_end = heat.temperature(h1)
        st.T = x_end
        return lost, gained
