"""Heun's steps and the records' steps in compiled loops (numba).

:func:`gcode_dem.stepping.kernels.heun_steps` costs about 25 numpy calls a step and the
records 40 more a record step; on multirate's fast set (about 1,300 elements, 5,000
followed contacts) and on parts of a few thousand elements that per-call overhead is most
of the time. This module does the same arithmetic in the same order in compiled loops (the
temperatures come out bitwise the same), the contacts a reheated element brings back
included. What only the records' own code does, a rebuild of the followed rows or room
for more of them (:meth:`ContactRecord.prepare`), runs before such a record step: the loop
stops there and :func:`record_step` takes it. The implicit steps' element-wise passes
(:data:`COMPILED_LOOPS`: the conjugate gradients' and TR-BDF2's) are fused here too: over
the whole deposited part memory bandwidth, not calls, is what they cost. Loaded by
:func:`gcode_dem.stepping.explicit.load_compiled` (and ``implicit_loops``), only for parts of
``compiled_min_elements`` or more: numba's import and the load of the cached machine code
cost a few tenths of a second (docs/performance.md).

The arrays go in as tuples: ``op`` (the operator: CSR ``indptr, indices, data``, ``dt/C``,
``diag, gp, fixed, lin, quad``), ``el`` (the element record's running minimum, reheat
peak, above-Tg flag, time above Tg, last fall below it) and ``con`` (the contact record's
element -> contacts index, formation times, followed flags, the followed rows' float block,
above flags, contact ids and interface weights, last fall below the threshold, ever above,
and for the reheats the contacts' ends, weights, full state arrays and rows).
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numba
import numpy as np
import scipy.sparse as sp

from ..bonds import HealingRate
from ..records import _FRESH, _KEPT, PRUNE_EVERY, ContactRecord, ElementRecord
from .events import EVENT_RESOLUTION
from .kernels import (
    LOCAL_MAXITER,
    LOCAL_REDUCTION,
    RECORD_STRIDE,
    RK3_FOUR_THIRDS,
    RK3_THIRD,
    RK3_TWO_THIRDS,
    TRBDF2_A,
    TRBDF2_B,
    TRBDF2_GAMMA,
    TRBDF2_Q0,
    TRBDF2_Q1,
    ImplicitLoops,
    Operator,
    _heun_books,
    heun_steps,
    rk3_steps,
)

_NJIT = {"cache": True, "nogil": True, "boundscheck": False, "error_model": "numpy"}


_UNSIGNED = {4: np.dtype(np.uint32), 8: np.dtype(np.uint64)}


def _unsigned(index: np.ndarray) -> np.ndarray:
    """A (non-negative) index array viewed as unsigned, for the gathers of the hot loops:
    numba checks every signed index for a negative value to wrap, which made the CSR
    product's gathers half as fast (docs/performance.md)."""
    return index.view(_UNSIGNED[index.itemsize])


#: The followed rows' float block, in FollowedRows' order (what _contact_step reads).
_FLOATS = ("peak", "time_above", "integral", "_rate_prev", "_log_rate_prev", "_tif", "_t_heal")
assert tuple(n for n in ContactRecord._STATE if n != "_above") == _FLOATS


@numba.njit(**_NJIT)
def _increment(out, op, T, plate, s, n):
    """``out = dt/C (f(s) + K T - D T)`` on rows ``0 .. n-1`` (kernels._increment's order)."""
    indptr, indices, data, dtw, diag, gp, fixed, lin, quad = op
    poly = len(lin) > 0
    for r in range(n):
        f = gp[r] * plate + fixed[r]
        if poly:
            f += (quad[r] * s + lin[r]) * s
        acc = f
        for jj in range(indptr[r], indptr[r + 1]):
            acc += data[jj] * T[indices[jj]]
        out[r] = (acc - diag[r] * T[r]) * dtw[r]


@numba.njit(**_NJIT)
def _bring_back(t0, before, after, above, tg, con, rate, rk, n):
    """ContactRecord.prepare's reheats: the contacts an element rising above Tg brings
    back join the followed rows after the last (in the order of their ids, their interface
    temperature of the step's start, at ``t0``); False, nothing changed, where they would
    not fit (the record's own code then makes room)."""
    elem_ptr, of_element, formed_time, followed = con[0], con[1], con[2], con[3]
    count = 0  # (a contact between two risen elements counted twice: an upper bound)
    for j in range(n):
        if not above[j] and after[j] >= tg:
            for q in range(elem_ptr[j], elem_ptr[j + 1]):
                c = of_element[q]
                count += not followed[c] and not math.isnan(formed_time[c])
    if count == 0:
        return True
    k = rk[1]
    if k + count > rk[2]:
        return False
    back = np.empty(count, np.int64)
    count = 0
    for j in range(n):
        if not above[j] and after[j] >= tg:
            for q in range(elem_ptr[j], elem_ptr[j + 1]):
                c = of_element[q]
                if not followed[c] and not math.isnan(formed_time[c]):
                    followed[c] = True
                    back[count] = c
                    count += 1
    back = np.sort(back[:count])
    first, second, weight, full, full_above, row_of = con[11]
    peak, time_above, integral, rate_prev, log_rate_prev, tif, t_heal = full
    rows = (con[4], con[5], con[6], row_of, con[7], con[8])
    for i in range(count):
        c, r = back[i], k + i
        fa, fb, w = first[c], second[c], weight[c]
        t_i = before[fb] + w * (before[fa] - before[fb])
        log_r = _log_rate(t_i, rate)
        got = (peak[c], time_above[c], integral[c], full_above[c], log_r, t_i, t0)
        _put_row(r, c, fa, fb, w, got, rows)
        tif[c], log_rate_prev[c], rate_prev[c], t_heal[c] = t_i, log_r, con[4][3, r], t0
    rk[1] = k + count
    return True


@numba.njit(**_NJIT)
def _put_row(r, c, fa, fb, w, got, rows):
    """Row ``r`` of the followed rows for contact ``c`` (ends ``fa, fb``, weight ``w``),
    ``got`` its peak, time above, integral, above flag, ln rate, interface temperature and
    the time its integral is taken to (FollowedRows._put_rows of one row; ``rows`` as
    :func:`_activate` takes them)."""
    block, rows_above, rows_idx, row_of, p_ind, p_dat = rows
    peak, time_above, integral, above, log_r, tif, t_heal = got
    rows_idx[r], row_of[c] = c, r
    block[0, r], block[1, r], block[2, r] = peak, time_above, integral
    block[3, r], block[4, r], block[5, r] = math.exp(log_r), log_r, tif
    block[6, r] = t_heal
    rows_above[r] = above
    p_ind[2 * r], p_ind[2 * r + 1] = fa, fb
    p_dat[2 * r], p_dat[2 * r + 1] = w, 1.0 - w


@numba.njit(**_NJIT)
def _element_step(t0, dt, before, after, el, tg, tol, n):
    """ElementRecord._step_elements, Tg followed."""
    el_min, el_peak, el_above, el_time, el_last = el
    for j in range(n):
        a = after[j]
        low = min(el_min[j], a)
        el_min[j] = low
        if a > low + tol:
            p = el_peak[j]
            el_peak[j] = a if math.isnan(p) or a > p else p
        prev = el_above[j]
        if prev:
            el_time[j] += dt
        now = a >= tg
        if prev != now:
            b = before[j]
            frac = min(max((b - tg) / (b - a), 0.0), 1.0)
            if prev:
                el_time[j] += -(1.0 - frac) * dt
                el_last[j] = t0 + frac * dt
            else:
                el_time[j] += (1.0 - frac) * dt
                el_last[j] = math.nan
        el_above[j] = now


@numba.njit(**_NJIT)
def _log_rate(t, rate):
    """``ln(1 / t_rep(t))``, -inf below the threshold (HealingRate.with_log's order)."""
    lowest, shift, ra, rb = rate
    return ra + -rb / (max(t, lowest) + shift) if t >= lowest else -math.inf


@numba.njit(**_NJIT)
def _healing(t_a, r0, lr0, dt, rate):
    """``(ln rate, rate, dt times the rate's mean)``: HealingRate.with_log and bonds.log_mean."""
    log_r = _log_rate(t_a, rate)
    r1 = math.exp(log_r)
    du = log_r - lr0
    mean = math.expm1(du)
    mean /= du
    mean *= r0
    if not (math.isfinite(du) and math.isfinite(mean)):
        mean = 0.5 * (r0 + r1)
    return log_r, r1, dt * mean


@numba.njit(**_NJIT)
def _contact_step(t0, dt, after, con, thr, rate, h0, k, heal):
    """ContactRecord.step on its followed rows, nothing coming back (every healing row's
    integral with ``heal``)."""
    rows_f, rows_above, rows_idx, p_ind, p_dat, last_below, ever_above = con[4:11]
    peak, time_above, integral, rate_prev, log_rate_prev, tif, t_heal = rows_f
    t_end = t0 + dt
    for r in range(k):
        t_a = 0.0
        t_a += p_dat[2 * r] * after[p_ind[2 * r]]
        t_a += p_dat[2 * r + 1] * after[p_ind[2 * r + 1]]
        p = peak[r]
        peak[r] = t_a if math.isnan(p) or t_a > p else p
        was = rows_above[r]
        now = t_a >= thr
        if was:
            time_above[r] += dt
        if now != was:
            b = tif[r]
            cross = min(max((b - thr) / (b - t_a), 0.0), 1.0)
            c = rows_idx[r]
            if was:
                time_above[r] += (cross - 1.0) * dt
                last_below[c] = t0 + cross * dt
            else:
                time_above[r] += (1.0 - cross) * dt
                last_below[c] = math.nan
                ever_above[c] = True
        if r >= h0 and (heal or not (was and now)):
            span = t_end - t_heal[r]
            log_r, r1, gain = _healing(t_a, rate_prev[r], log_rate_prev[r], span, rate)
            integral[r] += gain
            rate_prev[r], log_rate_prev[r], t_heal[r] = r1, log_r, t_end
        rows_above[r] = now
        tif[r] = t_a


#: Kelvin beyond the bound of _may_cross's quick test (rounding of the quadratic's value).
_CROSS_MARGIN = 1e-6


@numba.njit(**_NJIT)
def _may_cross(b, m, a, thr):
    """records._may_cross of one value."""
    f0, f1, fm = b - thr, a - thr, m - thr
    # The quadratic through three equispaced values stays within an eighth of their
    # spread of them (its Lebesgue constant is 5/4): ends and middle that far on one side
    # of thr cannot cross it, and the division below is the loop's dearest operation.
    lo, hi = min(f0, f1, fm), max(f0, f1, fm)
    reach = 0.125 * (hi - lo) + _CROSS_MARGIN
    if lo > reach or hi < -reach:
        return False
    c2 = 2.0 * (f1 + f0 - 2.0 * fm)
    c1 = f1 - f0 - c2
    if c2 == 0.0:
        return False
    u = -c1 / (2.0 * c2)
    if not (u > 0.0 and u < 1.0):
        return False
    return (f0 + u * (c1 + u * c2) >= 0.0) != (f0 >= 0.0)


@numba.njit(**_NJIT)
def _quadratic_cross(b, m, a, thr):
    """records.quadratic_crossings of one value, in its arithmetic."""
    f0, f1, fm = b - thr, a - thr, m - thr
    c2 = 2.0 * (f1 + f0 - 2.0 * fm)
    c1 = f1 - f0 - c2
    disc = c1 * c1 - 4.0 * c2 * f0
    sq = math.sqrt(max(disc, 0.0))
    qq = -0.5 * (c1 + math.copysign(sq, c1))
    if c2 != 0.0:
        r1, r2 = qq / c2, f0 / qq
    else:
        r1, r2 = -f0 / c1, math.nan
    real = disc >= 0.0 or c2 == 0.0
    r1 = r1 if real and r1 > 0.0 and r1 < 1.0 else 1.0
    r2 = r2 if real and r2 > 0.0 and r2 < 1.0 else 1.0
    u1, u2 = min(r1, r2), max(r1, r2)
    s0 = f0 + (0.5 * u1) * (c1 + (0.5 * u1) * c2) >= 0.0
    v = 0.5 * (u1 + u2)
    s1 = f0 + v * (c1 + v * c2) >= 0.0
    v = 0.5 * (u2 + 1.0)
    s2 = f0 + v * (c1 + v * c2) >= 0.0
    frac = u1 * (1.0 if s0 else 0.0) + (u2 - u1) * (1.0 if s1 else 0.0)
    frac += (1.0 - u2) * (1.0 if s2 else 0.0)
    first, last = f0 >= 0.0, f1 >= 0.0
    end_seg = s0 if u1 >= 1.0 else (s1 if u2 >= 1.0 else s2)
    at0, at1, at2, at3 = first != s0, u1 < 1.0 and s0 != s1, u2 < 1.0 and s1 != s2, end_seg != last
    if at3:
        kind, where = (2 if last else 1), 1.0
    elif at2:
        kind, where = (1 if s1 else 2), u2
    elif at1:
        kind, where = (1 if s0 else 2), u1
    elif at0:
        kind, where = (1 if first else 2), 0.0
    else:
        kind, where = 0, 0.0
    went_up = (at0 and not first) or (at1 and not s0) or (at2 and not s1) or (at3 and last)
    return frac, kind, where, went_up


@numba.njit(**_NJIT)
def _element_step_q(t0, dt, before, mid, after, el, tg, tol, n):
    """ElementRecord._step_elements with ``mid`` (its _quadratic_step), Tg followed."""
    el_min, el_peak, el_above, el_time, el_last = el
    for j in range(n):
        a = after[j]
        low = min(el_min[j], a)
        el_min[j] = low
        if a > low + tol:
            p = el_peak[j]
            el_peak[j] = a if math.isnan(p) or a > p else p
        prev = el_above[j]
        now = a >= tg
        if prev != now or _may_cross(before[j], mid[j], a, tg):
            frac, kind, where, _ = _quadratic_cross(before[j], mid[j], a, tg)
            el_time[j] += dt
            el_time[j] += (frac - 1.0) * dt
            if kind == 1:
                el_last[j] = t0 + where * dt
            elif kind == 2:
                el_last[j] = math.nan
        elif prev:
            el_time[j] += dt
        el_above[j] = now


@numba.njit(**_NJIT)
def _contact_step_q(t0, dt, mid, after, con, thr, rate, h0, k, heal):
    """ContactRecord.step with ``mid`` (its _quadratic_rows), nothing coming back."""
    rows_f, rows_above, rows_idx, p_ind, p_dat, last_below, ever_above = con[4:11]
    peak, time_above, integral, rate_prev, log_rate_prev, tif, t_heal = rows_f
    t_end = t0 + dt
    for r in range(k):
        t_a = 0.0
        t_a += p_dat[2 * r] * after[p_ind[2 * r]]
        t_a += p_dat[2 * r + 1] * after[p_ind[2 * r + 1]]
        t_m = 0.0
        t_m += p_dat[2 * r] * mid[p_ind[2 * r]]
        t_m += p_dat[2 * r + 1] * mid[p_ind[2 * r + 1]]
        p = peak[r]
        peak[r] = t_a if math.isnan(p) or t_a > p else p
        was = rows_above[r]
        now = t_a >= thr
        if was != now or _may_cross(tif[r], t_m, t_a, thr):
            frac, kind, where, went_up = _quadratic_cross(tif[r], t_m, t_a, thr)
            time_above[r] += dt
            time_above[r] += (frac - 1.0) * dt
            c = rows_idx[r]
            if kind == 1:
                last_below[c] = t0 + where * dt
            elif kind == 2:
                last_below[c] = math.nan
            if went_up:
                ever_above[c] = True
        elif was:
            time_above[r] += dt
        if r >= h0 and (heal or not (was and now)):
            span = t_end - t_heal[r]
            log_r, r1, gain = _healing(t_a, rate_prev[r], log_rate_prev[r], span, rate)
            integral[r] += gain
            rate_prev[r], log_rate_prev[r], t_heal[r] = r1, log_r, t_end
        rows_above[r] = now
        tif[r] = t_a


@numba.njit(**_NJIT)
def _record_step_q(t0, dt, before, mid, after, n, flags, el, el_s, con, con_s, rows):
    """_record_step with the temperatures at the step's middle (a long step's quadratic)."""
    tg, tol = el_s
    _element_step_q(t0, dt, before, mid, after, el, tg, tol, n)
    if flags[1]:
        thr, lowest, shift, ra, rb = con_s
        rate = (lowest, shift, ra, rb)
        _contact_step_q(t0, dt, mid, after, con, thr, rate, rows[0], rows[1], rows[3] != 0)


@numba.njit(**_NJIT)
def _risen(after, above, tg, n):
    """The elements rising above Tg in a step (ElementRecord._step_elements' ``up``)."""
    count = 0
    for j in range(n):
        count += not above[j] and after[j] >= tg
    out = np.empty(count, np.int64)
    count = 0
    for j in range(n):
        if not above[j] and after[j] >= tg:
            out[count] = j
            count += 1
    return out


@numba.njit(**_NJIT)
def _record_step(t0, dt, before, after, n, flags, el, el_s, con, con_s, rows):
    """One record step, its contacts' rows prepared (ContactRecord.prepare)."""
    tg, tol = el_s
    _element_step(t0, dt, before, after, el, tg, tol, n)
    if flags[1]:
        thr, lowest, shift, ra, rb = con_s
        rate = (lowest, shift, ra, rb)
        _contact_step(t0, dt, after, con, thr, rate, rows[0], rows[1], rows[3] != 0)


@numba.njit(**_NJIT)
def _heun_step(i, offsets, plate, op, T, n, sums, before, k1, k2):
    """One step of kernels.heun_steps (its arithmetic in its order), ``before`` set."""
    _increment(k1, op, T, plate[i], offsets[i], n)
    for r in range(n):
        T[r] = before[r] + k1[r]
        sums[r] += before[r]
        sums[r] += T[r]
    _increment(k2, op, T, plate[i + 1], offsets[i + 1], n)
    for r in range(n):
        T[r] = before[r] + (k2[r] + k1[r]) * 0.5


@numba.njit(**_NJIT)
def _rk3_step(i, offsets, plate, op, T, n, sums, before, k):
    """One step of kernels.rk3_steps (its arithmetic in its order), ``before`` set."""
    s0, s1 = offsets[i], offsets[i + 1]
    _increment(k, op, T, plate[i], s0, n)
    for r in range(n):
        T[r] = before[r] + k[r]
        sums[r] += before[r] * RK3_THIRD
        sums[r] += T[r] * RK3_THIRD
    _increment(k, op, T, plate[i + 1], s1, n)
    for r in range(n):
        T[r] = before[r] * 0.75 + (T[r] + k[r]) * 0.25
        sums[r] += T[r] * RK3_FOUR_THIRDS
    _increment(k, op, T, 0.5 * (plate[i] + plate[i + 1]), 0.5 * (s0 + s1), n)
    for r in range(n):
        T[r] = before[r] * RK3_THIRD + (T[r] + k[r]) * RK3_TWO_THIRDS


@numba.njit(**_NJIT)
def _steps(i_start, m, offsets, plate, t_ref, op, T, n, scratch, stride, rec, rk3):
    """Heun's steps (third-order ones with ``rk3``) ``i_start .. m-1``; returns the step
    whose record step is left to :func:`record_step` (its step done, the scratch's last row
    the record span's start), or ``m``.
    ``rec``: the record's arguments of :func:`_record_step` after ``n``."""
    sums, before, k1, k2, rec_before = scratch
    flags = rec[0]
    if i_start == 0:
        for r in range(n):
            sums[r] = 0.0
    for i in range(i_start, m):
        for r in range(n):
            before[r] = T[r]
        if rk3:
            _rk3_step(i, offsets, plate, op, T, n, sums, before, k1)
        else:
            _heun_step(i, offsets, plate, op, T, n, sums, before, k1, k2)
        if not flags[0]:
            continue
        if i % stride == 0:
            for r in range(n):
                rec_before[r] = before[r]
        if (i + 1) % stride == 0 or i == m - 1:
            first = i - i % stride
            t0, span = t_ref + offsets[first], offsets[i + 1] - offsets[first]
            if flags[1]:
                rate = (rec[4][1], rec[4][2], rec[4][3], rec[4][4])
                if not flags[2] or not _bring_back(
                    t0, rec_before, T, rec[1][2], rec[2][0], rec[3], rate, rec[5], n
                ):
                    return i
            _record_step(t0, span, rec_before, T, n, *rec)
    return m


@numba.njit(**_NJIT)
def _books(air, gp, sums, n):
    """``air @ sums, air.sum(), gp @ sums, gp.sum()`` over the first ``n``."""
    a_s, a_1, g_s, g_1 = 0.0, 0.0, 0.0, 0.0
    for r in range(n):
        a_s += air[r] * sums[r]
        a_1 += air[r]
        g_s += gp[r] * sums[r]
        g_1 += gp[r]
    return a_s, a_1, g_s, g_1


@numba.njit(**_NJIT)
def _activate(a, b, T, time, el, tg, ends, c_arr, thr, rate, rows, k):
    """ElementRecord.activate and ContactRecord.activate of elements ``a .. b-1`` whose
    contacts ``ends = (by_second, second_ptr, first, second, weight)`` are appended to the
    followed rows from row ``k`` (room checked by the caller)."""
    el_min, el_above = el
    by_second, second_ptr, first, second, weight = ends
    formed_time, cover, ever_above, followed, hot, time_above_full, integral_full = c_arr
    for j in range(a, b):
        el_above[j] = T[j] >= tg
        el_min[j] = T[j]
        hot[j] = T[j] >= thr
    for q in range(second_ptr[a], second_ptr[b]):
        c = by_second[q]
        fa, fb, w = first[c], second[c], weight[c]
        tif = T[fb] + w * (T[fa] - T[fb])
        above = tif >= thr
        log_r = _log_rate(tif, rate)
        formed_time[c] = time
        cover[c] = T[fa]
        ever_above[c] = ever_above[c] or above
        followed[c] = True
        got = (tif, time_above_full[c], integral_full[c], above, log_r, tif, time)
        _put_row(k + q - second_ptr[a], c, fa, fb, w, got, rows)


def _rate_args(rate: HealingRate) -> tuple[float, float, float, float]:
    """The healing rate as :func:`_log_rate` takes it."""
    return (rate.lowest, 0.0 if rate.model == "arrhenius" else rate.shift, rate.a, rate.b)


def record_activate(
    record: ElementRecord, new: slice, temperature: np.ndarray, time: float
) -> bool:
    """:meth:`ElementRecord.activate` compiled where its contacts join the followed rows
    (a record's ``kernels``); returns whether it was."""
    c = record.contacts
    if c is None:
        return False
    rows, lo, hi = c._rows, c._second_ptr[new.start], c._second_ptr[new.stop]
    count = int(hi - lo)
    if (
        not count
        or c._dirty
        or rows.k is None
        or (c._activations + 1) % PRUNE_EVERY == 0
        or rows.k + count > rows.capacity
    ):
        return False
    _activate(new.start, new.stop, temperature, float(time), *_contact_args(record), rows.k)
    rows.k += count
    c._activations += 1
    return True


_F, _I, _B = np.zeros(0), np.zeros(0, np.int64), np.zeros(0, bool)
_U = np.zeros(0, np.uint64)
_NO_EL = (_F, _F, _B, _F, _F)
_NO_CON = (_I, _I, _F, _B, np.zeros((len(_FLOATS), 0)), _B, _I, _U, _F, _F, _B)
_NO_CON += ((_I, _I, _F, (_F,) * len(_FLOATS), _B, _I),)  # (what the reheats take)


def _no_rows() -> np.ndarray:
    """``(h0, k, capacity, heal)`` of a record without usable rows."""
    return np.array([0, 0, 0, 1], np.int64)


def _record_args(record: ElementRecord | None) -> tuple | None:
    """The record as :func:`_record_step` takes it (flags: record, contacts, their rows
    usable), or None where its own code must take every record step (Tg no longer
    followed, a bonding threshold other than Tg)."""
    if record is None:
        return ((False, False, False), _NO_EL, (0.0, 0.0), _NO_CON, (0.0,) * 5, _no_rows())
    if not record.tracking_tg:
        return None
    el = (
        record._running_min,
        record.reheat_peak,
        record._above,
        record.time_above_tg,
        record.last_below_tg,
    )
    el_s = (record.tg, record.tolerance)
    c = record.contacts
    if c is None:
        return ((True, False, False), el, el_s, _NO_CON, (0.0,) * 5, _no_rows())
    if c.threshold != record.tg:
        return None
    rows = c._rows
    if rows.k is None or c._dirty:  # rebuilt by the record's own code at its next step
        return ((True, True, False), el, el_s, _NO_CON, (0.0,) * 5, _no_rows())
    full = tuple(getattr(c, name) for name in _FLOATS)  # (the reheats' state)
    con = (
        c._element_ptr,
        c._of_element,
        c.formed_time,
        c._followed,
        rows.block,
        rows.arr["_above"],
        rows.arr["idx"],
        _unsigned(rows._p_indices),
        rows._p_data,
        c.last_below,
        c.ever_above,
        (c.first, c.second, c.weight, full, c._above, rows.row_of),
    )
    con_s = (c.threshold, *_rate_args(c.rate))
    rows_now = np.array([c._h0, rows.k, rows.capacity, 1])  # (heal: every step's own)
    return ((True, True, True), el, el_s, con, con_s, rows_now)


def record_step(
    record: ElementRecord,
    t0: float,
    dt: float,
    before: np.ndarray,
    after: np.ndarray,
    mid: np.ndarray | None = None,
) -> bool:
    """:meth:`ElementRecord.step` compiled where it can be (a record's ``kernels``);
    returns whether it was. The contacts coming back on a reheat and a rebuild of the
    followed rows are the record's own code (:meth:`ContactRecord.prepare`)."""
    if _record_args(record) is None:
        return False
    n = len(after)
    c = record.contacts
    heal = True
    if c is not None:
        heal = c.heal_due(t0 + dt)
        c.prepare(t0, before, after, _risen(after, record._above, record.tg, n))
    args = _record_args(record)
    assert args is not None
    args[5][3] = heal
    if mid is None:
        _record_step(float(t0), float(dt), before, after, n, *args)
    else:
        _record_step_q(float(t0), float(dt), before, mid, after, n, *args)
    return True


@numba.njit(**_NJIT)
def _span_setup(s_first, dt, m, plate_c, w, air, b0, t_amb, n, offsets, plate, dtw, fixed):
    """What multirate's fast set computes before a span of steps (offsets ``s_first + dt
    k``, the plate at ``plate_c``, ``dt/C`` and the forcing's constant part)."""
    for k in range(m + 1):
        offsets[k] = s_first + dt * k
        plate[k] = plate_c
    step = offsets[1] - offsets[0]  # (heun_steps' step, an ulp from dt)
    for r in range(n):
        dtw[r] = w[r] * step
        fixed[r] = air[r] * t_amb + b0[r]


@numba.njit(**_NJIT)
def _span_finish(dt, m, offsets, plate, air, gp, t_amb, sums, integral_row, n):
    """The span's books (kernels._heun_books), its temperature integral added to
    ``integral_row`` and its quadrature of ``s^2``: ``(lost, gained, w2)``."""
    a_s, a_1, g_s, g_1 = _books(air, gp, sums, n)
    plates, squares = 0.0, 0.0
    for k in range(m):
        plates += plate[k] + plate[k + 1]
        squares += offsets[k] ** 2 + offsets[k + 1] ** 2
    for r in range(n):
        integral_row[r] += 0.5 * dt * sums[r]
    step = offsets[1] - offsets[0]
    lost = 0.5 * step * (a_s - 2 * m * t_amb * a_1)
    gained = 0.5 * step * (g_1 * plates - g_s)
    return lost, gained, 0.5 * dt * squares


#: Why :func:`_fast_run` stopped: done, or an activation or a record step that only the
#: records' own code can take (its Python driver takes it and calls it again).
_DONE, _ACTIVATE, _RECORD = 0, 1, 2
#: :func:`_fast_run`'s ``state``: where it is and what the activations need to know.
_PHASE, _BOUND, _EVENT, _N_ACT, _STEP, _FRAMES, _STEPS, _FAILED = range(8)
_ROWS_K, _ACTIVATIONS, _HAS_RECORD, _HAS_CONTACTS, _ROWS_FIXED, _CAPACITY = range(8, 14)


@numba.njit(**_NJIT)
def _activate_event(lo, hi, T, time, state, act):
    """The record's activation of the elements ``lo .. hi-1`` (ElementRecord.activate and
    record_activate, in their order); False where only the records' code can take it."""
    el2, tg, ends, c_arr, thr, rate, rows = act
    el_min, el_above = el2
    if not state[_HAS_CONTACTS]:
        for j in range(lo, hi):
            el_above[j] = T[j] >= tg
            el_min[j] = T[j]
        return True
    second_ptr, hot = ends[1], c_arr[4]
    count = second_ptr[hi] - second_ptr[lo]
    if count == 0:
        for j in range(lo, hi):
            el_above[j] = T[j] >= tg
            el_min[j] = T[j]
            hot[j] = T[j] >= thr
        return True
    k = state[_ROWS_K]
    if (
        not state[_ROWS_FIXED]
        or (state[_ACTIVATIONS] + 1) % PRUNE_EVERY == 0
        or k + count > state[_CAPACITY]
    ):
        return False
    _activate(lo, hi, T, time, el2, tg, ends, c_arr, thr, rate, rows, k)
    state[_ROWS_K] = k + count
    state[_ACTIVATIONS] += 1
    return True


@numba.njit(**_NJIT)
def _fast_run(
    state, books, bounds, times, events, news, frames, csr, arrays, tf, integral, work, rec, act
):
    """multirate's fast-set pass (``_FastSet.run`` while printing): for each span between
    two bounds its depositions, its frame, its Heun steps and records, its books, from
    where ``state`` says; returns :data:`_DONE` or why it stopped."""
    t0, t_mid, eps, dt_fine, t_amb, plate_c = times
    ev_time, ev_lo, ev_hi, ev_ptr, ends, ev_diag, ev_air = events
    dep_temp, inv_c, gp_new, frame_times = news
    wf, diag_f, gp_f, air_f, b0, b1, b2 = arrays
    offsets, plate, dtw, fixed, scratch, stride = work
    while state[_BOUND] < len(bounds) - 1:
        j = state[_BOUND]
        s0, s1 = bounds[j], bounds[j + 1]
        n_sub = max(1, math.ceil((s1 - s0) / dt_fine * (1 - 1e-12)))
        dt = (s1 - s0) / n_sub
        if state[_PHASE] == 0:  # the span's depositions, frame and set-up
            while state[_EVENT] < len(ev_time) and ev_time[state[_EVENT]] <= s0 + eps:
                e = state[_EVENT]
                lo, hi = ev_lo[e], ev_hi[e]
                for r in range(lo, hi):
                    tf[r], wf[r], gp_f[r] = dep_temp[r], inv_c[r], gp_new[r]
                for q in range(ev_ptr[e], ev_ptr[e + 1]):
                    diag_f[ends[q]], air_f[ends[q]] = ev_diag[q], ev_air[q]
                state[_EVENT], state[_N_ACT] = e + 1, hi
                if state[_HAS_RECORD] and not _activate_event(lo, hi, tf, s0, state, act):
                    state[_FAILED] = e
                    return _ACTIVATE
            nf = state[_FRAMES]
            if nf < len(frame_times) and abs(frame_times[nf] - s0) <= eps:
                frames[nf, :] = tf
                state[_FRAMES] = nf + 1
            state[_STEPS] += n_sub
            n = state[_N_ACT]
            _span_setup(
                s0 - t0, dt, n_sub, plate_c, wf, air_f, b0, t_amb, n, offsets, plate, dtw, fixed
            )
            state[_PHASE], state[_STEP] = 1, 0
        n = state[_N_ACT]
        ops = (csr[0], csr[1], csr[2], dtw, diag_f, gp_f, fixed, b1, b2)
        sc = (scratch[0, :n], scratch[1, :n], scratch[2, :n], scratch[3, :n], scratch[4, :n])
        rec[5][1] = state[_ROWS_K]  # (the activations' rows, and the reheats' after them)
        i = _steps(state[_STEP], n_sub, offsets, plate, t0, ops, tf, n, sc, stride, rec, False)
        state[_ROWS_K] = rec[5][1]
        if i < n_sub:
            state[_STEP] = i
            return _RECORD
        row = integral[1] if s0 >= t_mid - eps else integral[0]
        lost, gained, w2 = _span_finish(
            dt, n_sub, offsets, plate, air_f, gp_f, t_amb, sc[0], row, n
        )
        books[0] += lost
        books[1] += gained
        books[2] += w2
        state[_PHASE], state[_BOUND] = 0, j + 1
    return _DONE


def _flat_events(events: list) -> tuple[np.ndarray, ...]:
    """``_FastSet.events`` as :func:`_fast_run` takes them: times, the new elements'
    ``lo, hi``, and the changed elements with their conductances and air, in one array each
    (``ptr`` delimits each event's)."""
    ends = [np.asarray(e[2], np.int64) for e in events]
    return (
        np.array([e[0] for e in events], float),
        np.array([e[1].start for e in events], np.int64),
        np.array([e[1].stop for e in events], np.int64),
        np.concatenate([[0], np.cumsum([len(x) for x in ends], dtype=np.int64)]),
        np.concatenate([_I, *ends]),
        np.concatenate([_F, *(np.asarray(e[3], float) for e in events)]),
        np.concatenate([_F, *(np.asarray(e[4], float) for e in events)]),
    )


@numba.njit(**_NJIT)
def _deposit_events(times, eps, dep_time, na, local, state, net, t_amb, out):
    """State.deposit at each of ``times`` (Deposition.deposit's arithmetic in its order),
    each event's new elements and changed elements (as positions ``local``) with their
    conductances and air written to ``out``; returns ``(na, deposited, entries)``."""
    T, w, gp, n_open, diag, hA, deposited = state
    dep_temp, inv_c, plate_g, capacity, ptr, first, second, g_contact, n_faces = net
    ev_lo, ev_hi, ev_ptr, ends, diag_out, air_out = out
    q = 0
    for k in range(len(times)):
        a, b = na, np.searchsorted(dep_time, times[k] + eps, side="right")
        heat = 0.0
        for j in range(a, b):
            T[j], w[j] = dep_temp[j], inv_c[j]
            heat += capacity[j] * (T[j] - t_amb)
        deposited += heat
        na = b
        for j in range(a, b):
            gp[j] = plate_g[j]
            n_open[j] = n_faces - (1 if gp[j] > 0 else 0)
            diag[j] = gp[j] + hA[j] * n_open[j]
        lo, hi = ptr[a], ptr[b]
        for ends_of in (first, second):  # (np.subtract.at and np.add.at, in their order)
            for c in range(lo, hi):
                n_open[ends_of[c]] -= 1.0
            for c in range(lo, hi):
                e = ends_of[c]
                diag[e] += g_contact[c] - hA[e]
        ev_lo[k], ev_hi[k] = local[a], local[b - 1] + 1
        # the changed elements as State.deposit lists them: the new, then both ends
        for e in range(a, b):
            ends[q], diag_out[q], air_out[q] = local[e], diag[e], hA[e] * n_open[e]
            q += 1
        for ends_of in (first, second):
            for c in range(lo, hi):
                e = ends_of[c]
                ends[q], diag_out[q], air_out[q] = local[e], diag[e], hA[e] * n_open[e]
                q += 1
        ev_ptr[k + 1] = q
    return na, deposited, q


def deposit_events(st: Any, local: np.ndarray, times: np.ndarray, dep_time: np.ndarray) -> tuple:
    """multirate's depositions of a macro step at ``times`` into the state ``st``
    (:meth:`State.deposit` at each), compiled: the events as :func:`_fast_run` takes them
    (see :func:`_flat_events`), or None where the state's own code must take them (a cp
    table)."""
    net = st.network
    if net.enthalpy is not None:
        return None
    dep, na = st._deposition, st.na
    last = (
        int(np.searchsorted(dep_time, times[-1] + EVENT_RESOLUTION, side="right"))
        if len(times)
        else na
    )
    room = (last - na) + 2 * int(dep.ptr[last] - dep.ptr[na])
    k = len(times)
    out = (np.empty(k, np.int64), np.empty(k, np.int64), np.zeros(k + 1, np.int64))
    out += (np.empty(room, np.int64), np.empty(room), np.empty(room))
    arrays = (st.T, st.w, st.gp, st.n_open, st.diag, st.hA, float(st.deposited))
    fixed = (st.problem.deposition_temperature, st.inv_c, net.plate_conductance, net.capacity)
    fixed += (dep.ptr, dep.first, dep.second, dep.conductance, int(net.n_faces))
    t_amb = float(st.problem.params.ambient_temperature)
    na, deposited, q = _deposit_events(
        np.asarray(times, float), EVENT_RESOLUTION, dep_time, na, local, arrays, fixed, t_amb, out
    )
    st.na, st.deposited = int(na), float(deposited)
    ev_lo, ev_hi, ev_ptr, ends, diag_out, air_out = out
    return (np.asarray(times, float), ev_lo, ev_hi, ev_ptr, ends[:q], diag_out[:q], air_out[:q])


@numba.njit(**_NJIT)
def _ring_elements(indptr, indices, first_ringed, n_next, rings, in_set, out):
    """multirate.fast_set's rings: the elements older than ``first_ringed`` within
    ``rings`` contacts of ``first_ringed .. n_next-1``, through older ones, into ``out``
    (unsorted); returns how many. ``in_set`` is all False again on return."""
    for i in range(first_ringed, n_next):
        in_set[i] = True
    count, lo, hi = 0, 0, 0
    for ring in range(rings):
        start = count
        for f in range(n_next - first_ringed if ring == 0 else hi - lo):
            g = first_ringed + f if ring == 0 else out[lo + f]
            for p in range(indptr[g], indptr[g + 1]):
                c = indices[p]
                if c < first_ringed and not in_set[c]:
                    in_set[c] = True
                    out[count] = c
                    count += 1
        if count == start:
            break
        lo, hi = start, count
    for i in range(first_ringed, n_next):
        in_set[i] = False
    for r in range(count):
        in_set[out[r]] = False
    return count


@numba.njit(**_NJIT)
def _set_rows(indptr, indices, data, index, local, na0):
    """The fast set's rows of ``K`` as :func:`~gcode_dem.stepping.multirate.fast_set_rows`
    returns them; ``local`` maps the set's elements to their positions (-1 elsewhere)."""
    m = len(index)
    n_in, n_out = 0, 0
    for r in range(m):
        g = index[r]
        for p in range(indptr[g], indptr[g + 1]):
            c = indices[p]
            if local[c] >= 0:
                n_in += 1
            elif c < na0:
                n_out += 1
    ptr = np.zeros(m + 1, np.int64)
    cols, vals = np.empty(n_in, np.int64), np.empty(n_in)
    out_row, out_col = np.empty(n_out, np.int64), np.empty(n_out, np.int64)
    out_val = np.empty(n_out)
    a, b = 0, 0
    for r in range(m):
        g = index[r]
        for p in range(indptr[g], indptr[g + 1]):
            c = indices[p]
            if local[c] >= 0:
                cols[a], vals[a] = local[c], data[p]
                a += 1
            elif c < na0:
                out_row[b], out_col[b], out_val[b] = r, c, data[p]
                b += 1
        ptr[r + 1] = a
    return (ptr, cols, vals), (out_row, out_col, out_val)


def fast_set_rows(
    K: sp.csr_array,
    first_recent: int,
    first_ringed: int,
    n_next: int,
    rings: int,
    na0: int,
    in_set: np.ndarray,
    local: np.ndarray,
    scratch: np.ndarray,
) -> tuple:
    """:func:`~gcode_dem.stepping.multirate.fast_set_rows` compiled (``first_ringed`` at
    least ``first_recent``): the same arrays in the same order. ``scratch`` is an int64
    array as long as ``K``."""
    k = _ring_elements(K.indptr, K.indices, first_ringed, n_next, rings, in_set, scratch)
    ringed = np.sort(scratch[:k])
    index = np.concatenate([ringed[ringed < first_recent], np.arange(first_recent, n_next)])
    local[index] = np.arange(len(index))
    return (index, *_set_rows(K.indptr, K.indices, K.data, index, local, na0))


_NO_ENDS = (_I, np.zeros(1, np.int64), _I, _I, _F)
_NO_C_ARR = (_F, _F, _B, _B, _B, _F, _F)
_NO_ROWS = (np.zeros((len(_FLOATS), 0)), _B, _I, _I, _U, _F)


#: ContactRecord's kept arrays (records._KEPT) by kind, as _take_state takes them.
_KEPT_FLOATS = ("formed_time", "cover_temperature", "last_below")
_KEPT_BOOLS = ("ever_above", "_followed")
assert _KEPT_FLOATS + _KEPT_BOOLS == _KEPT and _KEPT_BOOLS[-1] == "_followed"
#: records._FRESH as rows of the followed rows' float block.
_FRESH_ROWS = np.array([_FLOATS.index(name) for name in _FRESH], np.int64)


def _state_arrays(record: ContactRecord) -> tuple:
    """A record's state and kept arrays as :func:`_take_state` and :func:`_put_state`
    take them: (floats in the rows' order, above, kept floats, kept bools)."""
    return (
        tuple(getattr(record, name) for name in _FLOATS),
        record._above,
        tuple(getattr(record, name) for name in _KEPT_FLOATS),
        tuple(getattr(record, name) for name in _KEPT_BOOLS),
    )


def _rows_in_use(rows: Any) -> tuple[int, np.ndarray, np.ndarray]:
    """``(k, float block, above flags)`` of the followed rows (k = 0, empty arrays: none)."""
    k = rows.k or 0
    return (k, rows.block, rows.arr["_above"]) if k else (0, _NO_ROWS[0], _B)


@numba.njit(**_NJIT)
def _grouped(keys, n):
    """network.grouped by a counting sort: the same stable order and starts."""
    ptr = np.zeros(n + 1, np.int64)
    for key in keys:
        ptr[key + 1] += 1
    for i in range(n):
        ptr[i + 1] += ptr[i]
    fill = ptr[:-1].copy()
    order = np.empty(len(keys), np.int64)
    for i in range(len(keys)):
        order[fill[keys[i]]] = i
        fill[keys[i]] += 1
    return order, ptr


@numba.njit(**_NJIT)
def _take_index(by_first, first_ptr, first, second, weight, elements, local):
    """ContactRecord.take's contacts among ``elements`` (sorted ids), their ends as positions
    in ``elements`` and the sub-record's indexes (ContactRecord._setup's); ``local`` is -1
    everywhere and left so."""
    n = len(elements)
    for i in range(n):
        local[elements[i]] = i
    m = 0
    for i in range(n):
        e = elements[i]
        for q in range(first_ptr[e], first_ptr[e + 1]):
            m += local[second[by_first[q]]] >= 0
    cand = np.empty(m, np.int64)
    j, ordered = 0, True
    for i in range(n):
        e = elements[i]
        for q in range(first_ptr[e], first_ptr[e + 1]):
            c = by_first[q]
            if local[second[c]] >= 0:
                ordered &= j == 0 or c > cand[j - 1]
                cand[j] = c
                j += 1
    if not ordered:  # (contacts come sorted by their first element: then they are)
        cand.sort()
    ends, both = np.empty((m, 2), np.int64), np.empty(2 * m, np.int64)
    w, pair_w = np.empty(m), np.empty((m, 2))
    for j in range(m):
        c = cand[j]
        a, b = local[first[c]], local[second[c]]
        ends[j, 0], ends[j, 1], both[j], both[m + j] = a, b, a, b
        w[j] = weight[c]
        pair_w[j, 0], pair_w[j, 1] = w[j], 1.0 - w[j]
    by_second, second_ptr = _grouped(both[m:], n)
    order, element_ptr = _grouped(both, n)
    for i in range(2 * m):
        if order[i] >= m:
            order[i] -= m
    for i in range(n):
        local[elements[i]] = -1
    index = (ends, pair_w, by_second, second_ptr, order, element_ptr)
    return cand, both[:m], both[m:], w, index


@numba.njit(**_NJIT)
def _take_state(cand, row_of, k, block, rows_above, floats, above, kept_f, kept_b):
    """The state of contacts ``cand``: the followed rows' where they have one (rows ``0 ..
    k-1``), else the full arrays' (FollowedRows.read), and their kept arrays."""
    m = len(cand)
    out_f, out_above = np.empty((len(floats), m)), np.empty(m, np.bool_)
    out_kf, out_kb = np.empty((len(kept_f), m)), np.empty((len(kept_b), m), np.bool_)
    for j in range(m):
        c = cand[j]
        r = row_of[c] if k > 0 else -1
        if r >= 0:
            for f in range(len(floats)):
                out_f[f, j] = block[f, r]
            out_above[j] = rows_above[r]
        else:
            for f in range(len(floats)):
                out_f[f, j] = floats[f][c]
            out_above[j] = above[c]
        for f in range(len(kept_f)):
            out_kf[f, j] = kept_f[f][c]
        for f in range(len(kept_b)):
            out_kb[f, j] = kept_b[f][c]
    return out_f, out_above, out_kf, out_kb


def take_contacts(record: ContactRecord, elements: np.ndarray) -> tuple:
    """:meth:`ContactRecord.take`'s arrays, compiled: ``(cand, (first, second, weight),
    index, state, kept)`` (``state`` and ``kept`` dicts by name, ``index`` what
    ``ContactRecord._setup`` takes)."""
    cand, first, second, weight, index = _take_index(
        record._by_first, record._first_ptr, record.first, record.second, record.weight,
        elements, record._local,
    )  # fmt: skip
    k, block, rows_above = _rows_in_use(record._rows)
    out_f, out_above, out_kf, out_kb = _take_state(
        cand, record._rows.row_of, k, block, rows_above, *_state_arrays(record)
    )
    state = dict(zip(_FLOATS, out_f, strict=True))
    state["_above"] = out_above
    kept = dict(zip(_KEPT_FLOATS, out_kf, strict=True))
    kept |= dict(zip(_KEPT_BOOLS, out_kb, strict=True))
    return cand, (first, second, weight), index, state, kept


@numba.njit(**_NJIT)
def _put_state(ids, row_of, k, block, rows_above, sub, full, fresh):
    """ContactRecord.put's writes, in its order: a contact the sub-record stopped following
    that has a row takes the row's ``fresh`` fields (and stays followed); then every
    contact's state and kept arrays go into the full arrays and, where it has a row, its
    state into the row. Returns which had one. ``sub`` and ``full``: (floats, above,
    kept floats, kept bools), the floats in the rows' order."""
    s_f, s_above, s_kf, s_kb = sub
    f_f, f_above, f_kf, f_kb = full
    followed = s_kb[len(s_kb) - 1]
    have = np.zeros(len(ids), np.bool_)
    for j in range(len(ids)):
        c = ids[j]
        r = row_of[c] if k > 0 else -1
        if r >= 0 and not followed[j]:
            for f in fresh:
                s_f[f][j] = block[f, r]
            followed[j] = True
        for f in range(len(s_f)):
            f_f[f][c] = s_f[f][j]
        f_above[c] = s_above[j]
        for f in range(len(s_kf)):
            f_kf[f][c] = s_kf[f][j]
        for f in range(len(s_kb)):
            f_kb[f][c] = s_kb[f][j]
        if r >= 0:
            for f in range(len(s_f)):
                block[f, r] = s_f[f][j]
            rows_above[r] = s_above[j]
            have[j] = True
    return have


def put_contacts(record: ContactRecord, sub: ContactRecord) -> np.ndarray:
    """:meth:`ContactRecord.put`'s writes of ``sub`` (flushed) into ``record``, compiled;
    returns which of its contacts have a followed row."""
    k, block, rows_above = _rows_in_use(record._rows)
    return _put_state(
        sub._ids, record._rows.row_of, k, block, rows_above, _state_arrays(sub),
        _state_arrays(record), _FRESH_ROWS,
    )  # fmt: skip


@numba.njit(**_NJIT)
def _rebuild_index(followed, above, first, second, T, thr, integral):
    """ContactRecord._rebuild's new followed set, in its order (the fully healed first,
    each part by contact id): ``(ids, how many are healed)``; the contacts it drops are
    no longer ``followed``."""
    na, n_kept, n_healed = len(T), 0, 0
    for c in range(len(followed)):
        if not followed[c]:
            continue
        fa, fb = first[c], second[c]
        if above[c] or (fa < na and fb < na and (T[fa] >= thr or T[fb] >= thr)):
            n_kept += 1
            n_healed += not integral[c] < 1.0
        else:
            followed[c] = False
    ids = np.empty(n_kept, np.int64)
    healed, healing = 0, n_healed
    for c in range(len(followed)):
        if followed[c]:
            if integral[c] < 1.0:
                ids[healing] = c
                healing += 1
            else:
                ids[healed] = c
                healed += 1
    return ids, n_healed


@numba.njit(**_NJIT)
def _fill_rows(at, ids, floats, above, rows, ends):
    """FollowedRows._put_rows from an owner's full arrays: rows ``at ..`` for ``ids``."""
    row_of, rows_idx, block, rows_above = rows
    p_ind, p_dat, pair_elements, pair_weights = ends
    for j in range(len(ids)):
        c, r = ids[j], at + j
        rows_idx[r], row_of[c] = c, r
        for f in range(len(floats)):
            block[f, r] = floats[f][c]
        rows_above[r] = above[c]
        for e in range(2):
            p_ind[2 * r + e], p_dat[2 * r + e] = pair_elements[c, e], pair_weights[c, e]


def _put_owner_rows(rows: Any, at: int, ids: np.ndarray, record: ContactRecord) -> None:
    """:meth:`FollowedRows._put_rows` with ``record``'s full arrays as the state, compiled."""
    _fill_rows(
        at,
        ids,
        *_state_arrays(record)[:2],
        (rows.row_of, rows.arr["idx"], rows.block, rows.arr["_above"]),
        (rows._p_indices, rows._p_data, rows.pair_elements, rows.pair_weights),
    )


def rebuild_rows(record: ContactRecord, temperature: np.ndarray) -> int:
    """:meth:`ContactRecord._rebuild` after its flush, compiled: the new followed set and
    its rows; returns how many of them are fully healed (the record's ``_h0``)."""
    ids, healed = _rebuild_index(
        record._followed, record._above, record.first, record.second, temperature,
        float(record.threshold), record.integral,
    )  # fmt: skip
    record._rows.reset(ids, record, _put_owner_rows)
    return int(healed)


def _activation_args(record: ElementRecord | None, state: np.ndarray) -> tuple:
    """A record's activation as :func:`_activate_event` takes it, its flags and counts in
    ``state``."""
    state[_HAS_RECORD] = record is not None
    c = None if record is None else record.contacts
    state[_HAS_CONTACTS] = c is not None
    if record is None:
        return ((_F, _B), 0.0, _NO_ENDS, _NO_C_ARR, 0.0, (0.0,) * 4, _NO_ROWS)
    el2 = (record._running_min, record._above)
    if c is None:
        return (el2, record.tg, _NO_ENDS, _NO_C_ARR, 0.0, (0.0,) * 4, _NO_ROWS)
    rows = c._rows
    state[_ROWS_FIXED] = not c._dirty and rows.k is not None
    state[_ROWS_K] = rows.k or 0
    state[_ACTIVATIONS] = c._activations
    state[_CAPACITY] = rows.capacity
    return _contact_args(record, bool(state[_ROWS_FIXED]))


def _contact_args(record: ElementRecord, with_rows: bool = True) -> tuple:
    """A record with contacts as :func:`_activate` takes it (after the elements and time):
    its element arrays and Tg, the contacts' orders and arrays, the threshold, the healing
    rate and (``with_rows``, the rows being usable) the followed rows' arrays."""
    c = record.contacts
    assert c is not None
    rows = c._rows
    arrays = _NO_ROWS
    if with_rows:
        arrays = (rows.block, rows.arr["_above"], rows.arr["idx"], rows.row_of)
        arrays += (_unsigned(rows._p_indices), rows._p_data)
    return (
        (record._running_min, record._above),
        record.tg,
        (c._by_second, c._second_ptr, c.first, c.second, c.weight),
        (
            c.formed_time,
            c.cover_temperature,
            c.ever_above,
            c._followed,
            c._hot_elements,
            c.time_above,
            c.integral,
        ),
        c.threshold,
        _rate_args(c.rate),
        arrays,
    )


@numba.njit(**_NJIT)
def _cg_start(inv, x, p, q, coef, x0, held):
    """kernels._cg_start in one pass."""
    for i in range(len(x)):
        c, v = coef[i], x0[i]
        inv[i] = 1.0 / c
        x[i] = v
        p[i] = v
        q[i] = c * v
    for k in held:
        inv[k] = x[k] = p[k] = q[k] = 0.0


@numba.njit(**_NJIT)
def _cg_residual(r, z, b, q, inv, held):
    """kernels._cg_residual in one pass."""
    for k in held:
        q[k] = 0.0
    for i in range(len(r)):
        ri = b[i] - q[i]
        r[i] = ri
        z[i] = inv[i] * ri


@numba.njit(**_NJIT)
def _cg_direction(p, z, beta, first, coef, q):
    """kernels._cg_direction in one pass."""
    for i in range(len(q)):
        v = z[i] if first else p[i] * beta + z[i]
        p[i] = v
        q[i] = coef[i] * v


@numba.njit(**_NJIT)
def _cg_update(x, r, p, q, alpha, inv, z):
    """kernels._cg_update in one pass."""
    for i in range(len(x)):
        x[i] += p[i] * alpha
        ri = r[i] - q[i] * alpha
        r[i] = ri
        z[i] = inv[i] * ri


@numba.njit(**_NJIT)
def _first_stage(rate, rhs, start, capacity, g, T, flux0, c_air, t_amb, gp, tp_mid, extra):
    """kernels._first_stage in one pass."""
    has_extra, has_start = len(extra) > 0, len(start) > 0
    for i in range(len(T)):
        r = flux0[i] / capacity[i]
        rate[i] = r
        v = capacity[i] / g * T[i] + 0.5 * (flux0[i] + c_air[i] * t_amb + gp[i] * tp_mid)
        if has_extra:
            v += 0.5 * extra[i]
        rhs[i] = v
        if has_start:
            start[i] = T[i] + g * r


@numba.njit(**_NJIT)
def _second_stage(
    rhs, guess_end, capacity, wh, x_mid, T, c_air, t_amb, gp, tp1, extra, rate, h_g, guess
):
    """kernels._second_stage in one pass."""
    has_extra, guessed = len(extra) > 0, len(guess[0]) > 0
    g0, g1 = guess
    for i in range(len(T)):
        v = capacity[i] / wh * (TRBDF2_A * x_mid[i] - TRBDF2_B * T[i]) + c_air[i] * t_amb
        v += gp[i] * tp1
        if has_extra:
            v += extra[i]
        rhs[i] = 0.5 * v
        if guessed:
            guess_end[i] = g1[i] + (x_mid[i] - g0[i]) / TRBDF2_GAMMA
        else:
            guess_end[i] = x_mid[i] + h_g * rate[i]


@numba.njit(**_NJIT)
def _step_books(
    dev_air, dev_plate, weighted, T, x_mid, x_end, t_amb, plate_mean, c_air, gp, weight
):
    """kernels._step_books in one pass."""
    has_weight = len(weight) > 0
    air_w, gp_w = weighted
    for i in range(len(T)):
        m = TRBDF2_Q0 * (T[i] + x_mid[i]) + TRBDF2_Q1 * x_end[i]
        dev_air[i] = m - t_amb
        dev_plate[i] = plate_mean - m
        if has_weight:
            air_w[i] = weight[i] * c_air[i]
            gp_w[i] = weight[i] * gp[i]


@numba.njit(**_NJIT)
def _csr_rows(n_row, indptr, indices, data, x, out):
    """``out[:n_row] += (A @ x)[:n_row]``, each row summed in order from ``out`` as scipy's
    kernel sums it (the same results to the bit), two entries a pass: fewer loop branches
    in the rows of a few contacts (unsigned indices)."""
    for i in range(n_row):
        s = out[i]
        k, end = np.int64(indptr[i]), np.int64(indptr[i + 1])  # (uint64 + 1: a float)
        while k + 1 < end:
            s += data[k] * x[indices[k]]
            s += data[k + 1] * x[indices[k + 1]]
            k += 2
        if k < end:
            s += data[k] * x[indices[k]]
        out[i] = s


def csr_matvec(n_row, n_col, indptr, indices, data, x, out) -> None:  # noqa: ANN001, ARG001
    """scipy's ``_sparsetools.csr_matvec`` (its arguments and results), compiled: 0-5 %
    faster than scipy's on 7,200-125,000 rows, 4-19 % on 1,000,000, whose matrix streams
    from memory (``python bench/csr_product.py``; docs/performance.md)."""
    _csr_rows(n_row, _unsigned(indptr), _unsigned(indices), data, x, out)


@numba.njit(**_NJIT)
def _local_pass(indptr, indices, data, coef, inv, x, r, z, pad, rows, touched, reduction, most):
    """kernels._local_cg, its arithmetic in its order (BLAS's dot products, as numpy's)."""
    m = len(rows)
    r_l, z_l, p, q, d = np.empty(m), np.empty(m), np.zeros(m), np.empty(m), np.zeros(m)
    for a in range(m):
        r_l[a] = r[rows[a]]
    target = math.sqrt(np.dot(r_l, r_l)) / reduction
    rho_prev, it = 0.0, 0
    while it < most and math.sqrt(np.dot(r_l, r_l)) >= target:
        for a in range(m):
            z_l[a] = inv[rows[a]] * r_l[a]
        rho = np.dot(r_l, z_l)
        if rho == 0.0:
            break
        beta = rho / rho_prev if it else 0.0
        for a in range(m):
            p[a] = z_l[a] if it == 0 else z_l[a] + beta * p[a]
            pad[rows[a]] = p[a]
        for a in range(m):
            i, s = rows[a], 0.0
            for jj in range(indptr[i], indptr[i + 1]):
                s += data[jj] * pad[indices[jj]]
            q[a] = coef[i] * p[a] + s
        alpha = rho / np.dot(p, q)
        for a in range(m):
            d[a] += alpha * p[a]
            r_l[a] -= alpha * q[a]
        rho_prev, it = rho, it + 1
    for a in range(m):
        pad[rows[a]] = d[a]
        x[rows[a]] += d[a]
    for t in range(len(touched)):
        i, s = touched[t], 0.0
        for jj in range(indptr[i], indptr[i + 1]):
            s += data[jj] * pad[indices[jj]]
        r[i] -= coef[i] * pad[i] + s
        z[i] = inv[i] * r[i]
    for a in range(m):
        pad[rows[a]] = 0.0
    return it


def _local_cg(local: Any, coef, inv, x, r, z) -> int:  # noqa: ANN001
    """kernels._local_cg compiled (:class:`kernels.LocalRows`' first pass)."""
    k = local.half_k
    return _local_pass(
        _unsigned(k.indptr), _unsigned(k.indices), k.data, coef, inv, x, r, z, local.pad,
        _unsigned(local.rows), _unsigned(local.touched), LOCAL_REDUCTION, LOCAL_MAXITER,
    )  # fmt: skip


@numba.njit(**_NJIT)
def _rings_around(indptr, indices, seeds, rings, na, level, out):
    """multirate.rings_around's rows into ``out``, sorted, those within ``rings`` contacts
    first and then all within one more: returns how many of each. ``level`` (a boolean
    scratch viewed as bytes: 1 a seed, 2 within ``rings``, 3 one ring further) is all
    zero again on return; the rows are read off it in order (no sort)."""
    for s in seeds:
        level[s] = 1
    count, lo, hi, low = 0, 0, 0, na
    for ring in range(rings + 1):
        start = count
        mark = 2 if ring < rings else 3
        for f in range(len(seeds) if ring == 0 else hi - lo):
            g = seeds[f] if ring == 0 else out[lo + f]
            for p in range(indptr[g], indptr[g + 1]):
                c = indices[p]
                if c < na and level[c] == 0:
                    level[c] = mark
                    out[count] = c
                    low = min(low, c)
                    count += 1
        if count == start:
            break
        lo, hi = start, count
    inner = 0
    for i in range(low, na):
        if level[i] == 2:
            out[inner] = i
            inner += 1
    k = inner
    for i in range(low, na):
        if level[i] >= 2:
            out[k] = i
            k += 1
        level[i] = 0
    for s in seeds:
        level[s] = 0
    return inner, count


def rings_around(
    K: sp.csr_array, seeds: np.ndarray, rings: int, na: int, in_set: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """multirate.rings_around, compiled."""
    out = np.empty(2 * na, np.int64)
    inner, count = _rings_around(
        _unsigned(K.indptr), _unsigned(K.indices), _unsigned(seeds), rings, na,
        in_set.view(np.uint8), _unsigned(out),
    )  # fmt: skip
    return out[:inner], out[inner : inner + count]


#: The implicit steps' element-wise passes fused (kernels.jacobi_cg's ``loops`` and the
#: TR-BDF2 step's): the 125,000-element block's slow solves a tenth to a quarter faster
#: (docs/performance.md); and their products.
COMPILED_LOOPS = ImplicitLoops(
    _cg_start,
    _cg_residual,
    _cg_direction,
    _cg_update,
    _first_stage,
    _second_stage,
    _step_books,
    csr_matvec,
    _local_cg,
)


@numba.njit(**_NJIT)
def quadratic_through(x0, x_mid, x_end, h):
    """multirate.quadratic_through in one pass, its arithmetic in its order."""
    g = TRBDF2_GAMMA * h
    det = g * h * (h - g)
    a, b = np.empty(len(x0)), np.empty(len(x0))
    for i in range(len(x0)):
        d1, d2 = x_mid[i] - x0[i], x_end[i] - x0[i]
        a[i] = (d1 * h * h - d2 * g * g) / det
        b[i] = (g * d2 - h * d1) / det
    return a, b


@numba.njit(**_NJIT)
def along(x0, rate, curvature, s):
    """multirate.along in one pass: ``x0 + s (rate + s curvature)``."""
    out = np.empty(len(x0))
    for i in range(len(x0)):
        out[i] = x0[i] + s * (rate[i] + s * curvature[i])
    return out


@numba.njit(**_NJIT)
def predicted(at_t0, prev_T, dt_prev, quad, h, slow):
    """multirate._Multirate._prediction's rate and curvature in one pass: the secant of
    the last step (``dt_prev`` long), the last step's quadratic ``quad = (a, b)`` (``h``
    long) continued where the element was ``slow`` in it (none if ``slow`` is empty)."""
    na0 = len(at_t0)
    rate, curvature = np.empty(na0), np.zeros(na0)
    a, b = quad
    for i in range(na0):
        if i < len(slow) and slow[i]:
            rate[i] = a[i] + 2.0 * b[i] * h
            curvature[i] = b[i]
        else:
            rate[i] = (at_t0[i] - prev_T[i]) / dt_prev if prev_T[i] > 0 else 0.0
    return rate, curvature


@numba.njit(**_NJIT)
def flux_rest(out, diag, T, hA, n_open, t_amb, gp, plate):
    """multirate._Multirate.flux after its product, in one pass: ``out - D T + air T_amb +
    gp T_plate``, numpy's arithmetic in its order (``air = hA n_open``)."""
    for i in range(len(out)):
        out[i] = (out[i] - diag[i] * T[i]) + (hA[i] * n_open[i] * t_amb + gp[i] * plate)


@numba.njit(**_NJIT)
def slow_system(capacity, diag, h, k_sums, rhs, fast_rows):
    """The multirate slow solve's ``coef = C/h + D/2``, right-hand side and column sums
    (``coef + k_sums``) in one pass, as its numpy code has them: 0 on the ``fast_rows``
    but ``coef``."""
    n = len(rhs)
    coef, b, sums = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        c = capacity[i] / h + 0.5 * diag[i]
        coef[i] = c
        b[i] = rhs[i]
        sums[i] = c + k_sums[i]
    for k in fast_rows:
        b[k] = sums[k] = 0.0
    return coef, b, sums


class CompiledHeun:
    """``heun_steps`` (``rk3_steps`` with ``rk3``; same arguments, same results to
    rounding) for the operators of one CSR matrix ``K``; :meth:`fast_pass`, the multirate
    fast set's pass of a macro step (Heun's)."""

    deposit_events = staticmethod(deposit_events)
    fast_set_rows = staticmethod(fast_set_rows)
    quadratic_through = staticmethod(quadratic_through)
    along = staticmethod(along)
    predicted = staticmethod(predicted)
    flux_rest = staticmethod(flux_rest)
    slow_system = staticmethod(slow_system)
    rings_around = staticmethod(rings_around)

    def __init__(self, K: sp.csr_array | None, rk3: bool = False, csr: tuple | None = None):
        self.rk3 = rk3
        if csr is None:
            csr = (K.indptr.astype(np.int64), K.indices.astype(np.int64), K.data.astype(float))
        self.csr = (_unsigned(csr[0]), _unsigned(csr[1]), csr[2])
        size = len(csr[0]) - 1
        self.scratch = np.empty((5, size))  # sums, before, k1, k2, the record's start
        self.dtw, self.fixed = np.empty(size), np.empty(size)
        self.offsets = self.plate = np.empty(0)

    @classmethod
    def from_csr(cls, indptr: np.ndarray, indices: np.ndarray, data: np.ndarray) -> CompiledHeun:
        """The same for the square CSR matrix of these arrays (int64 indices, float
        data), without building a scipy matrix (multirate's fast set, every macro step)."""
        return cls(None, csr=(indptr, indices, data))

    def __call__(
        self,
        op: Operator,
        T: np.ndarray,
        plate: np.ndarray,
        offsets: np.ndarray,
        t_ref: float,
        record: ElementRecord | None,
        printing: bool,
    ) -> tuple[float, float, np.ndarray]:
        rec = _record_args(record)
        if rec is None or op.radiation is not None or op.enthalpy is not None:
            steps = rk3_steps if self.rk3 else heun_steps
            return steps(op, T, plate, offsets, t_ref, record, printing)
        n, m = op.n, len(offsets) - 1
        dt = float(offsets[1] - offsets[0])
        poly = op.lin is not None and op.quad is not None
        dtw = np.multiply(op.w[:n], dt, out=self.dtw[:n])
        lin, quad = (op.lin, op.quad) if poly else (_F, _F)
        ops = (*self.csr, dtw, op.diag, op.gp, op.fixed, lin, quad)
        sums = self._run_steps(m, offsets, plate, t_ref, ops, T, n, rec, record, printing)
        lost, gained = _heun_books(dt, m, op.air[:n], op.gp[:n], sums, plate, op.t_amb)
        return lost, gained, sums.copy()

    def fast_pass(
        self,
        fs: Any,
        t0: float,
        t_mid: float,
        bounds: np.ndarray,
        tf: np.ndarray,
        arrays: tuple[np.ndarray, ...],
        integral: np.ndarray,
        sub: ElementRecord | None,
        frame_times: np.ndarray,
    ) -> tuple[float, int, list[np.ndarray]] | None:
        """The loop of ``_FastSet.run`` (``fs``) while printing, in one compiled pass that
        stops only for what the records' own code takes: ``(w2, steps, frames)``, the
        owner's energy books updated; None where only that loop can take it. ``arrays``:
        the fast set's ``w, diag, gp, air`` and its slow neighbours' forcing ``b0, b1, b2``."""
        rec = _record_args(sub)
        if rec is None:
            return None
        o, t0 = fs.owner, float(t0)
        events = fs.flat_events if fs.flat_events is not None else _flat_events(fs.events)
        widest = int(np.ceil(np.diff(bounds) / o.dt_fine).max(initial=1.0)) + 2
        if len(self.offsets) < widest + 1:
            self.offsets, self.plate = np.empty(2 * widest + 2), np.empty(2 * widest + 2)
        index = fs.index
        news = (o.dep_temp[index], o.inv_c[index], o.st.gp[index], frame_times)
        frames = np.empty((len(frame_times), fs.m))
        state = np.zeros(14, np.int64)
        state[_N_ACT] = fs.n_old
        books = np.array([o.st.lost_air, o.st.from_plate, 0.0])
        plate_c = float(o.params.plate_temperature)
        times = (t0, float(t_mid), EVENT_RESOLUTION, float(o.dt_fine), float(o.t_amb), plate_c)
        work = (self.offsets, self.plate, self.dtw, self.fixed, self.scratch, RECORD_STRIDE)
        while True:
            act = _activation_args(sub, state)
            code = _fast_run(
                state, books, bounds, times, events, news, frames, self.csr, arrays, tf,
                integral, work, rec, act,
            )  # fmt: skip
            if sub is not None and sub.contacts is not None and state[_ROWS_FIXED]:
                sub.contacts._rows.k = int(state[_ROWS_K])
                sub.contacts._activations = int(state[_ACTIVATIONS])
            if code == _DONE:
                break
            if code == _ACTIVATE:
                assert sub is not None
                e = int(state[_FAILED])
                new = slice(int(events[1][e]), int(events[2][e]))
                sub.activate(new, tf, float(bounds[state[_BOUND]]))
            else:  # a record step only the record's code takes (as _run_steps does)
                assert sub is not None
                i, n = int(state[_STEP]), int(state[_N_ACT])
                first = i - i % RECORD_STRIDE
                span = float(self.offsets[i + 1] - self.offsets[first])
                t_first = t0 + self.offsets[first]
                before, after = self.scratch[4, :n], tf[:n]
                if not record_step(sub, t_first, span, before, after):
                    sub.step(t_first, span, before, after, printing=True)
                state[_STEP] = i + 1
            rec = _record_args(sub)
            assert rec is not None  # (the kind of record does not change within a run)
        o.st.lost_air, o.st.from_plate = float(books[0]), float(books[1])
        return float(books[2]), int(state[_STEPS]), list(frames[: state[_FRAMES]])

    def _run_steps(self, m, offsets, plate, t_ref, ops, T, n, rec, record, printing) -> np.ndarray:  # noqa: ANN001
        """Run :func:`_steps` to the end, the record steps it leaves taken by
        :func:`record_step` (or the record's own code); returns the sum of ``T + T*``."""
        scratch = tuple(self.scratch[:, :n])  # (sums zeroed by _steps)
        i = 0
        while i < m:
            i = _steps(
                i, m, offsets, plate, float(t_ref), ops, T, n, scratch, RECORD_STRIDE, rec, self.rk3
            )
            if rec[0][2]:  # (the rows the reheats brought back)
                record.contacts._rows.k = int(rec[5][1])
            if i < m:
                first = i - i % RECORD_STRIDE
                span = float(offsets[i + 1] - offsets[first])
                assert record is not None
                t_first = t_ref + offsets[first]
                if not record_step(record, t_first, span, scratch[4], T[:n]):
                    record.step(t_first, span, scratch[4], T[:n], printing=printing)
                i += 1
                rec = _record_args(record)
                assert rec is not None  # (the kind of record does not change within a run)
        return scratch[0]


#: What a record calls instead of its own step and activate (ElementRecord.kernels).
RECORD_KERNELS = SimpleNamespace(
    step=record_step,
    activate=record_activate,
    take_contacts=take_contacts,
    put_contacts=put_contacts,
    rebuild_rows=rebuild_rows,
)
