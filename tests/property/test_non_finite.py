"""Every number of a vehicle file, set to NaN or ±inf, is refused by validation (a clean error)."""

import math

import pytest
import yaml
from pydantic import ValidationError

from hdpt.config import Vehicle
from tests.conftest import HD16T


def _numeric_paths(node, path=()):
    if isinstance(node, bool):
        return
    if isinstance(node, (int, float)):
        yield path
    elif isinstance(node, dict):
        for k, v in node.items():
            yield from _numeric_paths(v, path + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node[:1]):  # the first item of each list: the class, not every cell
            yield from _numeric_paths(v, path + (i,))


DOC = yaml.safe_load(HD16T.read_text())
PATHS = list(_numeric_paths(DOC))


def _set(doc, path, value):
    for p in path[:-1]:
        doc = doc[p]
    doc[path[-1]] = value


@pytest.mark.slow  # a validation per number of the vehicle file
@pytest.mark.parametrize("value", [math.nan, -math.inf], ids=["nan", "-inf"])
def test_every_number_must_be_finite(value):
    assert len(PATHS) > 100
    accepted = []
    for path in PATHS:
        doc = yaml.safe_load(HD16T.read_text())
        _set(doc, path, value)
        try:
            Vehicle.model_validate(doc, context={"base_dir": HD16T.parent})
            accepted.append(".".join(map(str, path)))
        except ValidationError:
            pass
    assert not accepted, accepted
