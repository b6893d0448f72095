"""Heun's steps and the records' updates compiled with numba, fused in one loop.

The numpy kernel (:func:`gcode_dem.stepping.kernels.heun_steps`) spends most of its time in
the calls themselves at the sizes where the explicit method is used: a dozen array
operations per step, and as many again in the element and contact records. Here one
compiled loop takes every step of a block, the element record's update (time above Tg,
crossings, reheat peaks) and the contact record's update of its followed rows (interface
temperatures, time above the bonding threshold, healing), in the same order of operations.

When an element rises above the bonding threshold and has a contact that is not followed
(a reheat), or the contact record must rebuild its followed set, the loop stops after that
step's temperatures and element record; the caller does that step's contact update in
Python (:meth:`ContactRecord.step`) and enters the loop again for the rest.

numba is imported when this module is (lazily, only for parts big enough for it to pay,
see :func:`gcode_dem.stepping.kernels.use_compiled`); compiled code is cached on disk.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_JIT = {"cache": True, "nogil": True}


@numba.njit(**_JIT)
def _matvec(indptr, indices, data, x, out, rows):  # noqa: ANN001
    """``out[:rows] += (K @ x)[:rows]`` for CSR ``K`` (the order of scipy's own kernel)."""
    for i in range(rows):
        s = 0.0
        for p in range(indptr[i], indptr[i + 1]):
            s += data[p] * x[indices[p]]
        out[i] += s


@numba.njit(**_JIT)
def _increment(k, indptr, indices, data, T, diag, forcing, dtw, n):  # noqa: ANN001
    """``k = dt/C (K T - D T + f)`` on the first ``n`` elements."""
    for i in range(n):
        k[i] = 0.0
    _matvec(indptr, indices, data, T, k, n)
    for i in range(n):
        k[i] = (k[i] - diag[i] * T[i] + forcing[i]) * dtw[i]


@numba.njit(**_JIT)
def _forcing(out, gp, plate, fixed, lin, quad, s, n, has_poly):  # noqa: ANN001
    for i in range(n):
        out[i] = gp[i] * plate + fixed[i]
        if has_poly:
            out[i] += (lin[i] + quad[i] * s) * s


@numba.njit(**_JIT)
def _element_step(t0, dt, before, after, n, el, tg, tol, tracking, risen):  # noqa: ANN001
    """:meth:`ElementRecord._step_elements` on ``n`` elements; the elements that rose
    above Tg go to ``risen`` (their count is returned, -1 when Tg is not followed)."""
    time_above, last_below, reheat, above, low = el
    for i in range(n):
        if after[i] < low[i]:
            low[i] = after[i]
        if after[i] > low[i] + tol:
            # np.fmax: NaN-aware
            if math.isnan(reheat[i]) or after[i] > reheat[i]:
                reheat[i] = after[i]
    if not tracking:
        return -1
    count = 0
    for i in range(n):
        prev = above[i]
        if prev:
            time_above[i] += dt
        now = after[i] >= tg
        if prev != now:
            b, a = before[i], after[i]
            frac = min(max((b - tg) / (b - a), 0.0), 1.0)
            if prev:
                time_above[i] += -(1 - frac) * dt
                last_below[i] = t0 + frac * dt
            else:
                time_above[i] += (1 - frac) * dt
                last_below[i] = np.nan
                risen[count] = i
                count += 1
        above[i] = now
    return count


@numba.njit(**_JIT)
def _needs_python(risen, count, element_ptr, of_element, formed, followed):  # noqa: ANN001
    """Whether a risen element has a formed contact that is not followed (a reheat)."""
    for j in range(count):
        e = risen[j]
        for p in range(element_ptr[e], element_ptr[e + 1]):
            c = of_element[p]
            if not math.isnan(formed[c]) and not followed[c]:
                return True
    return False


@numba.njit(**_JIT)
def _rate(T, model, a, b, shift, lowest):  # noqa: ANN001
    if not (T >= lowest):
        return 0.0
    if model == 1:  # arrhenius
        return math.exp(a - b / T)
    return math.exp(a - b / (T + shift))


@numba.njit(**_JIT)
def _contact_rows(t0, dt, after, k, h0, rows, csr, full, thr, rate):  # noqa: ANN001
    """:meth:`ContactRecord.step` on the followed rows ``0 .. k-1``."""
    idx, peak, time_above, integral, was, rate_prev, tif = rows
    p_indptr, p_indices, p_data = csr
    last_below, ever_above = full
    model, ra, rb, shift, lowest = rate
    for r in range(k):
        t_a = 0.0
        for p in range(p_indptr[r], p_indptr[r + 1]):
            t_a += p_data[p] * after[p_indices[p]]
        if math.isnan(peak[r]) or t_a > peak[r]:
            peak[r] = t_a
        now = t_a >= thr
        if was[r]:
            time_above[r] += dt
        if now != was[r]:
            b = tif[r]
            cross = min(max((b - thr) / (b - t_a), 0.0), 1.0)
            c = idx[r]
            if was[r]:
                time_above[r] += (cross - 1.0) * dt
                last_below[c] = t0 + cross * dt
            else:
                time_above[r] += (1.0 - cross) * dt
                last_below[c] = np.nan
                ever_above[c] = True
        if r >= h0:
            rr = _rate(t_a, model, ra, rb, shift, lowest)
            integral[r] += 0.5 * dt * (rate_prev[r] + rr)
            rate_prev[r] = rr
        was[r] = now
        tif[r] = t_a


@numba.njit(**_JIT)
def _hot_changes(after, n, thr, hot_elements, risen):  # noqa: ANN001
    """Elements newly at or above ``thr`` (the contact record's own watch)."""
    count = 0
    for i in range(n):
        hot = after[i] >= thr
        if hot and not hot_elements[i]:
            risen[count] = i
            count += 1
        hot_elements[i] = hot
    return count


@numba.njit(**_JIT)
def heun_block(first, m, dt, t_ref, offsets, plate, T, op, sums, energy, rec, con):  # noqa: ANN001
    """Heun's steps ``first .. m-1`` of a block (see :func:`kernels.heun_steps`) with the
    records. Returns ``m``, or ``-(s + 1)`` when step ``s``'s contact update is the
    caller's (the ``before`` buffer, ``T`` and ``risen[:n_risen[0]]`` hold that step)."""
    indptr, indices, data, n, w, diag, fixed, gp, lin, quad, has_poly = op
    k1, k2, before, trial, scratch, f_start, f_end = energy[0]
    record_on, el, tg, tol, tracking, printing, risen, n_risen = rec
    contacts_on, same_thr, thr, adjacency, formed, followed, hot, dirty, rows, csr = con[:10]
    k, h0, full, rate = con[10:]
    dtw = scratch
    for i in range(n):
        dtw[i] = dt * w[i]
    _forcing(f_end, gp, plate[first], fixed, lin, quad, offsets[first], n, has_poly)
    for step in range(first, m):
        for i in range(n):
            f_start[i] = f_end[i]
        _forcing(f_end, gp, plate[step + 1], fixed, lin, quad, offsets[step + 1], n, has_poly)
        for i in range(n):
            before[i] = T[i]
        _increment(k1, indptr, indices, data, T, diag, f_start, dtw, n)
        for i in range(n):
            trial[i] = before[i] + k1[i]
            T[i] = trial[i]
        _increment(k2, indptr, indices, data, T, diag, f_end, dtw, n)
        for i in range(n):
            T[i] = before[i] + (k2[i] + k1[i]) * 0.5
            sums[i] += before[i]
            sums[i] += trial[i]
        if not record_on:
            continue
        t0 = t_ref + offsets[step]
        count = -1
        if printing or tracking:
            count = _element_step(t0, dt, before, T, n, el, tg, tol, tracking, risen)
        if not contacts_on:
            continue
        if count < 0 or not same_thr:
            count = _hot_changes(T, n, thr, hot, risen)
        n_risen[0] = count
        if dirty or _needs_python(risen, count, adjacency[0], adjacency[1], formed, followed):
            return -(step + 1)
        if k > 0:
            _contact_rows(t0, dt, T, k, h0, rows, csr, full, thr, rate)
    return m
