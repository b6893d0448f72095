"""Results are the pinned ones (tests/pinned.py), for every stepping method and path: a change
of the numbers is a deliberate one. To 1e-12 K at every frame (and the element and contact
records to 1e-12 s) where the steps are explicit to the end; to 1e-7 K (and s) where an
implicit solve's rounding goes with the machine's BLAS kernels: the code of f0f6650 on an AMD
EPYC without AVX-512 was up to 4.7e-9 K off the pins taken on the earlier sessions'
machine (a solve's tolerance is 1e-10 of ~500 K; one iteration more or less moves its
result by up to that)."""

from __future__ import annotations

import numpy as np
import pytest
from pinned import CASES, EXPLICIT, PINNED, reduce

TOLERANCE, SOLVED_TOLERANCE = 1e-12, 1e-7


@pytest.fixture(scope="module")
def pinned():
    with np.load(PINNED) as data:
        return {key: data[key] for key in data.files}


@pytest.mark.parametrize("case", sorted(CASES))
def test_result_is_the_pinned_one(case, pinned):
    got = reduce(CASES[case]())
    for key, value in got.items():
        want = pinned[f"{case}/{key}"]
        assert value.shape == want.shape, key
        scale = value.shape[-1] if key == "sum" else 1.0  # a sum of n temperatures
        tolerance = (TOLERANCE if case in EXPLICIT else SOLVED_TOLERANCE) * scale
        tolerance *= abs(want).max(initial=1.0) if key == "energy" else 1.0
        np.testing.assert_allclose(value, want, rtol=0, atol=tolerance, err_msg=f"{case}: {key}")
