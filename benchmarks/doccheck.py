"""Numbers in a document's tables that the report of their experiment does not contain.

A markdown table that follows ``python -m benchmarks report EXPERIMENT`` (or ``ablation EXPERIMENT``) in a
document, up to the next ``##`` heading or the next such command, quotes that experiment's report (its
``report`` folder's ``report.md``, or its ``ablation`` file, in ``benchmarks/experiments.toml``). Every number
of such a table must appear, written the same way (digits, separators and rounding), somewhere in that
report; :func:`unproduced` lists those that do not. ``python -m benchmarks.doccheck [DOC ...]`` prints them
(default: README.md, BENCHMARKS.md and docs/*.md, the documents ``tests/test_docs_numbers.py`` checks; the dated
archive under docs/archive/ is left as it was written).
"""

from __future__ import annotations

import re
import sys

NUMBER = re.compile(r"(?<![\w.])\d(?:[\d,]*\d)?(?:\.\d+)?(?![\w.]*\w)")
COMMAND = re.compile(r"python -m benchmarks (?:report|ablation) ([A-Za-z0-9][\w-]*)")


def numbers(text: str) -> set[str]:
    """Every number written in ``text`` (e.g. ``99,023``, ``1.37``, ``0.80``), as written."""
    return set(NUMBER.findall(text))


def quoted_tables(doc: str) -> list[tuple[str, int, str]]:
    """(experiment, line number, table row) of every table row that follows a report command."""
    out, current = [], None
    for i, line in enumerate(doc.splitlines(), 1):
        m = COMMAND.search(line)
        if m:
            current = m.group(1)
            continue
        if line.startswith("## ") or line.startswith("# "):
            current = None
        if current and line.startswith("|") and not re.fullmatch(r"[|\-: ]+", line):
            out.append((current, i, line))
    return out


def unproduced(doc: str, reports: dict[str, str]) -> list[tuple[int, str, str]]:
    """(line number, number, experiment) of every number in a quoted table that its experiment's report text
    (``reports[experiment]``) does not contain; header rows are checked too (they rarely hold numbers)."""
    known = {name: numbers(text) for name, text in reports.items()}
    missing = []
    for name, lineno, row in quoted_tables(doc):
        have = known.get(name, set())
        missing += [(lineno, n, name) for n in sorted(numbers(row)) if n not in have]
    return missing


def default_docs() -> list[str]:
    """README.md, BENCHMARKS.md and docs/*.md, relative to the repository root."""
    from benchmarks.experiments import ROOT

    return ["README.md", "BENCHMARKS.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))]


def main(argv: list[str] | None = None) -> int:
    """Print the unproduced numbers of the documents given (default :func:`default_docs`); exit 1 when any."""
    from benchmarks.experiments import ROOT, load_manifest

    manifest = load_manifest()
    reports = {}
    for name, exp in manifest.items():
        paths = [ROOT / exp.report / "report.md"] if exp.report else []
        paths += [ROOT / exp.ablation] if exp.ablation else []
        if any(p.exists() for p in paths):
            reports[name] = "\n".join(p.read_text() for p in paths if p.exists())
    bad = 0
    for doc in argv or default_docs():
        for lineno, number, name in unproduced((ROOT / doc).read_text(), reports):
            print(f"{doc}:{lineno}: {number} is not in the report of {name}")
            bad += 1
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
