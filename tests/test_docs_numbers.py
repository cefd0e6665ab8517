"""Every number in a table that quotes an experiment's report (README.md, BENCHMARKS.md, docs/*.md) is one that
report contains, written the same way (benchmarks/doccheck.py); the dated archive under docs/archive/ is exempt."""

from pathlib import Path

import pytest

from benchmarks import doccheck

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "BENCHMARKS.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_document_tables_quote_their_reports(path, capsys):
    assert doccheck.main([str(path)]) == 0, capsys.readouterr().out


def test_the_command_checks_the_same_documents():
    assert [ROOT / d for d in doccheck.default_docs()] == DOCS
    assert doccheck.main([]) == 0


def test_the_results_documents_quote_reports():
    # the check has something to check: the current-results tables sit under their report commands
    for doc, least in (("BENCHMARKS.md", 4), ("docs/ablation.md", 4)):
        quoted = {name for name, _, _ in doccheck.quoted_tables((ROOT / doc).read_text())}
        assert len(quoted) >= least, (doc, quoted)


def _doc(tmp_path: Path, cell: str) -> Path:
    doc = tmp_path / "doc.md"
    doc.write_text("# T\n\n## Ten minutes\n\n```bash\npython -m benchmarks report wallclock-10min\n```\n\n"
                   "| env | algorithm | HV, (b) every kept policy |\n|---|---|---|\n"
                   f"| mo-hopper-2d-v4 | EMOS | {cell} |\n")
    return doc


def test_a_wrong_number_in_a_document_fails(tmp_path, capsys):
    # the committed 10-minute report has EMOS's hopper hypervolume 110,329 ± 5,879 under rule (b)
    assert doccheck.main([str(_doc(tmp_path, "110,329 ± 5,879"))]) == 0
    assert doccheck.main([str(_doc(tmp_path, "110,330 ± 5,879"))]) == 1
    assert "110,330 is not in the report of wallclock-10min" in capsys.readouterr().out
    # a number rounded differently from the report (one decimal instead of the report's integer) fails too
    assert doccheck.main([str(_doc(tmp_path, "110,329.0 ± 5,879"))]) == 1


def test_a_table_under_an_unknown_experiment_fails(tmp_path, capsys):
    doc = tmp_path / "doc.md"
    doc.write_text("```bash\npython -m benchmarks report no-such-experiment\n```\n\n| HV |\n|---|\n| 1.25 |\n")
    assert doccheck.main([str(doc)]) == 1
    assert "1.25 is not in the report of no-such-experiment" in capsys.readouterr().out
