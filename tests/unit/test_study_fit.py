"""Crossing-point finder, line fit and binning on synthetic curves with known answers."""

import re

import numpy as np
import pytest
from click.testing import CliRunner

from hdpt.cli import main
from hdpt.errors import UsageError
from hdpt.study.fit import bin_by_speed, first_crossing, fit_line
from hdpt.study.runner import parse_alphas
from tests.conftest import HD16T

V = np.linspace(0, 60, 121)


def test_crossing_of_two_lines():
    low = 2.0 + 0.5 * V  # lower gear: cheap at low speed, steep
    high = 8.0 + 0.3 * V  # higher gear: crosses where 2 + 0.5 v = 8 + 0.3 v -> v = 30
    assert first_crossing(V, low, high) == pytest.approx(30.0)


def test_crossing_between_grid_points_is_interpolated():
    low = 0.5 * V
    high = 0.3 * V + 6.1  # crossing at v = 30.5, a grid point
    high2 = 0.3 * V + 6.05  # crossing at v = 30.25, between grid points
    assert first_crossing(V, low, high) == pytest.approx(30.5)
    assert first_crossing(V, low, high2) == pytest.approx(30.25)


def test_no_crossing_and_always_cheaper():
    low = 1.0 + 0.1 * V
    assert first_crossing(V, low, low + 1.0) is None  # the higher gear is never cheaper
    assert first_crossing(V, low, low - 1.0) == pytest.approx(0.0)  # cheaper everywhere: from the start


def test_crossing_uses_only_the_common_range_and_the_last_sign_change():
    low = np.where(V <= 40, 2.0 + 0.5 * V, np.nan)  # lower gear ends at 40
    high = np.where(V >= 10, 8.0 + 0.3 * V, np.nan)  # higher gear starts at 10
    assert first_crossing(V, low, high) == pytest.approx(30.0)
    # a dip below and back above before the final crossing: the final crossing counts
    wiggle = 8.0 + 0.3 * V - np.where((V > 12) & (V < 14), 10.0, 0.0)
    assert first_crossing(V, 2.0 + 0.5 * V, wiggle) == pytest.approx(30.0)


def test_least_squares_line():
    pedal = np.array([10.0, 30.0, 50.0, 90.0])
    speed = 5.0 + 0.25 * pedal
    assert fit_line(pedal, speed) == pytest.approx((5.0, 0.25))
    noisy = speed + np.array([0.5, -0.5, -0.5, 0.5])
    b, a = np.polyfit(pedal, noisy, 1)
    assert fit_line(pedal, noisy) == pytest.approx((a, b))
    assert fit_line([40.0], [12.0]) == (12.0, 0.0)


def test_bin_by_speed():
    grid = np.array([1.0, 2.0, 3.0])
    v = np.array([0.9, 1.1, 2.2, 9.0])
    x = np.array([1.0, 3.0, 5.0, 100.0])
    out = bin_by_speed(v, x, grid)
    assert out[0] == 2.0 and out[1] == 5.0 and np.isnan(out[2])


@pytest.mark.parametrize("text, alphas", [("5:85:10", [5, 15, 25, 35, 45, 55, 65, 75, 85]), ("40,65", [40, 65]), ("65", [65])])
def test_parse_alphas(text, alphas):
    assert parse_alphas(text) == alphas


@pytest.mark.parametrize(
    "text, msg",
    [
        ("5:85:0", "step must be > 0"),
        ("0:90:10", "strictly between 0 and 90"),
        ("95", "strictly between"),
        ("a:b", "expected start:stop:step"),
        ("5:85:1e-8", "than the limit of 90"),
        ("-1e308:1e308:1e306", "than the limit of 90"),
        ("5:inf:10", "finite numbers"),
        ("40,40", "α 40 given more than once"),
        ("40,,50", "an empty entry"),
    ],
)
def test_bad_alpha_text_is_refused(tmp_path, text, msg):
    with pytest.raises(UsageError, match=re.escape(msg)):  # the parser ...
        parse_alphas(text)
    r = CliRunner().invoke(main, ["sweep-alpha", str(HD16T), "--alpha", text, "--out", str(tmp_path / "o")])  # ... and the command
    assert r.exit_code == 2, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert r.stderr.startswith("error: ") and msg in r.stderr and "Traceback" not in r.output
    assert not (tmp_path / "o").exists()
