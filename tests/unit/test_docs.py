"""The manual in docs/ stays true: the parameter reference is generated, every citation of docs/model.md
points at a section, every test the manual names exists, and the links between the documents resolve."""

from __future__ import annotations

import re

import pytest

from hdpt.config.reference import parameter_reference
from tests.conftest import ROOT

DOCS = ROOT / "docs"


def test_the_parameter_reference_is_current():
    assert (DOCS / "parameters.md").read_text() == parameter_reference(), "regenerate: python -m hdpt.config.reference > docs/parameters.md"


def _sections() -> set[str]:
    return set(re.findall(r"^## (\d+)\. ", (DOCS / "model.md").read_text(), flags=re.M))


def test_every_citation_of_the_manual_names_one_of_its_sections():
    sections = _sections()
    assert sections == {str(n) for n in range(1, 15)}
    cited = {}
    for path in [*(ROOT / "hdpt").rglob("*.py"), *(ROOT / "tests").rglob("*.py"), ROOT / "README.md"]:
        for n in re.findall(r"docs/model\.md §(\d+)", path.read_text()):
            cited.setdefault(n, path)
    assert len(cited) >= 8
    missing = {n: str(p) for n, p in cited.items() if n not in sections}
    assert not missing, f"cited sections that docs/model.md does not have: {missing}"


def test_every_test_the_manual_names_exists():
    named = set(re.findall(r"tests/[a-z_/]+\.py", (DOCS / "model.md").read_text()))
    assert len(named) >= 8
    assert [n for n in sorted(named) if not (ROOT / n).is_file()] == []


@pytest.mark.parametrize("doc", ["README.md", "docs/model.md", "docs/tutorial.md", "docs/parameters.md"])
def test_links_between_the_documents_resolve(doc):
    path = ROOT / doc
    for target in re.findall(r"\]\(([^)#:]+\.md)(?:#[^)]*)?\)", path.read_text()):
        assert (path.parent / target).is_file(), f"{doc} links to {target}, which does not exist"
