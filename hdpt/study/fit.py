"""Pure helpers of the schedule derivation: crossing speeds and the least-squares shift line."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def first_crossing(speed: np.ndarray, fuel_low: np.ndarray, fuel_high: np.ndarray) -> float | None:
    """The speed where the higher gear starts to burn less fuel than the lower one.

    Both curves are sampled on the same speed grid (NaN where a gear has no valid point). Returns
    the first speed, interpolated linearly, where ``fuel_high − fuel_low`` turns negative and stays
    negative for the rest of the common range, the start of the common range if the higher gear
    is cheaper everywhere, or None if it never becomes cheaper.
    """
    ok = np.isfinite(fuel_low) & np.isfinite(fuel_high)
    if ok.sum() < 2:
        return None
    v = speed[ok]
    d = fuel_high[ok] - fuel_low[ok]
    if d[-1] >= 0:
        return None
    # the last index where the higher gear was not cheaper; the crossing follows it
    not_cheaper = np.flatnonzero(d >= 0)
    if len(not_cheaper) == 0:
        return float(v[0])
    i = int(not_cheaper[-1])
    f = d[i] / (d[i] - d[i + 1])  # d[i] >= 0 > d[i+1]
    return float(v[i] + f * (v[i + 1] - v[i]))


def fit_line(pedal: ArrayLike, speed: ArrayLike) -> tuple[float, float]:
    """Least-squares line speed = intercept + slope · pedal; a single point (or one pedal) gives a flat line."""
    pedal = np.asarray(pedal, float)
    speed = np.asarray(speed, float)
    if len(speed) == 0:
        raise ValueError("no points to fit")
    if len(speed) == 1 or np.ptp(pedal) < 1e-9:
        return float(speed.mean()), 0.0
    slope, intercept = np.polyfit(pedal, speed, 1)
    return float(intercept), float(slope)


def bin_by_speed(speed: np.ndarray, value: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Mean of ``value`` in speed bins centred on ``grid`` (uniform); NaN where a bin is empty."""
    step = grid[1] - grid[0]
    idx = np.round((speed - grid[0]) / step).astype(int)
    keep = (idx >= 0) & (idx < len(grid))
    sums = np.bincount(idx[keep], weights=value[keep], minlength=len(grid))
    counts = np.bincount(idx[keep], minlength=len(grid))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
