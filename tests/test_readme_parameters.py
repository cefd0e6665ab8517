"""The README's parameter table has one row per EMOSConfig field, with the field's default."""

import dataclasses
import json
from pathlib import Path

from emos_plugin.config import EMOSConfig

ROOT = Path(__file__).resolve().parents[1]


def _rows(text: str | None = None) -> dict[str, str]:
    text = text if text is not None else (ROOT / "README.md").read_text()
    start = text.index("### EMOS parameters and defaults")
    section = text[start:text.index("\n### ", start + 1)]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| `") and len(cells) == 5:
            rows[cells[0].strip("`")] = cells[1]
    return rows


def _written(value) -> str:
    return json.dumps(value) if isinstance(value, str) else repr(value)


def _mismatches(rows: dict[str, str]) -> dict:
    fields = {f.name: f.default for f in dataclasses.fields(EMOSConfig)}
    missing = sorted(set(fields) ^ set(rows))
    wrong = {name: (rows[name], _written(d)) for name, d in fields.items()
             if name in rows and rows[name].split(" (")[0] != _written(d)}
    return {"missing or extra": missing, "wrong default": wrong}


def test_every_field_has_one_row_with_its_default():
    assert _mismatches(_rows()) == {"missing or extra": [], "wrong default": {}}


def test_a_wrong_default_or_a_missing_row_is_caught():
    text = (ROOT / "README.md").read_text()
    wrong = text.replace("| `novelty_k` | 3 |", "| `novelty_k` | 5 |")
    assert _mismatches(_rows(wrong))["wrong default"] == {"novelty_k": ("5", "3")}
    dropped = "\n".join(line for line in text.splitlines() if not line.startswith("| `env_stack` |"))
    assert _mismatches(_rows(dropped))["missing or extra"] == ["env_stack"]
