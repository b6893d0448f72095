"""The numerical kernels the stepping methods share: Heun's explicit steps, forward Euler's,
one TR-BDF2 step, sparse products without allocation and the implicit solvers.

A kernel knows nothing of depositions, frames or methods: it steps the arrays it is given.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..records import ElementRecord

#: Implicit systems up to this many elements are solved by sparse LU, larger ones by CG.
DIRECT_SOLVE_LIMIT = 20_000  # LU fill of 3D parts grows fast: ~0.2 GB at 20,000
#: TR-BDF2 (Bank et al. 1985; Hosea & Shampine 1996): trapezoidal rule to t + gamma h,
#: then BDF2 to t + h; second order and L-stable, so stiff transients are damped where
#: Crank-Nicolson would let them ring at large steps.
TRBDF2_GAMMA = 2.0 - math.sqrt(2.0)
TRBDF2_W = (1.0 - TRBDF2_GAMMA) / (2.0 - TRBDF2_GAMMA)
TRBDF2_A = 1.0 / (TRBDF2_GAMMA * (2.0 - TRBDF2_GAMMA))
TRBDF2_B = (1.0 - TRBDF2_GAMMA) ** 2 / (TRBDF2_GAMMA * (2.0 - TRBDF2_GAMMA))
#: TR-BDF2 as a quadrature of the fluxes over a step of length 1 (nodes t0, t0 + gamma h,
#: t0 + h): the energy an implicit element takes in is exactly these weights times them.
TRBDF2_Q0 = TRBDF2_A * TRBDF2_GAMMA / 2
TRBDF2_Q1 = TRBDF2_W
#: Heun's steps per step of the records (bond and Tg crossings, healing, peaks): they
#: interpolate within a step, so they need not see every one (docs/performance.md).
RECORD_STRIDE = 2
#: Relative residual of the conjugate-gradient solves (their residual's power is put back,
#: so the energy balance closes at any tolerance; 1e-9 moved a constant table off the
#: untabled run by 1.05e-9 K, over what tests/test_enthalpy.py allows).
CG_TOLERANCE = 1e-10
#: A solve's local first pass (:class:`LocalRows`): the residual on its rows reduced so
#: many times, in at most so many iterations (docs/performance.md).
LOCAL_REDUCTION, LOCAL_MAXITER = 1000.0, 8


@dataclass(frozen=True, eq=False)
class Operator:
    """``C dT/dt = K T - D T + f(s)`` on the first ``n`` elements of a state, what the
    explicit kernels step.

    ``K T`` comes from ``add_k`` (on the whole state; elements beyond ``n`` are held),
    ``w = 1/C`` (0 for elements not yet deposited), ``D = diag`` and ``f(s) = fixed + gp
    T_plate(s) + lin s + quad s^2``; ``air`` are the convective conductances, W/K (their
    exchange with air at ``t_amb`` is in ``fixed``; ``air`` books it).
    """

    add_k: Callable[[np.ndarray, np.ndarray], None]
    n: int
    w: np.ndarray
    diag: np.ndarray
    fixed: np.ndarray
    gp: np.ndarray
    air: np.ndarray
    t_amb: float
    lin: np.ndarray | None = None
    quad: np.ndarray | None = None
    radiation: np.ndarray | None = None  # W/K^4 of the first n elements (Euler only)
    enthalpy: tuple | None = None  # (Enthalpy, mass (n,) kg): cp(T), Euler only
    conduction: Callable[[np.ndarray, np.ndarray], None] | None = None  # k(T), Euler only


class _Forcing:
    """``f(s) = gp T_plate(s) + fixed + (quad s + lin) s`` of an operator, into ``out``
    (the constant part once while the plate is at its set temperature)."""

    def __init__(self, op: Operator, plate: np.ndarray):
        n = op.n
        self.gv, self.fixed = op.gp[:n], op.fixed[:n]
        self.base = self.gv * plate[0] + self.fixed if np.all(plate == plate[0]) else None
        poly = op.lin is not None and op.quad is not None
        self.lin, self.quad = (op.lin[:n], op.quad[:n]) if poly else (None, None)
        self.poly = np.empty(n) if poly else None

    def __call__(self, out: np.ndarray, plate: float, s: float) -> None:
        if self.base is not None:
            out[:] = self.base
        else:
            np.multiply(self.gv, plate, out=out)
            out += self.fixed
        if self.poly is not None:
            np.multiply(self.quad, s, out=self.poly)
            np.add(self.poly, self.lin, out=self.poly)
            np.multiply(self.poly, s, out=self.poly)
            out += self.poly


class _Strided:
    """The record's steps over every :data:`RECORD_STRIDE` explicit steps and the last."""

    def __init__(self, record: ElementRecord | None, m: int, offsets: np.ndarray, t_ref: float):
        self.record, self.m, self.offsets, self.t_ref = record, m, offsets, t_ref
        self.first, self.before = 0, np.empty(0)

    def __call__(self, i: int, before: np.ndarray, after: np.ndarray, printing: bool) -> None:
        if self.record is None:
            return
        if i % RECORD_STRIDE == 0:
            self.first, self.before = i, before.copy()
        if (i + 1) % RECORD_STRIDE == 0 or i == self.m - 1:
            t0, offsets = self.t_ref + self.offsets[self.first], self.offsets
            span = float(offsets[i + 1] - offsets[self.first])
            self.record.step(t0, span, self.before, after, printing=printing)


def heun_steps(
    op: Operator,
    T: np.ndarray,
    plate: np.ndarray,
    offsets: np.ndarray,
    t_ref: float,
    record: ElementRecord | None,
    printing: bool,
) -> tuple[float, float, np.ndarray]:
    """Heun steps of ``op`` on ``T`` (in place), from ``offsets[0]`` to ``offsets[-1]`` in
    equal steps; ``plate`` is the plate temperature at the offsets.

    Heun's method, the explicit trapezoidal rule: ``T* = T + dt F(T, s)``, ``T1 = T + dt
    (F(T, s) + F(T*, s + dt)) / 2``, second order and conservative as a mean of fluxes.
    ``record`` follows every :data:`RECORD_STRIDE` steps and the last (a step's start at
    ``t_ref + s``).

    Returns
    -------
    float, float, ndarray
        Energy lost to air and gained from the plate over the steps, J, with the very
        fluxes of the steps; and the sum of ``T + T*`` over the steps, shape (n,) (``dt / 2``
        times it is each element's temperature integrated over the steps).
    """
    n, add_k = op.n, op.add_k
    m = len(offsets) - 1
    dt = float(offsets[1] - offsets[0])
    Tv, wv, dv, gv = T[:n], op.w[:n], op.diag[:n], op.gp[:n]
    k1, k2, before, trial, scratch = (np.empty(n) for _ in range(5))
    sums = np.zeros(n)  # sum of T + T* over the steps (the energy accounts)
    f_end = np.empty(n)
    forcing, follow = _Forcing(op, plate), _Strided(record, m, offsets, t_ref)
    forcing(f_end, plate[0], offsets[0])
    f_start = np.empty(n)
    dtw = dt * wv
    for i in range(m):
        f_start, f_end = f_end, f_start
        forcing(f_end, plate[i + 1], offsets[i + 1])
        before[:] = Tv
        _increment(k1, add_k, T, dv, f_start, dtw, scratch)
        np.add(before, k1, out=trial)
        Tv[:] = trial  # the second stage sees the whole state at the trial values
        _increment(k2, add_k, T, dv, f_end, dtw, scratch)
        k2 += k1
        k2 *= 0.5
        np.add(before, k2, out=Tv)
        sums += before
        sums += trial
        follow(i, before, Tv, printing)
    lost, gained = _heun_books(dt, m, op.air[:n], gv, sums, plate, op.t_amb)
    return lost, gained, sums


#: The third-order strong-stability-preserving Runge-Kutta method (Shu & Osher 1988):
#: ``u1 = T + dt F(T, s)``, ``u2 = 3/4 T + 1/4 (u1 + dt F(u1, s + dt))``, ``T1 = 1/3 T +
#: 2/3 (u2 + dt F(u2, s + dt/2))``: Simpson's weights 1/6, 1/6, 2/3 on the three stages, so
#: as conservative as Heun's, stable to 1.26 times the forward-Euler limit.
RK3_THIRD, RK3_TWO_THIRDS, RK3_FOUR_THIRDS = 1.0 / 3.0, 2.0 / 3.0, 4.0 / 3.0


def rk3_steps(
    op: Operator,
    T: np.ndarray,
    plate: np.ndarray,
    offsets: np.ndarray,
    t_ref: float,
    record: ElementRecord | None,
    printing: bool,
) -> tuple[float, float, np.ndarray]:
    """As :func:`heun_steps`, by the third-order method above (the plate linear over each
    step: its value at the middle is the mean of the ends). The sum returned is of ``(T +
    u1 + 4 u2) / 3``: ``dt / 2`` times it is each element's temperature integrated over the
    steps, as the fluxes of the steps see it."""
    n, add_k = op.n, op.add_k
    m = len(offsets) - 1
    dt = float(offsets[1] - offsets[0])
    Tv, wv, dv, gv = T[:n], op.w[:n], op.diag[:n], op.gp[:n]
    k, before, f, scratch = (np.empty(n) for _ in range(4))
    sums = np.zeros(n)
    forcing, follow = _Forcing(op, plate), _Strided(record, m, offsets, t_ref)
    dtw = dt * wv
    for i in range(m):
        s0, s1 = offsets[i], offsets[i + 1]
        before[:] = Tv
        forcing(f, plate[i], s0)
        _increment(k, add_k, T, dv, f, dtw, scratch)
        np.add(before, k, out=Tv)  # u1
        _sum_third(sums, before, Tv, scratch)
        forcing(f, plate[i + 1], s1)
        _increment(k, add_k, T, dv, f, dtw, scratch)
        _combine(Tv, k, before, 0.75, 0.25, scratch)  # u2
        np.multiply(Tv, RK3_FOUR_THIRDS, out=scratch)
        sums += scratch
        forcing(f, 0.5 * (plate[i] + plate[i + 1]), 0.5 * (s0 + s1))
        _increment(k, add_k, T, dv, f, dtw, scratch)
        _combine(Tv, k, before, RK3_THIRD, RK3_TWO_THIRDS, scratch)
        follow(i, before, Tv, printing)
    lost, gained = _heun_books(dt, m, op.air[:n], gv, sums, plate, op.t_amb)
    return lost, gained, sums


def _sum_third(sums: np.ndarray, a: np.ndarray, b: np.ndarray, scratch: np.ndarray) -> None:
    """``sums += a / 3; sums += b / 3`` (in that order)."""
    np.multiply(a, RK3_THIRD, out=scratch)
    sums += scratch
    np.multiply(b, RK3_THIRD, out=scratch)
    sums += scratch


def _combine(
    u: np.ndarray, k: np.ndarray, before: np.ndarray, a: float, b: float, scratch: np.ndarray
) -> None:
    """``u = a before + b (u + k)`` in place (``k`` overwritten)."""
    np.add(u, k, out=k)
    k *= b
    np.multiply(before, a, out=scratch)
    np.add(scratch, k, out=u)


def _heun_books(dt, m, air, gp, sums, plate, t_amb) -> tuple[float, float]:  # noqa: ANN001
    """Energy lost to air and gained from the plate over ``m`` Heun steps, J, from the sum
    of ``T + T*`` (the very fluxes of the steps)."""
    lost = 0.5 * dt * (float(air @ sums) - 2 * m * t_amb * float(air.sum()))
    gained = (
        0.5 * dt * (float(gp.sum()) * float(plate[:-1].sum() + plate[1:].sum()) - float(gp @ sums))
    )
    return lost, gained


def _first_stage(  # noqa: ANN001
    rate, rhs, start, capacity, g, T, flux0, c_air, t_amb, gp, tp_mid, extra
) -> None:
    """TR-BDF2's rate ``flux0 / C``, first stage's right-hand side and (``start`` not
    empty) first guess ``T + g rate``, into the arrays given (``extra`` empty or the
    stage's source)."""
    np.divide(flux0, capacity, out=rate)
    rhs[:] = capacity / g * T + 0.5 * (flux0 + c_air * t_amb + gp * tp_mid)
    if len(extra):
        rhs += 0.5 * extra
    if len(start):
        start[:] = T + g * rate


def _second_stage(  # noqa: ANN001
    rhs, guess_end, capacity, wh, x_mid, T, c_air, t_amb, gp, tp1, extra, rate, h_g, guess
) -> None:
    """Half the second stage's right-hand side, and its first guess: the guessed
    trajectory's error at the first stage grown linearly to the end (``guess`` the two
    stages' guesses), else ``x_mid + h_g rate``."""
    r = capacity / wh * (TRBDF2_A * x_mid - TRBDF2_B * T) + c_air * t_amb + gp * tp1
    if len(extra):
        r += extra
    np.multiply(0.5, r, out=rhs)
    if len(guess[0]):
        guess_end[:] = guess[1] + (x_mid - guess[0]) / TRBDF2_GAMMA
    else:
        guess_end[:] = x_mid + h_g * rate


def _step_books(  # noqa: ANN001
    dev_air, dev_plate, weighted, T, x_mid, x_end, t_amb, plate_mean, c_air, gp, weight
) -> None:
    """The step's mean temperature (its quadrature) less ambient, the plate's mean less
    it, and (``weight`` not empty) the booked rows' air and plate conductances."""
    mean_t = TRBDF2_Q0 * (T + x_mid) + TRBDF2_Q1 * x_end
    np.subtract(mean_t, t_amb, out=dev_air)
    np.subtract(plate_mean, mean_t, out=dev_plate)
    if len(weight):
        np.multiply(weight, c_air, out=weighted[0])
        np.multiply(weight, gp, out=weighted[1])


def _cg_start(
    inv: np.ndarray,
    x: np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
    coef: np.ndarray,
    x0: np.ndarray,
    held: np.ndarray,
) -> None:
    """``inv = 1 / coef``, ``x = p = x0`` and ``q = coef p``; ``inv``, ``x`` and ``p`` 0 on
    the rows ``held``."""
    np.divide(1.0, coef, out=inv)
    x[:] = x0
    inv[held], x[held] = 0.0, 0.0
    p[:] = x
    np.multiply(coef, p, out=q)


def _cg_residual(
    r: np.ndarray, z: np.ndarray, b: np.ndarray, q: np.ndarray, inv: np.ndarray, held: np.ndarray
) -> None:
    """``r = b - q`` with ``q`` 0 on the rows ``held``, and ``z = inv r``."""
    q[held] = 0.0
    np.subtract(b, q, out=r)
    np.multiply(inv, r, out=z)


def _cg_direction(
    p: np.ndarray, z: np.ndarray, beta: float, first: bool, coef: np.ndarray, q: np.ndarray
) -> None:
    """``p = beta p + z`` (``p = z`` the first time) and ``q = coef p``."""
    if first:
        p[:] = z
    else:
        p *= beta
        p += z
    np.multiply(coef, p, out=q)


def _cg_update(
    x: np.ndarray,
    r: np.ndarray,
    p: np.ndarray,
    q: np.ndarray,
    alpha: float,
    inv: np.ndarray,
    z: np.ndarray,
) -> None:
    """``x += alpha p``, ``r -= alpha q``, ``z = inv r`` (``q`` overwritten)."""
    x += np.multiply(p, alpha, out=z)
    r -= np.multiply(q, alpha, out=q)
    np.multiply(inv, r, out=z)


@dataclass(eq=False)
class LocalRows:
    """Rows of a solve where its first residual sits (multirate's slow rows around the fast
    set, where the new depositions' heat makes the predicted guess wrong): :func:`jacobi_cg`
    first reduces the residual there by conjugate gradients on these rows alone (the others
    held at the guess), then iterates on all rows from what that leaves, to the same
    stopping rule. A pass over a few thousand rows is a few per cent of a product of the
    whole part's, and it takes about two of the whole part's iterations.

    ``half_k`` is the solve's ``-K/2`` (all its rows), ``rows`` the local rows and
    ``touched`` them and their free neighbours (whose residual the pass changes), both
    sorted and free of held rows; ``pad`` is zero and as long as ``half_k`` has columns.
    """

    half_k: sp.csr_array
    rows: np.ndarray
    touched: np.ndarray
    pad: np.ndarray
    sliced: tuple | None = None  # (numpy's pass) half_k's rows `rows` and `touched`


def _local_cg(
    local: LocalRows, coef: np.ndarray, inv: np.ndarray, x: np.ndarray, r: np.ndarray, z: np.ndarray
) -> int:
    """:class:`LocalRows`' first pass: Jacobi-preconditioned CG on ``local.rows`` from the
    residual ``r`` of ``x`` (``z = inv r``), then ``x``, ``r`` and ``z`` updated on every
    row the change reaches; returns the iterations."""
    rows, touched, pad = local.rows, local.touched, local.pad
    if local.sliced is None:
        local.sliced = (local.half_k[rows], local.half_k[touched])
    k_rows, k_touched = local.sliced
    c_rows, i_rows = coef[rows], inv[rows]
    r_l = r[rows]
    d, p = np.zeros(len(rows)), np.zeros(len(rows))
    target = float(np.sqrt(r_l @ r_l)) / LOCAL_REDUCTION
    rho_prev, it = 0.0, 0
    while it < LOCAL_MAXITER and float(np.sqrt(r_l @ r_l)) >= target:
        z_l = i_rows * r_l
        rho = float(r_l @ z_l)
        if rho == 0.0:
            break
        p = z_l if it == 0 else z_l + (rho / rho_prev) * p
        pad[rows] = p
        q = c_rows * p + k_rows @ pad
        alpha = rho / float(p @ q)
        d += alpha * p
        r_l -= alpha * q
        rho_prev, it = rho, it + 1
    pad[rows] = d
    x[rows] += d
    r[touched] -= coef[touched] * pad[touched] + k_touched @ pad
    z[touched] = inv[touched] * r[touched]
    pad[rows] = 0.0
    return it


@dataclass(frozen=True)
class ImplicitLoops:
    """The element-wise passes of the implicit steps: :func:`jacobi_cg`'s ``start(inv, x, p,
    q, coef, x0, held)``, ``residual(r, z, b, q, inv, held)``, ``direction(p, z, beta,
    first, coef, q)`` and ``update(x, r, p, q, alpha, inv, z)``, and
    :func:`trbdf2_step`'s ``first``, ``second`` and ``books``, as the functions above, and
    :class:`LocalRows`' pass, ``local(local, coef, inv, x, r, z)``:
    numpy's here, one compiled loop each in :mod:`gcode_dem.stepping.compiled` (the same
    arithmetic in the same order, so the same results to the bit); ``matvec``, the CSR
    kernel of their products (:func:`product_adder`'s; None: scipy's)."""

    start: Callable[..., None] = _cg_start
    residual: Callable[..., None] = _cg_residual
    direction: Callable[..., None] = _cg_direction
    update: Callable[..., None] = _cg_update
    first: Callable[..., None] = _first_stage
    second: Callable[..., None] = _second_stage
    books: Callable[..., None] = _step_books
    matvec: Callable[..., None] | None = None
    local: Callable[..., int] = _local_cg


NUMPY_LOOPS = ImplicitLoops()
_NONE = np.zeros(0)  # (an absent source or guess, for the loops)
_NO_ROWS = np.zeros(0, np.int64)  # (no rows held)


@dataclass(frozen=True, eq=False)
class ImplicitSystem:
    """``C dT/dt = (K - D) T + air T_amb + gp T_plate`` as the TR-BDF2 step sees it.

    ``solve(step, rhs, guess)`` solves ``(C/step + (D - K)/2) x = rhs``; ``weight``
    selects the elements whose exchange with air and plate is booked (all by default);
    ``loops``, the step's element-wise passes (:class:`ImplicitLoops`).
    """

    capacity: np.ndarray
    air: np.ndarray
    gp: np.ndarray
    t_amb: float
    solve: Callable[[float, np.ndarray, np.ndarray | None], np.ndarray]
    weight: np.ndarray | None = None
    loops: ImplicitLoops = NUMPY_LOOPS


def trbdf2_step(
    system: ImplicitSystem,
    T: np.ndarray,
    h: float,
    plate: tuple[float, float, float],
    flux0: np.ndarray,
    extra: tuple[np.ndarray, np.ndarray] | None = None,
    guess: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """One TR-BDF2 step of ``C dT/dt = (K - D) T + c_air T_amb + gp T_plate (+ extra)``.

    Trapezoidal rule to ``gamma h``, then BDF2 to ``h`` (second order, L-stable).
    ``flux0`` is the right-hand side at the start, ``plate`` the plate temperature at the start, at
    ``gamma h`` and at ``h``; ``extra`` adds source terms (W) to the stage-1 trapezoid mean
    and to stage 2; ``guess`` are first guesses of the two stages' solutions.

    Returns
    -------
    x_mid, x_end, lost_to_air, from_plate
        Temperatures at ``gamma h`` and ``h``, and the energies of the step, J: TR-BDF2 is
        the quadrature ``q0 (F0 + F_mid) + q1 F_end`` of the fluxes.
    """
    capacity, c_air, gp, t_amb = system.capacity, system.air, system.gp, system.t_amb
    solve, weight, loops = system.solve, system.weight, system.loops
    g, wh = TRBDF2_GAMMA * h, TRBDF2_W * h
    tp0, tp_mid, tp1 = plate
    n = len(T)
    rate, rhs, start = np.empty(n), np.empty(n), np.empty(n if guess is None else 0)
    sources = (_NONE, _NONE) if extra is None else extra
    loops.first(rate, rhs, start, capacity, g, T, flux0, c_air, t_amb, gp, tp_mid, sources[0])
    x_mid = solve(g, rhs, start if guess is None else guess[0])
    # stage 2: C (x - (a x_mid - b T)) / (w h) = (K - D) x + f(t + h); its guess the
    # guessed trajectory's error at gamma h, now known, grown linearly to h (6 % fewer
    # conjugate-gradient iterations of the slow set than the guess alone)
    guess_end = np.empty(n)
    guesses = (_NONE, _NONE) if guess is None else guess
    loops.second(
        rhs, guess_end, capacity, wh, x_mid, T, c_air, t_amb, gp, tp1, sources[1], rate,
        h - g, guesses,
    )  # fmt: skip
    x_end = solve(2 * wh, rhs, guess_end)
    q0, q1 = TRBDF2_Q0, TRBDF2_Q1
    dev_air, dev_plate = np.empty(n), np.empty(n)
    booked = (np.empty(n), np.empty(n)) if weight is not None else (c_air, gp)
    plate_mean = q0 * (tp0 + tp_mid) + q1 * tp1
    loops.books(
        dev_air, dev_plate, booked, T, x_mid, x_end, t_amb, plate_mean, c_air, gp,
        _NONE if weight is None else weight,
    )  # fmt: skip
    lost = h * float(booked[0] @ dev_air)
    gained = h * float(booked[1] @ dev_plate)
    return x_mid, x_end, lost, gained


def _increment(
    out: np.ndarray,
    add_k: Callable[[np.ndarray, np.ndarray], None],
    T: np.ndarray,
    diag: np.ndarray,
    forcing: np.ndarray,
    dtw: np.ndarray,
    scratch: np.ndarray,
) -> None:
    """``out = dt/C (K T - D T + f)`` on the deposited prefix (the length of ``out``)."""
    out[:] = forcing
    add_k(T, out)
    np.multiply(diag, T[: len(out)], out=scratch)
    out -= scratch
    out *= dtw


def product_adder(
    A: sp.csr_array, kernel: Callable[..., None] | None = None
) -> Callable[[np.ndarray, np.ndarray], None]:
    """``f(x, out)`` doing ``out += (A @ x)[:len(out)]`` without allocating.

    Uses ``kernel`` (with the arguments of scipy's ``csr_matvec``: a compiled one, as
    ``ImplicitLoops.matvec``), else scipy's own CSR kernel directly when it is there: the
    public ``A @ x`` spends more time in dispatch than in arithmetic at the paper's sizes
    (measured: 9 us of 15 us per step for 1,500 elements).
    """
    if kernel is None:
        try:
            from scipy.sparse import _sparsetools

            kernel = _sparsetools.csr_matvec
        except (ImportError, AttributeError):  # pragma: no cover - other scipy layouts
            kernel = None
    if kernel is None:  # pragma: no cover

        def add(x: np.ndarray, out: np.ndarray) -> None:
            out += (A @ x)[: len(out)]

        return add
    n_row, n_col = A.shape
    index = np.int32 if max(A.nnz, n_col) < np.iinfo(np.int32).max else np.int64
    indptr, indices, data = A.indptr.astype(index), A.indices.astype(index), A.data

    def add(x: np.ndarray, out: np.ndarray) -> None:
        # out may be shorter than A: then only its leading rows are computed
        rows = len(out)
        kernel(rows, n_col, indptr[: rows + 1] if rows < n_row else indptr, indices, data, x, out)

    return add


def jacobi_cg(
    add_half_k: Callable[[np.ndarray, np.ndarray], None],
    coef: np.ndarray,
    b: np.ndarray,
    x0: np.ndarray,
    pad: np.ndarray,
    rtol: float,
    held: np.ndarray | None = None,
    maxiter: int = 10_000,
    column_sums: np.ndarray | None = None,
    loops: ImplicitLoops = NUMPY_LOOPS,
    local: LocalRows | None = None,
) -> np.ndarray:
    """Solve ``(diag(coef) - K/2) x = b`` by Jacobi-preconditioned conjugate gradients.

    The iterates of :func:`scipy.sparse.linalg.cg` with the same stopping rule (``||r|| <
    rtol ||b||``), in about 9 passes over the vectors an iteration instead of 16 (5 with
    compiled ``loops``). ``add_half_k(v, out)`` adds ``-K/2 @ v`` to ``out`` (the product
    of the first ``len(b)`` rows); ``pad`` is zero beyond ``len(b)`` and as long as ``K``
    has columns (the search direction lives in its head; it is zero again on return). Rows
    ``held`` stay at 0: ``b`` is 0 there (``x0``'s values there are not used) and so are
    the directions, so their columns drop out. The residual's power is put back at the end
    (:func:`_put_back_residual`); ``column_sums``, the matrix's column sums over the free
    rows (0 on held ones), saves that a product. ``local``: rows where the first residual
    sits, solved on their own first (:class:`LocalRows`).
    """
    n = len(b)
    bnorm = float(np.sqrt(b @ b))
    if bnorm == 0.0:
        return np.zeros(n)
    held = held if held is not None and len(held) else None
    p = pad[:n]
    inv, x, q, r, z = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)

    def product(v: np.ndarray) -> np.ndarray:  # q = A v, v the head of pad
        np.multiply(coef, v, out=q)
        add_half_k(pad, q)
        if held is not None:
            q[held] = 0.0
        return q

    held_rows = _NO_ROWS if held is None else held
    loops.start(inv, x, p, q, coef, x0, held_rows)
    add_half_k(pad, q)
    loops.residual(r, z, b, q, inv, held_rows)  # (r = b - A x0)
    if local is not None:
        loops.local(local, coef, inv, x, r, z)
    tol = rtol * bnorm
    rho_prev = 0.0
    for it in range(maxiter):
        if float(np.sqrt(r @ r)) < tol:
            break
        rho = float(r @ z)
        if rho == 0.0:  # (exactly solved)
            break
        loops.direction(p, z, rho / rho_prev if it else 0.0, it == 0, coef, q)
        add_half_k(pad, q)  # (q = A p)
        if held is not None:
            q[held] = 0.0
        alpha = rho / float(p @ q)
        loops.update(x, r, p, q, alpha, inv, z)
        rho_prev = rho
    else:  # pragma: no cover - the matrix is SPD and diagonally dominant
        raise RuntimeError(f"conjugate gradients did not converge in {maxiter} iterations")
    _put_back_residual(product, inv, r, x, p, z, column_sums)
    p.fill(0.0)
    return x


def _put_back_residual(
    product: Callable[[np.ndarray], np.ndarray],
    inv: np.ndarray,
    r: np.ndarray,
    x: np.ndarray,
    p: np.ndarray,
    z: np.ndarray,
    column_sums: np.ndarray | None,
) -> None:
    """Correct ``x`` so that the residual sums to zero: the power ``sum(r)`` a solve leaves
    is energy the step would create or lose (the conduction terms cancel in the sum), so
    the energy balance closes whatever the tolerance. The correction ``lambda |r| / coef``
    is positive where the residual is; ``sum(A u) = sum(u (C/h + exchange with air,
    plate and held rows)) > 0`` for such ``u``, so ``lambda`` is bounded."""
    s = float(r.sum())
    if s == 0.0:
        return
    np.abs(r, out=z)
    z *= inv
    if column_sums is None:
        p[:] = z
        den = float(product(p).sum())
    else:
        den = float(z @ column_sums)
    if den > 0.0:
        x += (s / den) * z


def cached_solver(
    cache: dict[float, Callable[[np.ndarray], np.ndarray]],
    K: sp.csr_array,
    diag: np.ndarray,
    capacity: np.ndarray,
    h: float,
    reuse: bool,
    loops: ImplicitLoops = NUMPY_LOOPS,
) -> Callable[[np.ndarray], np.ndarray]:
    """The solver of ``(C/h + L/2) x = b``, factorised once for steps that recur
    (``loops``: those of its conjugate gradients, beyond DIRECT_SOLVE_LIMIT or for steps
    that do not recur)."""
    key = float(f"{h:.12g}")
    if key in cache:
        return cache[key]
    solver = _implicit_solver(K, diag, capacity, h, direct=reuse, loops=loops)
    if reuse:
        cache[key] = solver
    return solver


def _implicit_solver(
    K: sp.csr_array,
    diag: np.ndarray,
    capacity: np.ndarray,
    h: float,
    direct: bool = True,
    loops: ImplicitLoops = NUMPY_LOOPS,
) -> Callable[[np.ndarray], np.ndarray]:
    """Solver of ``(C/h + L/2) x = b`` for the fixed network, ``L = diag - K``.

    A sparse LU factorisation (SuperLU) for steps used again and again, up to
    :data:`DIRECT_SOLVE_LIMIT` elements; otherwise conjugate gradients with a Jacobi
    preconditioner, warm-started from the last solution.
    """
    import scipy.sparse.linalg as spla

    if direct and K.shape[0] <= DIRECT_SOLVE_LIMIT:
        matrix = (sp.diags_array(capacity / h + 0.5 * diag) - 0.5 * K).tocsc()
        # symmetric positive definite: a symmetric ordering, no pivoting (half the fill)
        lu = spla.splu(
            matrix,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
        return lambda b, guess=None: lu.solve(b)  # noqa: ARG005 - a direct solve needs none
    coef = capacity / h + 0.5 * diag
    add_half_k = product_adder(-0.5 * sp.csr_array(K), loops.matvec)
    pad = np.zeros(K.shape[1])
    column_sums = coef.copy()
    pad[: len(coef)] = 1.0
    add_half_k(pad, column_sums)  # (symmetric: the row sums)
    pad.fill(0.0)
    last: list[np.ndarray] = []

    def solve(b: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
        x0 = guess if guess is not None else last[0] if last else b / coef
        x = jacobi_cg(
            add_half_k,
            coef,
            b,
            x0,
            pad,
            CG_TOLERANCE,
            maxiter=1000,
            column_sums=column_sums,
            loops=loops,
        )
        last[:] = [x]
        return x

    return solve


def augmented_step_matrix(
    K: sp.csr_array,
    diag: np.ndarray,
    dtw: np.ndarray,
    c_air: np.ndarray,
    gp: np.ndarray,
    t_amb: float,
    dt: float,
    slope: float,
) -> sp.csr_array:
    """One explicit step of the fixed linear network as a single sparse matrix.

    Acts on ``y = [T (n), E_air, E_plate, T_plate, 1]``: the element temperatures step as
    ``T + dt C^-1 ((K - D) T + c_air T_amb + g_p T_plate)``, the two energy accumulators
    gain this step's losses to air and gains from the plate, and the plate temperature
    ramps by ``slope dt``. Shape (n + 4, n + 4).
    """
    n = K.shape[0]
    col = lambda v: sp.csr_array(np.asarray(v, dtype=float).reshape(-1, 1))  # noqa: E731
    row = lambda v: sp.csr_array(np.asarray(v, dtype=float).reshape(1, -1))  # noqa: E731
    step = sp.eye_array(n) + sp.diags_array(dtw) @ (K - sp.diags_array(diag))
    blocks = [
        [step, None, None, col(dtw * gp), col(dtw * c_air * t_amb)],
        [row(dt * c_air), sp.eye_array(1), None, None, col([-dt * t_amb * c_air.sum()])],
        [row(-dt * gp), None, sp.eye_array(1), col([dt * gp.sum()]), None],
        [None, None, None, sp.eye_array(1), col([slope * dt])],
        [None, None, None, None, sp.eye_array(1)],
    ]
    out = sp.block_array(blocks, format="csr")
    out.eliminate_zeros()
    out.sort_indices()
    return out


def euler_steps(
    op: Operator,
    T: np.ndarray,
    plate: np.ndarray,
    t_ref: float,
    dt: float,
    record: ElementRecord | None,
    printing: bool,
) -> tuple[float, float]:
    """Forward-Euler steps of ``op`` on ``T`` (in place), ``len(plate) - 1`` of them, each
    ``dt`` long (the paper's eq. 9); ``plate`` at the start of every step.

    ``op.radiation`` (W/K^4 per element, or None) adds grey-body exchange with the air.
    Returns the energy lost to air and gained from the plate, J, with the very fluxes of
    the steps.
    """
    n, add_k, t_amb, air, gp, diag = op.n, op.add_k, op.t_amb, op.air, op.gp, op.diag
    fixed, radiation = op.fixed, op.radiation
    heat, mass = op.enthalpy if op.enthalpy is not None else (None, None)
    dtw = dt * op.w[:n]
    Tv = T[:n]
    qv, tv = np.empty(n), np.empty(n)
    air_sum = float(air.sum())
    gp_sum = float(gp.sum())
    lost = gained = 0.0
    for s in range(len(plate) - 1):
        lost += dt * (float(air @ Tv) - t_amb * air_sum)
        gained += dt * (gp_sum * plate[s] - float(gp @ Tv))
        qv.fill(0.0)
        if op.conduction is not None:  # k(T): contact fluxes at this step's conductances
            op.conduction(Tv, qv)
            np.multiply(air + gp, Tv, out=tv)
        else:
            add_k(T, qv)
            np.multiply(diag, Tv, out=tv)
        qv -= tv
        qv += fixed
        np.multiply(gp, plate[s], out=tv)
        qv += tv
        if radiation is not None:
            t4 = Tv**4
            lost += dt * float(radiation @ (t4 - t_amb**4))
            qv += radiation * (t_amb**4 - t4)
        if heat is not None:  # the heat in moves the enthalpy; the temperature follows it
            before = Tv.copy()
            Tv[:] = heat.temperature(heat.enthalpy(Tv) + dt * qv / mass)
            if record is not None:
                record.step(t_ref + s * dt, dt, before, Tv, printing=printing)
            continue
        qv *= dtw
        Tv += qv
        if record is not None:
            record.step(t_ref + s * dt, dt, Tv - qv, Tv, printing=printing)
    return lost, gained


def conduction_adder(network, na: int) -> Callable[[np.ndarray, np.ndarray], None]:  # noqa: ANN001
    """``add(T, out)``: the heat each of the first ``na`` elements gains through its
    contacts, W, each half of a contact conducting at its element's temperature
    (``network.conductivity_table``)."""
    active = network.second < na  # (first < second: both deposited)
    i, j = network.first[active], network.second[active]

    def add(T: np.ndarray, out: np.ndarray) -> None:
        k = network.conductivity_table(T)
        q = network.conductance_at(k, i, j) * (T[j] - T[i])
        out += np.bincount(i, q, len(out)) - np.bincount(j, q, len(out))

    return add


def heun_steps_tabled(
    op: Operator,
    T: np.ndarray,
    plate: np.ndarray,
    offsets: np.ndarray,
    t_ref: float,
    record: ElementRecord | None,
    printing: bool,
) -> tuple[float, float]:
    """Heun's steps with temperature-dependent properties (``op.enthalpy`` and/or
    ``op.conduction``): ``H* = H + dt F(T)``, ``H1 = H + dt (F(T) + F(T*)) / 2`` on each
    element's enthalpy ``H`` (``C T`` without a cp table), temperatures read back from it;
    conservative as a mean of fluxes. Returns the energy lost to air and gained from the
    plate, J."""
    n, t_amb = op.n, op.t_amb
    air, gp = op.air[:n], op.gp[:n]
    heat, mass = op.enthalpy if op.enthalpy is not None else (None, None)
    cap = None if heat is not None else 1.0 / op.w[:n]
    m = len(offsets) - 1
    dt = float(offsets[1] - offsets[0])
    Tv = T[:n]
    sums = np.zeros(n)
    leak = air + gp

    def flux(i: int) -> np.ndarray:
        """The heat into each element at the state's present temperatures, W."""
        out = np.zeros(n)
        if op.conduction is not None:
            op.conduction(Tv, out)
        else:
            op.add_k(T, out)
            out -= (op.diag[:n] - leak) * Tv
        return out - leak * Tv + op.fixed[:n] + gp * plate[i]

    def enthalpy(temps: np.ndarray) -> np.ndarray:
        return mass * heat.enthalpy(temps) if heat is not None else cap * temps

    def temperature(h: np.ndarray) -> np.ndarray:
        return heat.temperature(h / mass) if heat is not None else h / cap

    for i in range(m):
        before = Tv.copy()
        h0 = enthalpy(before)
        f0 = flux(i)
        trial = temperature(h0 + dt * f0)
        Tv[:] = trial  # the second stage sees the whole state at the trial values
        f1 = flux(i + 1)
        Tv[:] = temperature(h0 + 0.5 * dt * (f0 + f1))
        sums += before
        sums += trial
        if record is not None:
            record.step(t_ref + offsets[i], dt, before, Tv, printing=printing)
    return _heun_books(dt, m, air, gp, sums, plate, t_amb)
