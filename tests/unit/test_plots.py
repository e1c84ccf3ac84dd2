"""The plot helpers: the speed unit follows the cycle file, and decimation keeps every extreme."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from hdpt.io.plots import _envelope, speed_unit_of


def test_the_speed_unit_is_the_cycle_files():
    assert speed_unit_of({"speed_mph": [0.0, 1.0], "speed_mps": [0.0, 0.447]}) == "mph"
    assert speed_unit_of({"speed_kmh": [0.0, 1.0]}) == "kmh"
    assert speed_unit_of({"speed_mps": [0.0, 1.0]}) == "kmh"  # m/s is shown in km/h
    assert speed_unit_of(None) == "kmh"


@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=9000), st.integers(1, 500))
def test_the_envelope_keeps_min_max_and_order(values, bins):
    y = np.array(values)
    t = np.arange(len(y), dtype=float)
    te, ye = _envelope(t, y, bins)
    assert len(te) <= max(len(t), 2 * bins)
    assert ye.min() == y.min() and ye.max() == y.max()
    assert np.all(np.diff(te) >= 0)
