"""Multirate stepping: fine explicit steps for the newest elements, implicit ones for the rest.

While printing only the newest elements change fast: an element relaxes towards its
neighbours within tens of milliseconds of its deposition, and long after it the part
changes over seconds. Stepping every deposited element at the explicit step, as methods
``"euler"`` and ``"heun+trbdf2"`` do, costs ``steps x deposited elements``: quadratic in
the size of the part. Method ``"multirate"`` cuts the print into macro steps of
``multirate_step`` seconds. In each:

1. The *fast set* F (elements deposited in the last ``hot_window`` seconds or during the
   step, plus ``hot_rings`` rings of contact neighbours of those deposited in the last
   ``ring_window`` seconds) takes Heun's steps at the
   explicit step, depositions at their own times, as in ``"heun+trbdf2"``. It sees the rest
   (the *slow set* S) along a predicted trajectory.
2. S takes one TR-BDF2 step (implicit: Jacobi-preconditioned conjugate gradients over the
   deposited elements), seeing F through values whose TR-BDF2 quadrature is the exact
   time integral of F's temperatures over each stage.
3. F sees S along S's trajectory of the last macro step continued (its quadratic through
   the TR-BDF2 values; the secant for elements that were fast then). Where S departs from
   that prediction, F's response to the departure is linear: S's TR-BDF2 step is solved
   together with it, F's rows deposited before the step taking the response as their
   unknowns (``JOINT_COUPLING``), and F's values are corrected by it. With
   ``multirate_passes = 2`` F's rows are held in the solve instead and steps 1-2 run
   twice, the second time along the quadratic through S's first TR-BDF2 values.
4. The energy F sent across the F-S contacts (against the prediction and, through the
   response, against S's own values) and the energy S took in (by its quadrature) differ
   slightly; the difference goes back to the F elements of those contacts ("refluxing",
   as in adaptive mesh refinement, Berger & Colella 1989), so the exchange is exactly
   conservative.

Where two full macro steps fit before the next hard time they go in a pair that shares F
(built for the depositions of both): its record is taken once and put back once, and the
record of the whole part (:class:`gcode_dem.records.ElementRecord`) steps once over the
pair, on the quadratic through the temperatures at its three macro-step boundaries, which
are the solver's own values (``PAIRED_STEPS``).

Frames inside a macro step show F as stepped and S on its quadratic. Cost: F is a few
hundred to a few thousand elements whatever the size of the part, and S takes a few dozen
sparse products per macro step, so the work grows linearly with the number of elements
times the simulated time. After the print, once F is empty, the whole part takes the
implicit cooldown of :mod:`gcode_dem.stepping.cooldown`. Why each choice, and what was tried and
dropped, with the accuracy against the paper's stepper at a fine step: docs/performance.md.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..network import segment_positions, unique_sorted
from ..parameters import Parameters
from ..records import ElementRecord
from .cooldown import IMPLICIT_GROWTH
from .events import EVENT_RESOLUTION, merge_times, plate_temperature
from .explicit import Handover, implicit_loops, load_compiled
from .kernels import (
    TRBDF2_GAMMA,
    TRBDF2_Q0,
    TRBDF2_Q1,
    TRBDF2_W,
    ImplicitSystem,
    LocalRows,
    Operator,
    heun_steps,
    jacobi_cg,
    product_adder,
    trbdf2_step,
)
from .problem import Observers, Problem
from .state import State

#: Relative residual of the slow set's conjugate-gradient solves: on the 24,500-element
#: block 1e-7 moves the frames by 0.9 mK and bond times by 6 ms from 1e-8's, for a fifth
#: fewer products (1e-6: 6 mK, 0.14 s; docs/performance.md). Their residual is put back,
#: so the energy balance closes at any tolerance.
SLOW_CG_TOLERANCE = 1e-7
#: ``multirate_step`` and ``hot_window`` left at None: these many stability limits of the
#: part, at most the values measured on 0.4 mm elements (docs/performance.md).
MACRO_STEP_LIMITS, MACRO_STEP_MAX = 6.0, 0.25
HOT_WINDOW_LIMITS, HOT_WINDOW_MAX = 100.0, 4.0
#: ``ring_window`` left at None: so many limits, at most so many seconds (the 24,500-element
#: block's fast set 41 % smaller, within the bound: docs/performance.md).
RING_WINDOW_LIMITS, RING_WINDOW_MAX = 37.5, 1.5
#: The slow solves' first pass is on the slow rows within so many contacts of the fast set
#: (:class:`LocalRows`), where 99.9 % of their first residual is (docs/performance.md), if
#: those and their neighbours are at most a third of the rows.
LOCAL_RINGS = 4
#: The whole record's rows above the bonding threshold take their healing integral every
#: so many seconds (``ContactRecord.heal_span``; the sub-records' at every step): they
#: change over seconds, and the rate's exponential mean over the span is exact for a rate
#: exponential in time (docs/performance.md).
HEAL_SPAN = 1.0
#: Macro steps go in pairs that share one fast set (one build, one take and put of its
#: sub-record, one step of the whole record on the quadratic through the three macro-step
#: boundaries) where two full macro steps fit before the next hard time
#: (docs/performance.md).
PAIRED_STEPS = True
#: The slow set's step solved together with the fast set's linear response to the slow
#: side's departure from its prediction (:meth:`_Multirate._joint_step`): the
#: 24,500-element block's frames 0.18 K off the fine reference instead of 0.36 K, for the
#: same work (docs/performance.md).
JOINT_COUPLING = True


class _Rows:
    """Rows of a CSR matrix gathered at once: entry ``e`` is ``(row[e], col[e], val[e])``."""

    def __init__(self, K: sp.csr_array, rows: np.ndarray):
        pos, counts = segment_positions(K.indptr, rows)
        self.row = np.repeat(np.arange(len(rows)), counts)
        self.col = K.indices[pos]
        self.val = K.data[pos]


def multirate_times(params: Parameters, stability_limit: float) -> tuple[float, float, float]:
    """``multirate_step``, ``hot_window`` and ``ring_window`` in force, s (see
    :class:`Parameters`)."""
    macro = params.multirate_step or min(MACRO_STEP_MAX, MACRO_STEP_LIMITS * stability_limit)
    window = params.hot_window or min(HOT_WINDOW_MAX, HOT_WINDOW_LIMITS * stability_limit)
    rings = params.ring_window or min(RING_WINDOW_MAX, RING_WINDOW_LIMITS * stability_limit)
    return macro, window, min(rings, window)


def fast_set(
    K: sp.csr_array,
    first_recent: int,
    n_next: int,
    rings: int,
    in_set: np.ndarray,
    first_ringed: int | None = None,
) -> np.ndarray:
    """Elements ``first_recent .. n_next-1`` and the older elements within ``rings``
    contacts of ``first_ringed .. n_next-1`` (of all of them by default).

    ``in_set`` is a boolean scratch array of length n, all False; it is left so.
    """
    first_ringed = first_recent if first_ringed is None else max(first_ringed, first_recent)
    core = np.arange(first_ringed, n_next)
    ringed = np.concatenate([core, *_rings(K, core, rings, first_ringed, in_set)])
    # the rings pass through the window's older elements, which are fast anyway
    return unique_sorted(np.concatenate([np.arange(first_recent, first_ringed), ringed]))


def _rings(
    K: sp.csr_array, seeds: np.ndarray, rings: int, below: int, in_set: np.ndarray
) -> list[np.ndarray]:
    """The rows below ``below`` at 1, 2, ... ``rings`` contacts from ``seeds`` (through such
    rows), one sorted array a ring; ``in_set`` (all False) is left so."""
    in_set[seeds] = True
    reached, frontier = [], seeds
    for _ in range(rings):
        cols = _Rows(K, frontier).col
        cols = unique_sorted(cols[cols < below])
        cols = cols[~in_set[cols]]
        if not len(cols):
            break
        in_set[cols] = True
        reached.append(cols)
        frontier = cols
    in_set[seeds] = False
    for cols in reached:
        in_set[cols] = False
    return reached


def rings_around(
    K: sp.csr_array, seeds: np.ndarray, rings: int, na: int, in_set: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The rows below ``na`` within ``rings`` contacts of ``seeds`` (through rows below
    ``na``; not the seeds), and those within one more: both sorted. ``in_set`` is a
    boolean scratch array of length n, all False; it is left so."""
    reached = _rings(K, seeds, rings + 1, na, in_set)

    def joined(parts: list[np.ndarray]) -> np.ndarray:
        return unique_sorted(np.concatenate(parts)) if parts else np.zeros(0, np.int64)

    return joined(reached[:rings]), joined(reached)


def fast_set_rows(
    K: sp.csr_array,
    first_recent: int,
    first_ringed: int,
    n_next: int,
    rings: int,
    na0: int,
    in_set: np.ndarray,
    local: np.ndarray,
    scratch: np.ndarray | None = None,
) -> tuple:
    """:func:`fast_set` and its rows of ``K``: ``(index, (indptr, indices, data), (row, col,
    val))``, the set's contacts among themselves as CSR (local columns) and to the first
    ``na0`` elements outside it (local row, global column, conductance), in ``K``'s order.
    ``local`` is left mapping the set's elements to their positions (-1 elsewhere).
    (:func:`gcode_dem.stepping.compiled.fast_set_rows` is the same, compiled; it takes
    ``scratch``.)"""
    index = fast_set(K, first_recent, n_next, rings, in_set, first_ringed)
    m = len(index)
    local[index] = np.arange(m)
    rows = _Rows(K, index)
    col_local = local[rows.col]
    inside = col_local >= 0
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows.row[inside], minlength=m))])
    out = ~inside & (rows.col < na0)
    return (
        index,
        (indptr, col_local[inside], rows.val[inside]),
        (rows.row[out], rows.col[out], rows.val[out]),
    )


def along(x0: np.ndarray, rate: np.ndarray, curvature: np.ndarray, s: float) -> np.ndarray:
    """``x0 + s (rate + s curvature)``: a quadratic trajectory at ``s``."""
    return x0 + s * (rate + s * curvature)


def quadratic_through(
    x0: np.ndarray, x_mid: np.ndarray, x_end: np.ndarray, h: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(a, b)`` of ``x0 + a s + b s^2`` through the TR-BDF2 values at ``gamma h`` and ``h``."""
    g = TRBDF2_GAMMA * h
    d1, d2 = x_mid - x0, x_end - x0
    det = g * h * (h - g)
    return (d1 * h * h - d2 * g * g) / det, (g * d2 - h * d1) / det


@dataclass
class _Pass:
    """What one explicit pass of the fast set computed."""

    temperature: np.ndarray  # (m,) at the end of the macro step, K
    integral: np.ndarray  # (2, m) temperature integrated over [t0, t_mid] and [t_mid, t1], K s
    w2: float  # the pass's quadrature of (t - t0)^2 over the step, s^3
    steps: int
    frames: list[np.ndarray]  # (m,) at each frame time asked for


def _event_list(flat: tuple[np.ndarray, ...]) -> list[tuple]:
    """Compiled depositions' events (:func:`gcode_dem.stepping.compiled.deposit_events`)
    as ``_FastSet.events`` lists them."""
    times, lo, hi, ptr, ends, diag, air = flat
    return [
        (float(t), slice(int(a), int(b)), ends[p:q], diag[p:q], air[p:q])
        for t, a, b, p, q in zip(times, lo, hi, ptr[:-1], ptr[1:], strict=True)
    ]


class _FastSet:
    """The fast set of one macro step: its elements, local matrices and depositions."""

    def __init__(self, owner: _Multirate, first_recent: int, n_next: int, first_ringed: int):
        self.owner = o = owner
        na0 = o.st.na
        build = fast_set_rows if o.compiled is None else o.compiled.fast_set_rows
        self.index, (indptr, indices, data), across = build(
            o.K,
            first_recent,
            max(first_ringed, first_recent),
            n_next,
            o.params.hot_rings,
            na0,
            o.in_set,
            o.local,
            o.scratch,
        )
        self.m = len(self.index)
        self.k_ff = (data, indices, indptr)
        self.heun = heun_steps if o.compiled is None else o.compiled.from_csr(indptr, indices, data)
        self.fast_pass = getattr(self.heun, "fast_pass", None)
        # (the contacts to the slow set: all formed by t0)
        self.fs_row, self.fs_col, self.fs_val = across
        self.w_end = o.inv_c[self.index]
        self._start_values()

    def _start_values(self) -> None:
        """What a macro step's run starts from: the set's values now, those deposited."""
        o, index, m = self.owner, self.index, self.m
        self.n_old = int(np.searchsorted(index, o.st.na))  # already deposited
        self.start = {
            "T": o.st.T[index],
            "w": np.where(np.arange(m) < self.n_old, o.inv_c[index], 0.0),
            "diag": o.st.diag[index],
            "gp": o.st.gp[index],
            "air": o.st.hA[index] * o.st.n_open[index],
        }
        self.events: list[tuple[float, slice, np.ndarray, np.ndarray, np.ndarray]] = []
        self.flat_events: tuple[np.ndarray, ...] | None = None  # (compiled: as it takes them)

    def next_step(self) -> None:
        """The same set for the next macro step of a pair (its slow neighbours are the
        same: every element deposited in the pair is in it)."""
        self._start_values()
        self.owner.local[self.index] = np.arange(self.m)  # (as fast_set_rows leaves it)

    @functools.cached_property
    def add_ff(self) -> Callable[[np.ndarray, np.ndarray], None]:
        """The fast set's own ``K`` product (numpy's steps: the compiled pass has its rows)."""
        return product_adder(sp.csr_array(self.k_ff, shape=(self.m, self.m)))

    def record_events(self, t0: float, t1: float) -> None:
        """Deposit this step's elements now (global state) and keep the local changes."""
        o, index = self.owner, self.index
        eps = EVENT_RESOLUTION
        times = unique_sorted(o.dep_time[o.st.na : int(np.searchsorted(o.dep_time, t1 - eps))])
        deposit = getattr(o.compiled, "deposit_events", None)
        if deposit is not None:
            self.flat_events = deposit(o.st, o.local, times, o.dep_time)
            if self.flat_events is not None:
                o.local[index] = -1
                return
        for td in times:
            a, b = o.st.na, int(np.searchsorted(o.dep_time, td + eps, side="right"))
            ends = o.local[o.st.deposit(b)]
            new = slice(int(o.local[a]), int(o.local[b - 1]) + 1)
            g = index[ends]
            self.events.append((float(td), new, ends, o.st.diag[g], o.st.hA[g] * o.st.n_open[g]))
        o.local[index] = -1

    def run(
        self,
        t0: float,
        t1: float,
        rate: np.ndarray,
        curvature: np.ndarray,
        sub: ElementRecord | None,
        frame_times: np.ndarray | None = None,
    ) -> _Pass:
        """Heun's steps over ``[t0, t1]``, the slow neighbours along
        ``T_S(t0) + rate s + curvature s^2`` (``s = t - t0``); books air and plate energy."""
        o, eps = self.owner, EVENT_RESOLUTION
        m, h = self.m, t1 - t0
        t_mid = t0 + TRBDF2_GAMMA * h
        row, col, val = self.fs_row, self.fs_col, self.fs_val
        b0 = np.bincount(row, val * o.st.T[col], minlength=m)
        b1 = np.bincount(row, val * rate[col], minlength=m)
        b2 = np.bincount(row, val * curvature[col], minlength=m)
        tf = self.start["T"].copy()
        wf, diag_f, gp_f, air_f = (self.start[k].copy() for k in ("w", "diag", "gp", "air"))
        integral = np.zeros((2, m))
        printing = t0 < o.schedule.print_end
        event_times = (
            [e[0] for e in self.events] if self.flat_events is None else self.flat_events[0]
        )
        frame_times = np.empty(0) if frame_times is None else frame_times
        bounds = merge_times(np.concatenate([[t0, t_mid, t1], event_times, frame_times]))
        if printing and self.fast_pass is not None:  # (compiled: the loop below in one pass)
            arrays = (wf, diag_f, gp_f, air_f, b0, b1, b2)
            got = self.fast_pass(self, t0, t_mid, bounds, tf, arrays, integral, sub, frame_times)
            if got is not None:
                return _Pass(tf, integral, *got)
        if self.flat_events is not None and not self.events:  # (the loop below takes a list)
            self.events = _event_list(self.flat_events)
        frames: list[np.ndarray] = []
        n_act, w2, steps, k_event = self.n_old, 0.0, 0, 0
        for j in range(len(bounds) - 1):
            s0, s1 = float(bounds[j]), float(bounds[j + 1])
            while k_event < len(self.events) and self.events[k_event][0] <= s0 + eps:
                _, new, ends, diag_new, air_new = self.events[k_event]
                tf[new] = o.dep_temp[self.index[new]]
                wf[new] = o.inv_c[self.index[new]]
                gp_f[new] = o.st.gp[self.index[new]]
                diag_f[ends], air_f[ends] = diag_new, air_new
                if sub is not None:
                    sub.activate(new, tf, s0)
                n_act = new.stop
                k_event += 1
            if len(frames) < len(frame_times) and abs(frame_times[len(frames)] - s0) <= eps:
                frames.append(tf.copy())
            n_sub = max(1, math.ceil((s1 - s0) / o.dt_fine * (1 - 1e-12)))
            dt = (s1 - s0) / n_sub
            L = n_act
            steps += n_sub
            offsets = s0 - t0 + dt * np.arange(n_sub + 1)
            plate = (
                np.full(n_sub + 1, o.params.plate_temperature)
                if printing
                else plate_temperature(t0 + offsets, o.schedule.print_end, o.params)
            )
            fixed = air_f[:L] * o.t_amb + b0[:L]
            op = Operator(self.add_ff, L, wf, diag_f, fixed, gp_f, air_f, o.t_amb, b1, b2)
            lost, gained, sums = self.heun(op, tf, plate, offsets, t0, sub, printing)
            o.st.lost_air += lost
            o.st.from_plate += gained
            # (summed in order, as the compiled pass does: the same results to the bit)
            w2 += 0.5 * dt * float(np.cumsum(offsets[:-1] ** 2 + offsets[1:] ** 2)[-1])
            integral[int(s0 >= t_mid - eps), :L] += 0.5 * dt * sums
        return _Pass(tf, integral, w2, steps, frames)

    def slow_view(self, run: _Pass, h: float, na0: int) -> tuple[np.ndarray, np.ndarray]:
        """What the slow set's two TR-BDF2 stages receive from the fast set, W (length
        ``na0``): the conductances of the fast-slow contacts times fast values whose
        TR-BDF2 quadrature is the exact integral of the fast temperatures over each stage
        (node values would over-weight a fast transient at t0, and the exchange would
        overshoot: it did, by tens of kelvin, at 0.5 s steps).
        """
        g = TRBDF2_GAMMA * h
        mean1, mean2 = run.integral[0] / g, run.integral[1] / (h - g)
        mix = 1.0 - TRBDF2_GAMMA - TRBDF2_W  # TRBDF2_A gamma = gamma + mix
        stage1 = (TRBDF2_GAMMA * mean1 + mix * mean2) / (TRBDF2_GAMMA + mix)
        k = self.n_old  # (those deposited in the step are at least a ring from any slow one)
        # with the value at t0, a trapezoid of mean `stage1`
        fast_mid = np.zeros(self.m)
        fast_mid[:k] = 2.0 * stage1[:k] - self.start["T"][:k]
        fast_end = np.zeros(self.m)
        fast_end[:k] = mean2[:k]
        row, col, val = self.fs_row, self.fs_col, self.fs_val
        return (
            np.bincount(col, val * fast_mid[row], minlength=na0),
            np.bincount(col, val * fast_end[row], minlength=na0),
        )


class _Multirate:
    """State and steps of one run (see the module docstring)."""

    def __init__(self, problem: Problem, observers: Observers, state: State):
        self.problem, self.observers, self.st = problem, observers, state
        self.net, self.params, self.schedule = problem.network, problem.params, problem.schedule
        self.sink, self.record = observers.sink, observers.record
        self.dep_time, self.dep_temp = problem.deposition_time, problem.deposition_temperature
        self.dt_fine = problem.time_step
        self.macro, self.hot_window, self.ring_window = multirate_times(
            self.params, problem.stability_limit
        )
        n = self.n = problem.n
        self.t_amb = self.params.ambient_temperature
        self.hard_times = problem.hard_times
        self.K = problem.conductance_matrix
        self.capacity = self.net.capacity
        self.inv_c = state.inv_c
        self.in_set = np.zeros(n, bool)
        self.local = np.full(n, -1, np.int64)
        self.buf = np.zeros(n)  # input of K products: zero except what is put in
        self.prev_t: float | None = None
        self.prev_T = np.zeros(n)
        self.prev_quad: tuple | None = None  # the last macro step's slow quadratic
        self.t, self.h_ladder = 0.0, self.macro  # where the run is, the pauses' step
        if self.record is not None and self.record.contacts is not None:
            self.record.contacts.heal_span = HEAL_SPAN
        big = n >= self.params.compiled_min_elements
        self.compiled = load_compiled(self.record) if big else None
        self.loops = implicit_loops(self.compiled is not None)
        self.add_k = product_adder(self.K, self.loops.matvec)
        # (-K/2 on K's own index arrays: the local rows read it too)
        self.half_k = sp.csr_array(
            (-0.5 * self.K.data, self.K.indices, self.K.indptr), self.K.shape
        )
        self.add_half_k = product_adder(self.half_k, self.loops.matvec)
        self.local_pad = np.zeros(n)  # (LocalRows' scatter vector)
        # (whole-part passes of a macro step: numpy's, or the same in one compiled loop)
        numpy_passes = self.compiled is None
        self.quadratic = quadratic_through if numpy_passes else self.compiled.quadratic_through
        self.along = along if numpy_passes else self.compiled.along
        self.scratch = np.empty(n if self.compiled is not None else 0, np.int64)

    # ------------------------------------------------------------------ state
    def plate(self, t: float) -> float:
        return self.problem.plate(t)

    def flux(self, na: int, t: float) -> np.ndarray:
        """``(K - D) T + f`` of the first ``na`` elements at time ``t``, W."""
        st, out = self.st, np.zeros(na)
        self.add_k(st.T, out)
        if self.compiled is not None:  # (the same arithmetic in one pass)
            c = self.compiled
            c.flux_rest(out, st.diag, st.T, st.hA, st.n_open, self.t_amb, st.gp, self.plate(t))
            return out
        out -= st.diag[:na] * st.T[:na]
        out += st.air(na) * self.t_amb + st.gp[:na] * self.plate(t)
        return out

    def k_product(self, na: int, values: np.ndarray, where: np.ndarray) -> np.ndarray:
        """``K @ v`` on the first ``na`` rows, ``v = values`` where ``where``, else 0."""
        self.buf[:na] = np.where(where, values, 0.0)
        out = np.zeros(na)
        self.add_k(self.buf, out)
        self.buf[:na] = 0.0
        return out

    # ------------------------------------------------------------------ slow set
    def cg_solver(self, na: int, slow: np.ndarray, to_fast: np.ndarray | None = None) -> Callable:
        """Solver of ``(C/h + L/2) x = b`` on the slow rows of the first ``na`` elements.

        Fast rows are held at 0 (their values enter the right-hand side instead);
        ``to_fast`` is each slow row's conductance to fast elements, W/K (none by default).
        """
        fast_rows = np.flatnonzero(~slow)  # few: index them rather than mask everything
        # -K/2 summed over the slow columns (symmetric: over the slow row's contacts to slow
        # elements), the part of the matrix's column sums that does not change with the
        # step: its contacts to deposited elements are its diagonal less air and plate
        # (to rounding: only the residual's correction uses it; a product over the part
        # before)
        st = self.st
        k_sums = -0.5 * (st.diag[:na] - st.gp[:na] - st.air(na))
        if to_fast is not None:
            k_sums += 0.5 * to_fast
        return self._solver(st.diag, k_sums, fast_rows, self._local_rows(na, fast_rows))

    def joint_solver(self, diag: np.ndarray, k_sums: np.ndarray, fast: np.ndarray) -> Callable:
        """As :meth:`cg_solver` with no row held: the diagonal ``diag`` and column sums
        ``coef + k_sums`` (length ``na``), the local first pass on the rows ``fast`` and
        those around them."""
        local = self._local_rows(len(diag), fast, True)
        return self._solver(diag, k_sums, np.zeros(0, np.int64), local)

    def _solver(
        self, diag: np.ndarray, k_sums: np.ndarray, fast_rows: np.ndarray, local: LocalRows | None
    ) -> Callable:
        na, compiled = len(k_sums), self.compiled

        def solve(h: float, rhs: np.ndarray, guess: np.ndarray) -> np.ndarray:
            if compiled is not None:  # (the same arithmetic in one pass)
                coef, b, sums = compiled.slow_system(self.capacity, diag, h, k_sums, rhs, fast_rows)
            else:
                coef = self.capacity[:na] / h + 0.5 * diag[:na]
                b, sums = rhs.copy(), coef + k_sums
                b[fast_rows], sums[fast_rows] = 0.0, 0.0
            return jacobi_cg(
                self.add_half_k,
                coef,
                b,
                guess,
                self.buf,
                SLOW_CG_TOLERANCE,
                fast_rows,
                column_sums=sums,
                loops=self.loops,
                local=local,
            )

        return solve

    def _local_rows(self, na: int, held: np.ndarray, with_seeds: bool = False) -> LocalRows | None:
        """The slow rows around the held (fast) ones that the solves take first (and those
        rows too, ``with_seeds``: they are free)."""
        if not len(held):
            return None
        find = rings_around if self.compiled is None else self.compiled.rings_around
        rows, touched = find(self.K, held, LOCAL_RINGS, na, self.in_set)
        if not len(rows) or 3 * len(touched) > na:
            return None
        if with_seeds:
            rows = unique_sorted(np.concatenate([rows, held]))
            touched = unique_sorted(np.concatenate([touched, held]))
        return LocalRows(self.half_k, rows, touched, self.local_pad)

    def slow_step(
        self,
        t0: float,
        h: float,
        slow: np.ndarray,
        solve: Callable,
        flux0: np.ndarray,
        extra: tuple[np.ndarray, np.ndarray] | None = None,
        guess: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One TR-BDF2 step of the slow rows of the first ``na = len(slow)`` elements.

        The fast rows (``~slow``) are held; ``extra`` is what the slow rows receive from
        them in the two stages (:meth:`_FastSet.slow_view`). Returns the temperatures at
        ``t0 + gamma h`` and ``t0 + h`` (fast rows meaningless) and books the slow rows'
        exchange with air and plate.
        """
        g, na = TRBDF2_GAMMA * h, len(slow)
        system = ImplicitSystem(
            self.capacity[:na],
            self.st.air(na),
            self.st.gp[:na],
            self.t_amb,
            solve,
            weight=slow.astype(float),  # the fast rows' exchange is the fast set's to book
            loops=self.loops,
        )
        plate = (self.plate(t0), self.plate(t0 + g), self.plate(t0 + h))
        x_mid, x_end, lost, gained = trbdf2_step(
            system, self.st.T[:na], h, plate, flux0, extra, guess
        )
        self.st.lost_air += lost
        self.st.from_plate += gained
        return x_mid, x_end

    def _joint_step(
        self,
        fs: _FastSet,
        t0: float,
        h: float,
        slow: np.ndarray,
        flux0: np.ndarray,
        run: _Pass,
        pred: tuple[np.ndarray, np.ndarray],
    ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """The slow set's TR-BDF2 step solved together with the fast set's linear response
        to the slow side's departure from the prediction ``pred`` (the slow values
        predicted at the two stages): on the fast rows deposited at ``t0`` the unknowns are
        that response, ``d`` (0 at ``t0``), with ``C dd/dt = (K - D) [d, T_S] - K_FS
        T_S,pred``, the conductances and air of ``t0`` (the elements deposited in the step
        add to the explicit pass only). Returns the stages' values, the slow rows'
        temperatures and the fast rows' ``d``, and the prediction at the fast-slow
        contacts' slow ends; books both sides' air and plate. ``flux0``, ``pred`` and the
        fast rows of the state's temperatures are overwritten (the step's own)."""
        st, na0, n_old = self.st, len(flux0), fs.n_old
        old = fs.index[:n_old]
        row, col, val = fs.fs_row, fs.fs_col, fs.fs_val
        seen = (pred[0][col], pred[1][col])
        extra = fs.slow_view(run, h, na0)
        for src, p in zip(extra, seen, strict=True):
            src[old] -= np.bincount(row, val * p, minlength=fs.m)[:n_old]
        air, gp = st.air(na0), st.gp[:na0].copy()
        air0, gp0 = fs.start["air"][:n_old], fs.start["gp"][:n_old]
        air[old], gp[old] = air0, gp0
        diag_now = st.diag[old]
        st.diag[old] = fs.start["diag"][:n_old]  # (back after the solves)
        k_sums = -0.5 * (st.diag[:na0] - gp - air)
        air[old], gp[old] = 0.0, 0.0  # (the response has no source of its own)
        T0 = st.T[:na0]
        T0[old], flux0[old], pred[0][old], pred[1][old] = 0.0, 0.0, 0.0, 0.0
        system = ImplicitSystem(
            self.capacity[:na0],
            air,
            gp,
            self.t_amb,
            self.joint_solver(st.diag[:na0], k_sums, old),
            weight=slow.astype(float),
            loops=self.loops,
        )
        g = TRBDF2_GAMMA * h
        plate = (self.plate(t0), self.plate(t0 + g), self.plate(t0 + h))
        try:
            x_mid, x_end, lost, gained = trbdf2_step(system, T0, h, plate, flux0, extra, pred)
        finally:
            st.diag[old] = diag_now
        mean = TRBDF2_Q0 * h * x_mid[old] + TRBDF2_Q1 * h * x_end[old]
        self.st.lost_air += lost + float(air0 @ mean)
        self.st.from_plate += gained - float(gp0 @ mean)
        return x_mid, x_end, seen

    def whole_step(self, t0: float, h: float) -> None:
        """A TR-BDF2 step of every deposited element, nothing being fast: a pause of the
        print longer than the fast window (after the print the cooldown takes over)."""
        na = self.st.na
        self.prev_quad = None  # (the next macro step does not continue this one's curve)
        slow = np.ones(na, bool)
        solve = self.cg_solver(na, slow)
        self.prev_t, self.prev_T = t0, self.st.T.copy()
        before = self.prev_T[:na]
        x_mid, x_end = self.slow_step(t0, h, slow, solve, self.flux(na, t0))
        self.st.T[:na] = x_end
        if self.record is not None:
            a, b = self.quadratic(before, x_mid, x_end, h)
            mid = self.along(before, a, b, 0.5 * h)
            printing = t0 < self.schedule.print_end
            self.record.step(t0, h, before, x_end, printing=printing, mid=mid)
        self.st.steps += 1

    # ------------------------------------------------------------------ fast set
    def _prediction(self, at_t0: np.ndarray, t0: float) -> tuple[np.ndarray, np.ndarray]:
        """Rate and curvature along which the fast set first sees the slow one: the secant
        of the last step; with one coupling pass, the last step's quadratic continued
        where the element was slow in it."""
        na0 = len(at_t0)
        if self.prev_t is None:
            return np.zeros(na0), np.zeros(na0)
        quad = self.prev_quad if self.params.multirate_passes == 1 else None
        if self.compiled is not None:  # (the same arithmetic in one pass)
            a, b, h, slow = quad or (np.zeros(0), np.zeros(0), 0.0, np.zeros(0, bool))
            prev = self.prev_T[:na0]
            return self.compiled.predicted(at_t0, prev, t0 - self.prev_t, (a, b), h, slow)
        seen = self.prev_T[:na0] > 0  # deposited at the start of the last step
        rate = np.where(seen, (at_t0 - self.prev_T[:na0]) / (t0 - self.prev_t), 0.0)
        curvature = np.zeros(na0)
        if quad is not None:
            a, b, h, slow = quad
            k = len(slow)
            rate[:k] = np.where(slow, a + 2.0 * b * h, rate[:k])
            curvature[:k] = np.where(slow, b, 0.0)
        return rate, curvature

    def macro_step(
        self,
        t0: float,
        t1: float,
        first_recent: int,
        n_next: int,
        t2: float | None = None,
    ) -> None:
        """Fast set by explicit steps and slow set by TR-BDF2, coupled, then refluxing.

        The fast set sees the slow one along a predicted trajectory (:meth:`_prediction`)
        and the slow set is solved against it; with two passes the fast set is stepped
        again along the slow set's new trajectory (the quadratic through its three TR-BDF2
        values) and the slow set solved again. (One pass along a secant was up to 1.8 K off
        at 0.5 s macro steps; along the continued quadratic at 0.25 s it is within 0.3 K,
        as two passes at 0.35 s: docs/performance.md.)

        With ``t2`` a second macro step ``[t1, t2]`` follows with the same fast set (built
        for both: ``n_next`` is the pair's), and the fast set's sub-record is taken and put
        back and the whole record stepped once for the pair, on the quadratic through the
        temperatures at ``t0``, ``t1`` and ``t2``.
        """
        T, na0 = self.st.T, self.st.na
        first_ringed = int(np.searchsorted(self.dep_time, t0 - self.ring_window, side="left"))
        fs = _FastSet(self, first_recent, n_next, first_ringed)
        sub, start = self._coupled_step(fs, t0, t1, None)
        mid = None
        if t2 is not None:
            self._pair_middle(t1)
            fs.next_step()
            mid = self._coupled_step(fs, t1, t2, sub)[1][:na0]
        if self.record is not None and sub is not None:
            # crossings on the slow elements' quadratic and the fast ones' chord (their
            # contacts among themselves are the sub-record's); over a pair, on the
            # quadratic through its three macro-step boundaries
            h = (t1 if t2 is None else t2) - t0
            if mid is None:
                a, b, _, _ = self.prev_quad
                fast = fs.index[: fs.n_old]
                mid = self.along(start, a, b, 0.5 * h)
                mid[fast] = 0.5 * (start[fast] + T[fast])
            printing = t0 < self.schedule.print_end
            self.record.step(t0, h, start, T[:na0], printing=printing, mid=mid)
            self.record.put(fs.index, sub)

    def _coupled_step(
        self, fs: _FastSet, t0: float, t1: float, sub: ElementRecord | None
    ) -> tuple[ElementRecord | None, np.ndarray]:
        """One macro step of the fast set ``fs`` and the slow set (see :meth:`macro_step`);
        returns the sub-record (taken here if ``sub`` is None) and the temperatures of
        the elements deposited at ``t0``, then (the next step's prediction starts from
        them: ``prev_t``, ``prev_T``)."""
        T, na0 = self.st.T, self.st.na
        h = t1 - t0
        if self.observers.macro_step is not None:
            self.observers.macro_step(fs.m, na0)
        slow = np.ones(na0, bool)
        slow[fs.index[: fs.n_old]] = False
        flux0 = self.flux(na0, t0)
        before = T.copy()
        at_t0 = before[:na0]
        rate, curvature = self._prediction(at_t0, t0)
        fs.record_events(t0, t1)  # deposit this step's elements (global state)
        joint = JOINT_COUPLING and self.params.multirate_passes == 1
        # (held fast rows: their conductances to the slow ones enter the solver's sums)
        to_fast = None if joint else np.bincount(fs.fs_col, fs.fs_val, minlength=na0)
        solver = None if to_fast is None else self.cg_solver(na0, slow, to_fast)
        if sub is None and self.record is not None:
            sub = self.record.take(fs.index)
        energy0 = (self.st.lost_air, self.st.from_plate)
        # first guesses of the slow solves: the predicted trajectory at the two stages
        g = TRBDF2_GAMMA * h
        guess: tuple[np.ndarray, np.ndarray] | None = (
            self.along(at_t0, rate, curvature, g),
            self.along(at_t0, rate, curvature, h),
        )
        eps = EVENT_RESOLUTION
        out = self.schedule.output_times
        frame_times = out[(out > t0 + eps) & (out < t1 - eps)]
        passes = (True,) if self.params.multirate_passes == 1 else (False, True)
        for final in passes:
            self.st.lost_air, self.st.from_plate = energy0
            run = fs.run(t0, t1, rate, curvature, sub if final else None, frame_times)
            if joint:
                x_mid, x_end, seen = self._joint_step(fs, t0, h, slow, flux0, run, guess)
                continue
            assert solver is not None
            x_mid, x_end = guess = self.slow_step(
                t0, h, slow, solver, flux0, fs.slow_view(run, h, na0), guess
            )
            if not final:
                rate, curvature = self.quadratic(at_t0, x_mid, x_end, h)
        # refluxing: the fast set sent heat against the predicted slow temperatures, the
        # slow set took it in against its own; the difference goes back to the fast side
        q0, q1 = TRBDF2_Q0 * h, TRBDF2_Q1 * h
        col, val = fs.fs_col, fs.fs_val
        taken = q0 * (at_t0[col] + x_mid[col]) + q1 * x_end[col]
        sent = at_t0[col] * h + rate[col] * (0.5 * h * h) + curvature[col] * run.w2
        tf = run.temperature
        old, zero = fs.index[: fs.n_old], np.zeros(fs.n_old)
        if joint:  # what the fast side's response saw of the slow side's departure
            sent += q0 * (x_mid[col] - seen[0]) + q1 * (x_end[col] - seen[1])
            tf[: fs.n_old] += x_end[old]
            response = self.quadratic(zero, x_mid[old], x_end[old], h)
        tf += np.bincount(fs.fs_row, val * (taken - sent), minlength=fs.m) * fs.w_end
        # frames inside the step: the fast set as stepped, the slow set along its quadratic
        a, b = self.quadratic(at_t0, x_mid, x_end, h)
        self.prev_quad = (a, b, h, slow)
        for tau, snapshot in zip(frame_times, run.frames, strict=True):
            s_ = tau - t0
            shown = np.full(self.n, np.nan)
            shown[:na0] = self.along(at_t0, a, b, s_)  # (the fast rows overwritten next)
            shown[fs.index] = snapshot
            if joint:  # the fast side's response on its quadratic through 0 at t0
                shown[old] += self.along(zero, *response, s_)
            shown[int(np.searchsorted(self.dep_time, tau + eps, side="right")) :] = np.nan
            self.sink.write(float(tau), shown, self.plate(float(tau)))
        T[:na0] = x_end  # (the fast rows overwritten next)
        T[fs.index] = tf
        self.st.steps += run.steps + 1
        self.prev_t, self.prev_T = t0, before
        return sub, at_t0

    def _pair_middle(self, t: float) -> None:
        """What the driver does between two macro steps, at ``t`` inside a pair: the frame
        and the progress; no safe point (the sub-record is out)."""
        self.write_frame(t, inside_pair=True)
        if self.observers.progress is not None:
            self.observers.progress(t)

    # ------------------------------------------------------------------ driver
    def write_frame(self, t: float, inside_pair: bool = False) -> None:
        """The frame at ``t`` if one is due (``inside_pair``: the elements deposited at
        ``t`` are not yet, and shown at their deposition temperature, as the driver shows
        them having deposited them)."""
        eps, times = EVENT_RESOLUTION, self.schedule.output_times
        k = int(np.searchsorted(times, t - eps))
        if k < len(times) and abs(times[k] - t) <= eps:
            shown = self.st.shown()
            if inside_pair:
                b = int(np.searchsorted(self.dep_time, t + eps, side="right"))
                shown[self.st.na : b] = self.dep_temp[self.st.na : b]
            self.sink.write(float(t), shown, self.plate(t))

    def run(self) -> Handover | None:
        eps, p, sched, st = EVENT_RESOLUTION, self.params, self.schedule, self.st
        progress = self.observers.progress
        macro = self.macro
        ladder_cap = max(macro, p.output_interval_cooling)
        while True:
            t, h_ladder = self.t, self.h_ladder
            if self.observers.safe_point is not None:
                self.observers.safe_point(t)
            st.set_convection(t)
            b = int(np.searchsorted(self.dep_time, t + eps, side="right"))
            if b > st.na:
                a = st.na
                st.deposit(b)
                if self.record is not None:
                    self.record.activate(slice(a, b), st.T, t)
            self.write_frame(t)
            if progress is not None:
                progress(t)
            if t >= sched.end - eps:
                return None
            next_hard = float(self.hard_times[np.searchsorted(self.hard_times, t + eps, "right")])
            first_recent = int(np.searchsorted(self.dep_time, t - self.hot_window, side="left"))
            t1 = t + macro
            if t1 + 0.5 * macro >= next_hard:
                # never longer than a macro step: the last two before a hard time share it
                remaining = next_hard - t
                t1 = next_hard if remaining <= macro + eps else t + 0.5 * remaining
            n_next = int(np.searchsorted(self.dep_time, t1 - eps, side="left"))
            t_end = t1
            if n_next > first_recent:
                pair = self._pair_end(t, t1, next_hard)
                if pair is not None:
                    t_end, n_next = pair
                self.macro_step(t, t1, first_recent, n_next, None if pair is None else t_end)
                self.h_ladder = macro
            elif st.na == self.n and t >= sched.print_end:
                # nothing fast any more and the network fixed: growing steps to the end
                return Handover(t, macro)
            else:
                # nothing fast during a pause of the print: all deposited elements take one
                # TR-BDF2 step, the steps growing geometrically while nothing happens
                out = sched.output_times
                next_frame = float(out[min(np.searchsorted(out, t + eps, "right"), len(out) - 1)])
                limit = min(next_hard, next_frame, float(self.dep_time[st.na]))
                t1 = limit if t + 1.5 * h_ladder >= limit else t + h_ladder
                grow = t1 - t == h_ladder
                self.whole_step(t, t1 - t)
                if grow:
                    self.h_ladder = min(IMPLICIT_GROWTH * h_ladder, ladder_cap)
                t_end = t1
            self.t = t_end

    def _pair_end(self, t: float, t1: float, next_hard: float) -> tuple[float, int] | None:
        """The end of a second macro step that shares the fast set of ``[t, t1]``, and the
        elements deposited by then, if there is one (None): two full macro steps, before
        the next hard time (the driver would not shorten the second), both printing with
        something fast (``PAIRED_STEPS``)."""
        macro, eps = self.macro, EVENT_RESOLUTION
        if not PAIRED_STEPS or t1 != t + macro or t + 2.5 * macro >= next_hard:
            return None
        t2 = t1 + macro
        if t2 > self.schedule.print_end - eps:
            # after the print the fast set only shrinks, and a pair holds its first step's
            # set: elements leave it in batches of two steps, and the just-slow ones' frames
            # (the exposed top, 4.5 s old) were 0.30 K off the fine reference instead of
            # 0.15 K (tests/test_multirate.py's paired test; docs/performance.md)
            return None
        first_recent = int(np.searchsorted(self.dep_time, t1 - self.hot_window, side="left"))
        n_pair = int(np.searchsorted(self.dep_time, t2 - eps, side="left"))
        return (t2, n_pair) if n_pair > first_recent else None

    _RUN_STATE = ("t", "h_ladder", "prev_t", "prev_T", "prev_quad")

    def snapshot(self) -> dict:
        return {name: getattr(self, name) for name in self._RUN_STATE}

    def restore(self, snapshot: dict) -> None:
        for name in self._RUN_STATE:
            setattr(self, name, snapshot[name])


class Multirate:
    """Method ``"multirate"`` (see the module docstring): steps the print, then hands over
    to the implicit cooldown once nothing is fast any more. Radiation is not supported (it
    is not linear)."""

    def __call__(self, problem: Problem, observers: Observers, state: State) -> _Multirate:
        return _Multirate(problem, observers, state)
