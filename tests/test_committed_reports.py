"""The committed reports the documents quote are what their commands write from the committed records today, so a
document number that doccheck finds in a report (tests/test_docs_numbers.py) is one the results store produces."""

import re
from pathlib import Path

import pytest

from benchmarks import doccheck
from benchmarks.ablation import build_ablation
from benchmarks.experiments import ROOT, load_manifest
from benchmarks.report import build_report

MANIFEST = load_manifest()
QUOTED = sorted({name for doc in doccheck.default_docs()
                 for name, _, _ in doccheck.quoted_tables((ROOT / doc).read_text())})
FIGURE = re.compile(r"^!\[[^\]]*\]\([^)]*\)$", re.MULTILINE)


def _without_figure_links(text: str) -> str:
    return FIGURE.sub("![figure]", text)


def test_the_documents_quote_experiments_of_the_manifest():
    assert QUOTED and set(QUOTED) <= set(MANIFEST)


@pytest.mark.slow
@pytest.mark.parametrize("name", QUOTED)
def test_a_quoted_report_is_what_its_command_writes_now(name, tmp_path):
    exp = MANIFEST[name]
    if exp.report:
        out = build_report(exp.paths(), tmp_path / "report", None, None, exp.headline, exp.name, exp.emos,
                           exp.control, exp.cross_budget, exp.focus)
        assert (out / "report.md").read_text() == (ROOT / exp.report / "report.md").read_text()
    if exp.ablation:
        page = tmp_path / "ablation.md"
        build_ablation(exp.paths(), page, tmp_path / "figures", emos=exp.emos, control=exp.control)
        assert _without_figure_links(page.read_text()) == _without_figure_links((ROOT / exp.ablation).read_text())
