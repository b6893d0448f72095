"""A bulk level in one dimension: is there a coupling that lets old elements take long steps?

A column of elements (capacity C, contacts K: C/K = 0.15 s; the bottom one on the plate),
one deposited on top every 2 s at 483 K. The top (the last 10 s of depositions and 3 more
elements) takes TR-BDF2 steps of 0.25 s; the bulk below takes one step of H per span of
H / 0.25 s top steps. Against TR-BDF2 at 5 ms for the whole column, every second:

- ``lagged``: each side sees the other's last value (zero-order hold), both implicit, the
  energy they disagree on paid into the bulk's next step;
- ``predicted``: as multirate couples its fast and slow sets, the top first, seeing the
  bulk's interface value along its change over the last span continued, then the bulk
  seeing the top's mean, the energy they disagree on put into the top's interface element;
- ``deferred``: the same, that energy paid into the top's interface element as a source
  spread over the next span instead of at once;
- ``implicit-1`` / ``implicit-2``: the same flux on both sides (conservative), solved by
  passes over the top until the bulk's interface value settles: the top sees the bulk's end
  value (backward-Euler bulk) or its linear interpolant (trapezoidal bulk).

``python bench/bulk_column.py``; docs/performance.md has the figures and what they mean.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

GAMMA = 2 - np.sqrt(2)
W = (1 - GAMMA) / (2 - GAMMA)
A_ = 1 / (GAMMA * (2 - GAMMA))
B_ = (1 - GAMMA) ** 2 / (GAMMA * (2 - GAMMA))
Q0, Q1 = A_ * GAMMA / 2, W
N, EVERY, C, K, HA, GP = 40, 2.0, 7.5e-5, 4.9e-4, 1e-5, 1e-3
T_AMB, T_PLATE, T_DEP = 300.0, 333.0, 483.0
H_TOP, AGE, RINGS = 0.25, 10.0, 3
DEP = np.arange(N) * EVERY
END = DEP[-1] + 60.0
K_FULL = sp.diags([np.full(N - 1, K), np.full(N - 1, K)], [-1, 1]).tocsr()


def laplacian(na: int) -> sp.csr_matrix:
    k = K_FULL[:na, :na]
    return (
        sp.diags(np.asarray(k.sum(axis=1)).ravel() + HA + np.r_[GP, np.zeros(na - 1)]) - k
    ).tocsr()


def forcing(na: int) -> np.ndarray:
    return HA * T_AMB + np.r_[GP * T_PLATE, np.zeros(na - 1)]


def trbdf2(L, f, T, h):  # noqa: ANN001, ANN201 - C dT/dt = -L T + f, f constant
    g, wh, cap = GAMMA * h, W * h, np.full(len(T), C)
    mid = spla.spsolve(
        (sp.diags(cap / g) + 0.5 * L).tocsc(), cap / g * T + 0.5 * (-L @ T + f) + 0.5 * f
    )
    end = spla.spsolve((sp.diags(cap / wh) + L).tocsc(), cap / wh * (A_ * mid - B_ * T) + f)
    return mid, end


def deposit(T: np.ndarray, na: int, t: float) -> int:
    nb = int(np.searchsorted(DEP, t + 1e-9, side="right"))
    T[na:nb] = T_DEP
    return max(na, nb)


def reference(h: float = 0.005) -> dict[int, np.ndarray]:
    T, t, na, out = np.zeros(N), 0.0, 0, {}
    while t < END - 1e-9:
        na = deposit(T, na, t)
        _, T[:na] = trbdf2(laplacian(na), forcing(na), T[:na], h)
        t = round(t + h, 9)
        if abs(t - round(t)) < 1e-9:
            out[round(t)] = T.copy()
    return out


def two_level(
    H: float, coupling: str, tol: float = 1e-4, secant: bool = False
) -> tuple[dict, float]:
    """Frames every second and the mean number of passes over the top per span (``secant``:
    the interface value by the secant method instead of plain passes)."""
    m = round(H / H_TOP)
    T, t, na, out, passes, owed = np.zeros(N), 0.0, 0, {}, [], np.zeros(N)
    last_start = None  # (predicted) the column at the last span's start
    owed_top = 0.0  # (deferred) energy owed to the top's interface element, J
    while t < END - 1e-9:
        tc, na = t, deposit(T, na, t)
        nbulk = max(0, int(np.searchsorted(DEP, tc - AGE, side="left")) - RINGS)
        if tc + H > DEP[-1] + AGE + 10:
            nbulk = 0  # the last spans: one level
        T0, na0 = T.copy(), na
        b0 = T0[nbulk - 1] if nbulk else 0.0
        b_end, last = b0, None
        if coupling in ("predicted", "deferred") and nbulk and last_start is not None:
            b_end = 2 * b0 - last_start[nbulk - 1]
        for done in range(1, 61):  # noqa: B007 - the passes taken, read after the loop
            T[:], na, s_int, frames = T0, na0, 0.0, {}
            for k in range(m):
                na = deposit(T, na, tc + k * H_TOP)
                f = forcing(na)[nbulk:].copy()
                if coupling == "deferred" and nbulk:
                    f[0] += owed_top / H
                if nbulk:  # the bulk's interface value the top sees over this step
                    mid = (k + 0.5) / m
                    # (lagged: one pass, b_end is still b0, the last value)
                    ramp = coupling in ("implicit-2", "predicted", "deferred")
                    f[0] += K * (b0 + mid * (b_end - b0) if ramp else b_end)
                xm, xe = trbdf2(laplacian(na)[nbulk:, nbulk:], f, T[nbulk:na], H_TOP)
                if nbulk:
                    s_int += H_TOP * (Q0 * (T[nbulk] + xm[0]) + Q1 * xe[0])
                T[nbulk:na] = xe
                key = round(tc + (k + 1) * H_TOP, 9)
                if abs(key - round(key)) < 1e-9:
                    frames[round(key)] = T.copy()
            if not nbulk:
                break
            Lb = laplacian(nbulk + 1)[:nbulk, :nbulk]
            fb = forcing(nbulk)
            fb[-1] += K * s_int / H
            cap = np.full(nbulk, C)
            if coupling == "implicit-2":  # trapezoidal bulk: its flux is the top's
                xb = spla.spsolve(
                    (sp.diags(cap / H) + 0.5 * Lb).tocsc(),
                    cap / H * T0[:nbulk] - 0.5 * (Lb @ T0[:nbulk]) + fb,
                )
            elif coupling == "implicit-1":  # backward Euler: its flux is the top's
                xb = spla.spsolve((sp.diags(cap / H) + Lb).tocsc(), cap / H * T0[:nbulk] + fb)
            elif coupling == "deferred":  # TR-BDF2, the disagreement paid over the next span
                xmb, xb = trbdf2(Lb, fb, T0[:nbulk], H)
                took = K * s_int - H * K * (Q0 * (T0[nbulk - 1] + xmb[-1]) + Q1 * xb[-1])
                owed_top = K * (s_int - H * 0.5 * (b0 + b_end)) - took
                break
            elif coupling == "predicted":  # TR-BDF2, the disagreement put into the top
                xmb, xb = trbdf2(Lb, fb, T0[:nbulk], H)
                took = K * s_int - H * K * (Q0 * (T0[nbulk - 1] + xmb[-1]) + Q1 * xb[-1])
                gave = K * (s_int - H * 0.5 * (b0 + b_end))
                T[nbulk] -= (took - gave) / C
                break
            else:  # lagged: TR-BDF2, the energy in disagreement paid next span
                fb += owed[:nbulk] / H
                xmb, xb = trbdf2(Lb, fb, T0[:nbulk], H)
                took = H * K * s_int / H - H * K * (Q0 * (T0[nbulk - 1] + xmb[-1]) + Q1 * xb[-1])
                gave = K * (s_int - H * b0)
                owed[:nbulk] = 0.0
                owed[nbulk - 1] = gave - took
                break
            residual = xb[-1] - b_end  # the fixed point's: the bulk's answer minus the guess
            if abs(residual) < tol:
                break
            if secant and last is not None:  # the map is affine: the secant solves it
                slope = (residual - last[1]) / (b_end - last[0])
                last, b_end = (b_end, residual), b_end - residual / slope
            else:
                last, b_end = (b_end, residual), xb[-1]
        passes.append(done)
        last_start = T0
        if nbulk:
            T[:nbulk] = xb
            for key, frame in frames.items():
                frame[:nbulk] = T0[:nbulk] + (key - tc) / H * (xb - T0[:nbulk])
        elif owed.any():
            T += owed / C
            owed[:] = 0.0
        out.update(frames)
        t = round(tc + H, 9)
    return out, float(np.mean(passes))


def main() -> None:
    ref = reference()
    print(f"{'coupling':<19} {'H':>5} {'worst':>9} {'passes':>7} {'sum vs ref':>10}")
    for coupling, secant in (
        ("lagged", False),
        ("predicted", False),
        ("deferred", False),
        ("implicit-1", False),
        ("implicit-2", False),
        ("implicit-2", True),
    ):
        for H in (0.25, 1.0, 4.0):
            got, passes = two_level(H, coupling, secant=secant)
            label = coupling + (" + secant" if secant else "")
            keys = [k for k in sorted(set(ref) & set(got)) if k > 0]
            n_at = [int(np.searchsorted(DEP, k, side="right")) for k in keys]
            worst = max(
                np.max(np.abs(got[k][:n] - ref[k][:n])) for k, n in zip(keys, n_at, strict=True)
            )
            energy = got[keys[-1]].sum() / ref[keys[-1]].sum() - 1
            print(f"{label:<19} {H:>4.2f}s {worst:>8.3f}K {passes:>7.2f} {energy:>10.1e}")


if __name__ == "__main__":
    main()
