"""Results are the pinned ones (tests/pinned.py), to 1e-12 K at every frame (and the element
and contact records to 1e-12 s), for every stepping method and path: a change of the numbers
is a deliberate one."""

from __future__ import annotations

import numpy as np
import pytest
from pinned import CASES, PINNED, reduce

TOLERANCE = 1e-12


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
        tolerance = TOLERANCE * scale * (abs(want).max(initial=1.0) if key == "energy" else 1)
        np.testing.assert_allclose(value, want, rtol=0, atol=tolerance, err_msg=f"{case}: {key}")
