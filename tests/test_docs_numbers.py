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


def test_the_intervals_across_budgets_are_checked_against_their_report(tmp_path, capsys):
    # BENCHMARKS.md's 200k section quotes the report of cross-budget-200k-1m (its ratios across budgets)
    rows = [row for name, _, row in doccheck.quoted_tables((ROOT / "BENCHMARKS.md").read_text())
            if name == "cross-budget-200k-1m"]
    assert any("MORL/D / EMOS" in row for row in rows), rows
    # the committed report has MORL/D@200k / EMOS@1M on halfcheetah at 2.10 [1.71, 2.48]; a bound off by 0.01 fails
    doc = tmp_path / "doc.md"
    table = ("| env | A / B | HV ratio A/B | 95% interval |\n|---|---|---|---|\n"
             "| mo-halfcheetah-v4 | MORL/D / EMOS | 2.10 | {} |\n")
    command = "```bash\npython -m benchmarks report cross-budget-200k-1m\n```\n\n"
    doc.write_text(command + table.format("[1.71, 2.48]"))
    assert doccheck.main([str(doc)]) == 0, capsys.readouterr().out
    doc.write_text(command + table.format("[1.71, 2.47]"))
    assert doccheck.main([str(doc)]) == 1
    assert "2.47 is not in the report of cross-budget-200k-1m" in capsys.readouterr().out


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
