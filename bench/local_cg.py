"""Would a local solve on the newest rows cut the slow set's conjugate-gradient work?

For each slow-set solve of a multirate run of ``gd.rectangle(LAYERS, ROWS, COLUMNS)`` (more
than 4,000 rows): the share of the initial residual (after the predicted guess) in the newest
``FRACTION`` of the rows, and the row-products of Jacobi-CG from the guess against those of a
local solve on those rows followed by the global one, with the solver's stopping rule.
``python bench/local_cg.py 20 35 35 0.1`` (a few minutes); docs/performance.md has the figures.
"""

from __future__ import annotations

import sys

import numpy as np
import scipy.sparse as sp

import gcode_dem as gd
from gcode_dem.stepping import multirate


def jacobi_cg(A: sp.csr_array, b: np.ndarray, x: np.ndarray, tol: float) -> tuple:
    """Jacobi-preconditioned CG until ``||r|| < tol``: ``(x, iterations)``."""
    d = A.diagonal()
    inv = np.where(d != 0, 1 / d, 0.0)
    r, p, rho0, it = b - A @ x, None, 0.0, 0
    while np.linalg.norm(r) >= tol and it < 500:
        z = inv * r
        rho = r @ z
        p = z if p is None else z + rho / rho0 * p
        q = A @ p
        alpha = rho / (p @ q)
        x, r, rho0, it = x + alpha * p, r - alpha * q, rho, it + 1
    return x, it


def main(argv: list[str]) -> int:
    layers, rows, columns = (int(x) for x in argv[:3])
    fraction = float(argv[3])
    found = []
    solver = multirate._Multirate.cg_solver

    def cg_solver(self, na, slow, to_fast=None):  # noqa: ANN001, ANN202
        solve = solver(self, na, slow, to_fast)

        def measured(h, rhs, guess):  # noqa: ANN001, ANN202
            if na > 4000:
                coef = self.capacity[:na] / h + 0.5 * self.st.diag[:na]
                b, x0 = np.where(slow, rhs, 0.0), np.where(slow, guess, 0.0)
                S = sp.diags(slow.astype(float))
                A = (S @ (sp.diags(coef) - 0.5 * self.K[:na, :na]) @ S).tocsr()
                A = A + sp.diags((~slow).astype(float))
                tol = multirate.SLOW_CG_TOLERANCE * np.linalg.norm(b)
                _, alone = jacobi_cg(A, b, x0.copy(), tol)
                a = int(na * (1 - fraction))
                r = b - A @ x0
                share = (r[a:] @ r[a:]) / (r @ r)
                d, local = jacobi_cg(A[a:, a:], r[a:], np.zeros(na - a), tol)
                x1 = x0.copy()
                x1[a:] += d
                _, after = jacobi_cg(A, b, x1, tol)
                found.append((na, alone, local, after, share))
            return solve(h, rhs, guess)

        return measured

    multirate._Multirate.cg_solver = cg_solver
    gd.simulate(gd.rectangle(layers, rows, columns))
    na, alone, local, after, share = np.array(found).T
    base = ((1 + alone) * na).sum()
    both = ((1 + local) * na * fraction + (1 + after) * na).sum()
    print(
        f"newest {fraction:.0%} of the rows: {len(na)} solves; iterations from the guess "
        f"{alone.mean():.2f}, local {local.mean():.2f} then global {after.mean():.2f}; their "
        f"share of the initial residual {np.median(share):.3f} (median); row-products "
        f"{both / base:.3f} of the global solve's"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
