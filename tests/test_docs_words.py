"""The user-facing documents speak of the project only: no words about how it was made."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "BENCHMARKS.md", *sorted((ROOT / "docs").rglob("*.md"))]  # the archive too
# Words that describe the making of the project, not the project (case-insensitive regular expressions).
PROCESS_WORDS = [
    r"\bsessions?\b", r"\bissue \d+", r"\bissue's\b", r"\bthe brief\b", r"\bbrief's\b", r"lead-measured",
    r"freeing the cores", r"reference fact", r"\.\./shared", r"other engineers", r"\bhelpers?\b",
]


def process_words(text: str) -> list[str]:
    """Every match of a process word in ``text``, as 'line N: match'."""
    hits = []
    for n, line in enumerate(text.splitlines(), 1):
        for pattern in PROCESS_WORDS:
            for m in re.finditer(pattern, line, flags=re.IGNORECASE):
                hits.append(f"line {n}: {m.group(0)!r}")
    return hits


def test_the_word_list_catches_process_words():
    text = "Run in session 8.\nAs the brief says, for issue 8.\nSee ../shared/reference.\nThe fact holds."
    assert process_words(text) == ["line 1: 'session'", "line 2: 'issue 8'", "line 2: 'the brief'",
                                   "line 3: '../shared'"]


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_documents_have_no_process_words(path):
    assert process_words(path.read_text()) == []


SOURCES = sorted(p for pattern in ("emos_plugin/*.py", "benchmarks/*.py", "benchmarks/adapters/*.py", "scripts/*",
                                   "benchmarks/configs/*.toml", "tests/*.py")
                 for p in ROOT.glob(pattern) if p.name != "test_docs_words.py" and p.is_file())
CODE_WORDS = [r"\bsessions?\b", r"\bissue \d+", r"\bissue's\b", r"\bthe brief\b", r"\.\./shared"]


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_code_and_configs_have_no_process_words(path):
    hits = [f"line {n}: {m.group(0)!r}" for n, line in enumerate(path.read_text().splitlines(), 1)
            for pattern in CODE_WORDS for m in re.finditer(pattern, line, flags=re.IGNORECASE)]
    assert hits == []
