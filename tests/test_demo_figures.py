"""The README's quickstart quotes the committed demo run: docs/demo-summary.json and docs/demo-front.csv."""

import json
import re
from pathlib import Path

import numpy as np
from morl_baselines.common.performance_indicators import cardinality, expected_utility, hypervolume, sparsity
from morl_baselines.common.weights import equally_spaced_weights

ROOT = Path(__file__).resolve().parents[1]


def _quoted() -> str:
    readme = (ROOT / "README.md").read_text()
    start = readme.index("Measured (`docs/demo-summary.json`")
    return " ".join(readme[start:readme.index("\n\n", start)].split())


def _number(pattern: str, text: str) -> float:
    found = re.search(pattern, text)
    assert found, f"the README's demo paragraph does not quote {pattern!r}"
    return float(found.group(1).replace(",", ""))


def test_committed_summary_matches_the_committed_front():
    summary = json.loads((ROOT / "docs/demo-summary.json").read_text())
    front = np.loadtxt(ROOT / "docs/demo-front.csv", delimiter=",", skiprows=1).reshape(-1, 2)
    ref = np.array(summary.get("ref_point", [-100.0, -100.0]))
    assert abs(summary["hypervolume"] - hypervolume(ref, list(front))) < 1e-6 * summary["hypervolume"]
    assert abs(summary["eum"] - expected_utility(list(front), equally_spaced_weights(2, 50))) < 1e-9
    assert abs(summary["sparsity"] - sparsity(list(front))) < 1e-9
    assert summary["cardinality"] == cardinality(list(front))


def test_readme_quotes_the_committed_summary():
    summary = json.loads((ROOT / "docs/demo-summary.json").read_text())
    text = _quoted()
    assert _number(r"([\d,]+) environment steps", text) == summary["global_step"]
    assert _number(r"(\d+) generations", text) == summary["generations"]
    assert round(_number(r"hypervolume ([\d,]+)", text)) == round(summary["hypervolume"])
    assert _number(r"EUM ([\d.]+)", text) == round(summary["eum"], 1)
    assert _number(r"sparsity ([\d.]+)", text) == round(summary["sparsity"], 1)
    assert _number(r"cardinality (\d+)", text) == summary["cardinality"]
    assert f"machine: {summary['machine']}" in text
    assert _number(r"MOPPO training ([\d.]+) s", text) == round(summary["seconds"]["train"])
    if summary.get("steps_per_second") is not None:
        assert round(_number(r"([\d,]+) training steps/s", text)) == round(summary["steps_per_second"])
    if summary.get("demo_wall_seconds") is not None:
        assert _number(r"whole command took ([\d,]+) s", text) == summary["demo_wall_seconds"]
    else:
        assert "wall time of the whole command not recorded" in text
