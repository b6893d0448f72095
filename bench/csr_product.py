"""The slow solves' CSR product: scipy's kernel against the compiled one.

``python bench/csr_product.py 6x30x40 20x35x35 50x50x50 100x100x100`` builds each
``gd.rectangle(LAYERS, ROWS, COLUMNS)``, takes ``-K/2`` of its conductance matrix, and prints
the median time of a product by scipy's ``csr_matvec`` and by ``compiled.csr_matvec`` over 15
rounds run alternately, and whether the two agree to the bit. docs/performance.md has the
figures.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from scipy.sparse._sparsetools import csr_matvec

import gcode_dem as gd
from gcode_dem.stepping import compiled


def main(sizes: list[str]) -> None:
    for size in sizes:
        model = gd.build_model(gd.rectangle(*map(int, size.split("x"))))
        A = (-0.5 * model.network.conductance_matrix()).tocsr()
        n = A.shape[0]
        indptr, indices = A.indptr.astype(np.int32), A.indices.astype(np.int32)
        x = 300.0 + 200.0 * np.random.default_rng(0).random(n)
        kernels = {"scipy": csr_matvec, "compiled": compiled.csr_matvec}
        outs = {name: np.zeros(n) for name in kernels}
        for name, kernel in kernels.items():
            kernel(n, n, indptr, indices, A.data, x, outs[name])
        same = np.array_equal(outs["scipy"], outs["compiled"])
        reps = max(5, int(2e7 // A.nnz))
        times: dict[str, list[float]] = {name: [] for name in kernels}
        for _ in range(15):
            for name, kernel in kernels.items():
                y = outs[name]
                start = time.perf_counter()
                for _ in range(reps):
                    kernel(n, n, indptr, indices, A.data, x, y)
                times[name].append((time.perf_counter() - start) / reps * 1e3)
        medians = ", ".join(f"{name} {np.median(t):.4f} ms" for name, t in times.items())
        print(f"{size} ({n:,} rows): {medians}; the same to the bit: {same}")


if __name__ == "__main__":
    main(sys.argv[1:] or ["20x35x35", "50x50x50"])
