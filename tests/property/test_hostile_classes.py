"""Hypothesis over the classes of hostile input: any value, name or alias structure gives a result
or a clean ConfigError / UsageError, never another exception, and never in more than seconds."""

import math
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hdpt.config import load_cycle
from hdpt.errors import ConfigError, UsageError
from hdpt.study.runner import parse_alphas, parse_config
from tests.conftest import HD16T, make_vehicle

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture], derandomize=True)
NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**30), 10**30))


@SETTINGS
@given(st.lists(NUMBERS, min_size=2, max_size=6), st.lists(NUMBERS, min_size=2, max_size=6))
def test_any_cycle_numbers_load_or_fail_cleanly(tmp_path_factory, times, speeds):
    p = tmp_path_factory.mktemp("c") / "c.yaml"
    p.write_text(
        f"schema_version: 1\nname: c\ntime_s: {[repr(float(t)) for t in times]}\nspeed_mps: {[repr(float(v)) for v in speeds]}\n".replace("'nan'", ".nan")
        .replace("'inf'", ".inf")
        .replace("'-inf'", "-.inf")
        .replace("'", "")
    )
    try:
        c = load_cycle(p)
    except ConfigError:
        return
    assert all(math.isfinite(x) for x in c.time_s + c.speed_si())


@SETTINGS
@given(st.text(max_size=80))
def test_any_configuration_name_is_a_safe_file_name_or_refused(name):
    vehicle = make_vehicle()
    try:
        cfg = parse_config(f"alpha=40,schedule=derived,name={name}", vehicle, HD16T)
    except UsageError:
        return
    assert cfg.name and "/" not in cfg.name and cfg.name not in (".", "..") and len(cfg.name) <= 64


@SETTINGS
@given(st.text(alphabet="0123456789.:,-einfa", max_size=30))
def test_any_alpha_text_parses_or_is_refused(text):
    try:
        alphas = parse_alphas(text)
    except UsageError:
        return
    assert 0 < len(alphas) <= 90 and all(0 < a < 90 for a in alphas)


@pytest.mark.slow
@SETTINGS
@given(st.integers(1, 12), st.integers(1, 12))
def test_alias_structures_are_expanded_or_refused_quickly(tmp_path_factory, depth, breadth):
    lines = ["a0: &a0 [1, 2]"] + [f"a{k}: &a{k} [" + ", ".join([f"*a{k - 1}"] * breadth) + "]" for k in range(1, depth)]
    p = tmp_path_factory.mktemp("b") / "c.yaml"
    p.write_text("schema_version: 1\nname: c\ntime_s: [0, 10]\nspeed_mps: [0, 0]\nx:\n" + "\n".join("  " + ln for ln in lines) + "\n")
    t0 = time.monotonic()
    try:
        load_cycle(p)
    except ConfigError:
        pass
    assert time.monotonic() - t0 < 10
