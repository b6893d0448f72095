"""What would one coarse TR-BDF2 step over the bulk alone cost, and how far is it off?

``python bench/bulk_coarse.py LAYERS ROWS COLUMNS T0 H RINGS`` runs ``gd.rectangle(LAYERS,
ROWS, COLUMNS)`` in memory and captures the temperatures at the macro steps starting at
T0 - 2H, T0 - H, T0 and T0 + H (or just after); then steps the bulk (the deposited elements
more than RINGS contacts from any deposited in [T0 - 30 s, T0 + H]) over that span in one
TR-BDF2 step, the rest of the part along its chord between the run's own values, by
Jacobi-preconditioned CG to multirate's stopping rule (1e-7) from three first guesses,
and prints the products and the bulk's end against the fine run's. docs/performance.md
("The twenty-second session") has the figures.
"""

from __future__ import annotations

import sys

import numpy as np
import scipy.sparse as sp
from local_cg import jacobi_cg  # (bench/, beside this script)

import gcode_dem as gd
from gcode_dem.stepping import multirate
from gcode_dem.stepping.kernels import TRBDF2_A, TRBDF2_B, TRBDF2_GAMMA, TRBDF2_W


class _Captured(Exception):
    pass


def capture(layers: int, rows: int, columns: int, targets: list[float]) -> tuple[list, dict]:
    """``(t, T, na)`` at the first macro step starting at or after each target, and the
    network then (the run stops there)."""
    caps: list = []
    net: dict = {}
    macro_step = multirate._Multirate.macro_step

    def spy(self, t0, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        if t0 >= targets[len(caps)] - 1e-9:
            caps.append((t0, self.st.T.copy(), self.st.na))
            if len(caps) == len(targets):
                st = self.st
                net.update(K=self.K.tocsr(), diag=st.diag.copy(), gp=st.gp.copy())
                net.update(air=st.hA * st.n_open, cap=self.capacity.copy(), n=self.n)
                net.update(dep=self.dep_time.copy(), t_amb=self.t_amb, plate=self.plate(t0))
                raise _Captured
        return macro_step(self, t0, *args, **kwargs)

    multirate._Multirate.macro_step = spy
    try:
        gd.simulate(gd.rectangle(layers, rows, columns))
    except _Captured:
        pass
    finally:
        multirate._Multirate.macro_step = macro_step
    return caps, net


def pcg(A: sp.csr_array, b: np.ndarray, x: np.ndarray, rtol: float = 1e-7) -> tuple:
    """Jacobi-preconditioned CG to ``||r|| < rtol ||b||``: ``(x, products)`` (the start
    residual's one)."""
    x, iterations = jacobi_cg(A, b, x, rtol * np.linalg.norm(b))
    return x, iterations + 1


def main(argv: list[str]) -> None:
    layers, rows, columns = (int(v) for v in argv[:3])
    t_0, span, rings = float(argv[3]), float(argv[4]), int(argv[5])
    caps, net = capture(layers, rows, columns, [t_0 + k * span for k in (-2, -1, 0, 1)])
    (tm2, Tm2, _), (tm1, Tm1, _), (t0, Ta, na0), (t1, Tb, na1) = caps
    h, K, dep = t1 - t0, net["K"], net["dep"]
    seeds = np.flatnonzero((dep >= t0 - 30.0) & (dep < t1 + 1e-9))
    near, _ = multirate.rings_around(K, seeds, rings, na1, np.zeros(net["n"], bool))
    top = np.zeros(net["n"], bool)
    top[seeds], top[near] = True, True
    bulk = np.flatnonzero(~top[:na0])
    others = np.setdiff1d(np.arange(na1), bulk)
    print(f"t = {tm2:.2f} {tm1:.2f} {t0:.2f} {t1:.2f} s; bulk {len(bulk)} of {na0} deposited")
    K_b = K[bulk]
    L = sp.diags(net["diag"][bulk]) - K_b[:, bulk]
    cap, fixed = net["cap"][bulk], net["air"][bulk] * net["t_amb"] + net["gp"][bulk] * net["plate"]

    def forcing(s: float) -> np.ndarray:  # the rest along its chord, s in [0, 1]
        return K_b[:, others] @ (Ta[others] + s * (Tb[others] - Ta[others])) + fixed

    x0, g = Ta[bulk], TRBDF2_GAMMA * h
    A1 = (sp.diags(cap / g) + 0.5 * L).tocsr()
    b1 = cap / g * x0 + 0.5 * (forcing(0.0) - L @ x0) + 0.5 * forcing(TRBDF2_GAMMA)
    A2 = (sp.diags(cap / (TRBDF2_W * h)) + L).tocsr()
    past = np.array([tm2 - t0, tm1 - t0, 0.0])
    values = (Tm2[bulk], Tm1[bulk], x0)

    def quadratic(s: float) -> np.ndarray:  # through the three captured values
        out = np.zeros_like(x0)
        for i in range(3):
            others_i = [j for j in range(3) if j != i]
            weight = np.prod([(s - past[j]) / (past[i] - past[j]) for j in others_i])
            out += weight * values[i]
        return out

    guesses = {
        "held": lambda s: x0,
        "linear": lambda s: x0 + s * (x0 - Tm1[bulk]) / (t0 - tm1),
        "quadratic": quadratic,
    }
    fine = Tb[bulk]
    for name, guess in guesses.items():
        x_mid, n1 = pcg(A1, b1, guess(g))
        b2 = cap / (TRBDF2_W * h) * (TRBDF2_A * x_mid - TRBDF2_B * x0) + forcing(1.0)
        x_end, n2 = pcg(A2, b2, guess(h) + (x_mid - guess(g)) / TRBDF2_GAMMA)
        off = np.abs(x_end - fine)
        print(
            f"{name:>9}: products {n1} + {n2}; the end {off.max():.4f} K off the fine run's "
            f"(p99 {np.percentile(off, 99):.4f} K)"
        )
    print(f"the macro steps' solves over the span: about {h / 0.25 * 2 * 2.9:.0f} products")


if __name__ == "__main__":
    main(sys.argv[1:])
