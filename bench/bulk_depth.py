"""How deep under the newest elements would a bulk level stepped apart have to start?

From frames of a multirate run of ``gd.rectangle(LAYERS, ROWS, COLUMNS)``, one coarse
TR-BDF2 step of ``H`` seconds of the whole deposited part (no depositions in it) against the
run ``H`` later, its error binned by ring depth (contacts) from the elements deposited in the
last ``AGE`` seconds and the next ``H``: where a bulk coupled to the rest by such a coarse
step would be right. ``python bench/bulk_depth.py 20 35 35 4 30`` (about 20 s);
docs/performance.md has the figures.
"""

from __future__ import annotations

import sys

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import gcode_dem as gd
from gcode_dem.stepping.kernels import TRBDF2_A, TRBDF2_B, TRBDF2_GAMMA, TRBDF2_W
from gcode_dem.stepping.state import State


def ring_depth(K: sp.csr_array, start: np.ndarray, most: int = 30) -> np.ndarray:
    """Contacts from the elements ``start`` (boolean) to each element (10**6 beyond ``most``)."""
    depth = np.full(K.shape[0], 10**6)
    depth[start] = 0
    front, pattern = np.flatnonzero(start), (K != 0).astype(np.int8).tocsr()
    for d in range(1, most + 1):
        near = np.unique(pattern[front].indices)
        front = near[depth[near] > d]
        if not len(front):
            break
        depth[front] = d
    return depth


def main(argv: list[str]) -> int:
    layers, rows, columns = (int(x) for x in argv[:3])
    H, age = float(argv[3]), float(argv[4])
    params = gd.Parameters()
    model = gd.build_model(gd.rectangle(layers, rows, columns), params)
    ds = gd.run_model(model)
    times, frames = ds.time.values, ds.temperature.values
    problem, dep = model.problem, model.problem.deposition_time
    K = problem.conductance_matrix.tocsr()
    for fraction in (0.7, 0.9):
        i0 = int(np.argmin(abs(times - fraction * model.schedule.print_end)))
        i1 = int(np.argmin(abs(times - (times[i0] + H))))
        t0, h = times[i0], times[i1] - times[i0]
        st = State(problem)
        na = int(np.searchsorted(dep, t0 + 1e-9, side="right"))
        st.deposit(na)
        T0, cap = frames[i0, :na], model.network.capacity[:na]
        L = (sp.diags(st.diag[:na]) - K[:na, :na]).tocsc()
        f = st.air(na) * params.ambient_temperature + st.gp[:na] * params.plate_temperature
        g, wh = TRBDF2_GAMMA * h, TRBDF2_W * h
        mid = spla.spsolve((sp.diags(cap / g) + 0.5 * L).tocsc(), cap / g * T0 - 0.5 * (L @ T0) + f)
        rhs = cap / wh * (TRBDF2_A * mid - TRBDF2_B * T0) + f
        end = spla.spsolve((sp.diags(cap / wh) + L).tocsc(), rhs)
        err = np.abs(end - frames[i1, :na])
        depth = ring_depth(K, (dep >= t0 - age) & (dep <= t0 + h + 1.0))[:na]
        print(f"t0 = {t0:.0f} s, H = {h:.2f} s, {na} deposited")
        for d in range(1, 21):
            at = depth == d
            if at.any():
                print(f"  depth {d:2d}: {at.sum():6d} elements, worst {err[at].max():.4f} K")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
