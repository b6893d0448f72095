"""The implicit steps with numpy's element-wise passes and with the compiled ones.

``python bench/cg_loops.py LAYERS ROWS COLUMNS [ROWS_SOLVED]`` builds ``gd.rectangle(LAYERS,
ROWS, COLUMNS)``, takes a TR-BDF2 stage's system of its first ``ROWS_SOLVED`` elements (all
by default; every 97th row held, as the fast set's are) with a first guess 10 mK off the
solution, and prints the time of a conjugate-gradient solve by ``kernels.NUMPY_LOOPS`` and
by ``compiled.COMPILED_LOOPS``, and of a TR-BDF2 step's own passes (its solves replaced by
their first guesses, with sources and weights as the slow set's), best of three rounds of
20, and whether the two agree to the bit. docs/performance.md has the figures.
"""

from __future__ import annotations

import sys
import time

import numpy as np

import gcode_dem as gd
from gcode_dem.stepping.compiled import COMPILED_LOOPS
from gcode_dem.stepping.kernels import (
    NUMPY_LOOPS,
    TRBDF2_GAMMA,
    ImplicitSystem,
    jacobi_cg,
    product_adder,
    trbdf2_step,
)

SLOW_CG_TOLERANCE = 1e-7
ROUNDS, SOLVES = 3, 20


def main() -> None:
    layers, rows, columns = (int(a) for a in sys.argv[1:4])
    net = gd.build_model(gd.rectangle(layers, rows, columns)).network
    K = net.conductance_matrix()
    n = K.shape[0]
    na = int(sys.argv[4]) if len(sys.argv) > 4 else n
    degree = np.asarray(K.sum(axis=1)).ravel()
    diag = degree + net.plate_conductance + 2 * net.face_convection
    h = TRBDF2_GAMMA * 0.25  # (a macro step's first stage)
    coef = (net.capacity / h + 0.5 * diag)[:na].copy()
    add_half_k = product_adder(-0.5 * K)
    rng = np.random.default_rng(0)
    exact, pad = 400.0 + 50.0 * rng.random(na), np.zeros(n)
    b = coef * exact
    pad[:na] = exact
    add_half_k(pad, b)
    pad[:] = 0.0
    guess = exact + 1e-2 * rng.standard_normal(na)
    held = np.arange(0, na, 97)
    b[held], guess[held] = 0.0, 0.0
    for loops in (NUMPY_LOOPS, COMPILED_LOOPS):  # (numba's first call compiles or loads)
        jacobi_cg(add_half_k, coef, b, guess, pad, SLOW_CG_TOLERANCE, held, loops=loops)
    best = {"numpy": np.inf, "compiled": np.inf}
    for _ in range(ROUNDS):
        for name, loops in (("numpy", NUMPY_LOOPS), ("compiled", COMPILED_LOOPS)):
            start = time.perf_counter()
            for _ in range(SOLVES):
                x = jacobi_cg(add_half_k, coef, b, guess, pad, SLOW_CG_TOLERANCE, held, loops=loops)
            best[name] = min(best[name], (time.perf_counter() - start) / SOLVES)
            if name == "numpy":
                reference = x
    print(
        f"{na} of {n} rows: numpy {1e3 * best['numpy']:.2f} ms a solve, compiled "
        f"{1e3 * best['compiled']:.2f} ms; the same to the bit: {np.array_equal(reference, x)}"
    )
    step_passes(net, na, rng)


def step_passes(net: object, na: int, rng: np.random.Generator) -> None:
    """A TR-BDF2 step's own passes, the solves returning their guesses."""
    capacity, T = net.capacity[:na], 400.0 + 50.0 * rng.random(na)
    air, gp = net.face_convection[:na].copy(), net.plate_conductance[:na].copy()
    flux0, extra = rng.standard_normal(na), (rng.standard_normal(na), rng.standard_normal(na))
    weight = (rng.random(na) > 0.05).astype(float)
    guess = (T + 0.01, T + 0.02)
    got, best = {}, {}
    for name, loops in (("numpy", NUMPY_LOOPS), ("compiled", COMPILED_LOOPS)):
        system = ImplicitSystem(
            capacity, air, gp, 300.0, lambda h, b, x0: x0.copy(), weight, loops=loops
        )
        step = (system, T, 0.25, (333.0, 333.0, 333.0), flux0, extra, guess)
        trbdf2_step(*step)
        best[name] = np.inf
        for _ in range(ROUNDS):
            start = time.perf_counter()
            for _ in range(SOLVES):
                got[name] = trbdf2_step(*step)
            best[name] = min(best[name], (time.perf_counter() - start) / SOLVES)
    same = all(np.array_equal(a, b) for a, b in zip(got["numpy"], got["compiled"], strict=True))
    print(
        f"a TR-BDF2 step's own passes: numpy {1e3 * best['numpy']:.2f} ms, compiled "
        f"{1e3 * best['compiled']:.2f} ms; the same to the bit: {same}"
    )


if __name__ == "__main__":
    main()
