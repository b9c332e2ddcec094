"""examples/floors.py runs (a smoke test: no timing assertion) on the benchmark's level shapes:
each task level lives in the null space of the ones above, 32 - 6 = 26 and 26 - 3 = 23 columns."""
import math

import pytest

from conftest import load_example

pytest.importorskip("placo")


def test_floors():
    result = load_example("floors").floors(repeats=3)
    assert result["shapes"] == [[6, 32], [3, 26], [3, 23]]
    for key in ("pinocchio", "lapack_cascade", "lapack_analytic", "placo"):
        assert math.isfinite(result[key]) and result[key] > 0
