"""The paired table's side A (benchmarks/tables.py ``focus_algos``, the manifest's ``focus``): EMOS's labels by
default, and with ``focus = ["emos", "moppo-indep"]`` the controls paired with each other too, not again with EMOS's
labels; every pair of labels once."""

import json

import pytest

from benchmarks import experiments
from benchmarks.report import build_report
from benchmarks.store import ResultsStore

ENV = "mo-hopper-2d-v4"


def _record(label: str, algo: str, variant: str, seed: int, x: float) -> dict:
    """A finished 1,000-step run whose final front is the single point (x, 0): HV (x + 100) * 100."""
    from benchmarks.protocol import front_metrics

    pts = [[x, 0.0]]
    rid = f"{ENV}__{algo}@{variant}__steps1000__s{seed}"
    row = {"run_id": rid, "algo": algo, "variant": variant, "label": label, "env": ENV, "seed": seed,
           "budget": "steps1000", "protocol": "frozen-obs", "global_step": 1000, "train_steps": 1000,
           "eval_steps": 0, "train_seconds": 10.0, "final": True, "num_candidates": 1,
           **front_metrics(pts, [-100.0, -100.0], 10), "front": pts}
    return {"run_id": rid, "status": "finished", "evaluations": [row], "global_step": 1000, "train_steps": 1000,
            "eval_steps": 0, "steps_per_second": 1.0, "train_seconds": 10.0, "peak_rss_mb": 1.0,
            "load_1min_mean": 0.0, "code": {"commit": "abc1234def", "dirty": False, "tag": "abc1234def"},
            "versions": {"mujoco": "4.1.0", "numpy": "2.4.6"},
            "task": {"label": label, "seed": seed, "budget_tag": "steps1000",
                     "env": {"env_id": ENV, "ref_point": [-100.0, -100.0], "num_eum_weights": 10},
                     "algo": {"algo": algo, "variant": variant}}}


LABELS = {("emos", "a"): "EMOS[a]", ("emos", "b"): "EMOS[b]", ("moppo-indep", "a"): "MOPPO-indep[a]",
          ("moppo-indep", "b"): "MOPPO-indep[b]"}


def _store(tmp_path):
    """Seeds 0-2; the control of variant a at x = 0, 10, 20 (HV 10,000; 11,000; 12,000), variant b at x = 0 on
    each seed (10,000); both EMOS labels at x = 0."""
    store = ResultsStore(tmp_path / "res")
    for seed in range(3):
        for (algo, variant), label in LABELS.items():
            x = 10.0 * seed if (algo, variant) == ("moppo-indep", "a") else 0.0
            store.save(_record(label, algo, variant, seed, x))
    return tmp_path / "res"


def _pairs(md: str) -> list[tuple[str, str]]:
    """(A, B) of the paired table's hypervolume rows under its first archive rule."""
    table = md.split("paired comparisons (same env and seed)")[1].split("\n#")[0]
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in table.splitlines() if line.startswith(f"| {ENV}")]
    return [(r[3], r[4]) for r in rows if r[2] == "hypervolume" and r[1] == rows[0][1]]


def test_by_default_only_emos_labels_are_side_a(tmp_path):
    md = (build_report(_store(tmp_path), tmp_path / "rep", thesis_dir=tmp_path / "none") / "report.md").read_text()
    pairs = _pairs(md)
    assert {a for a, _ in pairs} == {"EMOS[a]", "EMOS[b]"}
    assert ("MOPPO-indep[a]", "MOPPO-indep[b]") not in pairs and len(pairs) == 5
    # EMOS's two labels are paired once, not both ways
    assert ("EMOS[a]", "EMOS[b]") in pairs and ("EMOS[b]", "EMOS[a]") not in pairs
    assert len({frozenset(p) for p in pairs}) == len(pairs)


def test_a_second_focus_algorithm_pairs_the_controls_with_each_other(tmp_path):
    out = build_report(_store(tmp_path), tmp_path / "rep", thesis_dir=tmp_path / "none",
                       focus=("emos", "moppo-indep"))
    md = (out / "report.md").read_text()
    pairs = _pairs(md)
    # EMOS's five pairs, then the controls' pair once: not again against EMOS's labels
    assert len(pairs) == 6 and pairs[-1] == ("MOPPO-indep[a]", "MOPPO-indep[b]")
    row = next(line for line in md.splitlines() if "| MOPPO-indep[a] | MOPPO-indep[b] |" in line and "| hypervolume |" in line)
    # HV means 11,000 / 10,000, the denominator without variance: ratio 1.10, Fieller interval (t_2 = 4.303,
    # standard error of the numerator's mean 1000 / sqrt(3)) 1.10 +- 4.303 * 577.35 / 10,000 = [0.85, 1.35]
    assert "| ratio 1.10 | [0.85, 1.35] | not established |" in row


def test_the_default_label_is_side_a_of_its_pairs_with_labels_of_its_own_algorithm(tmp_path):
    md = (build_report(_store(tmp_path), tmp_path / "rep", thesis_dir=tmp_path / "none", emos="EMOS[b]",
                       control="MOPPO-indep[b]", focus=("emos", "moppo-indep")) / "report.md").read_text()
    pairs = _pairs(md)
    assert pairs[0] == ("EMOS[b]", "EMOS[a]") and ("EMOS[b]", "MOPPO-indep[b]") in pairs
    assert ("EMOS[a]", "EMOS[b]") not in pairs and pairs[-1] == ("MOPPO-indep[b]", "MOPPO-indep[a]")


def _manifest(tmp_path, focus: str):
    path = tmp_path / "experiments.toml"
    path.write_text(f"[experiments.controls]\ndescription = \"x\"\nfolders = [\"{tmp_path / 'res'}\"]\n"
                    f"report = \"{tmp_path / 'rep'}\"\nfocus = {focus}\n")
    return path


@pytest.mark.parametrize("focus, says", [
    ('"emos"', "focus must be a non-empty list of algorithm names"),
    ("[]", "focus must be a non-empty list of algorithm names"),
    ('["emos", "moppo"]', "focus names unknown algorithm(s) ['moppo']"),
])
def test_a_bad_focus_is_refused_naming_the_field_and_the_allowed_names(tmp_path, focus, says):
    with pytest.raises(ValueError) as err:
        experiments.load_manifest(_manifest(tmp_path, focus))
    assert says in str(err.value) and "experiment controls" in str(err.value) and "moppo-indep" in str(err.value)


def test_the_report_command_reads_focus_from_the_manifest(tmp_path, monkeypatch):
    from benchmarks.cli import main

    _store(tmp_path)
    monkeypatch.setattr(experiments, "MANIFEST", _manifest(tmp_path, json.dumps(["emos", "moppo-indep"])))
    assert experiments.load_manifest()["controls"].focus == ("emos", "moppo-indep")
    assert main(["report", "controls", "--thesis-curves", str(tmp_path / "none")]) == 0
    assert ("MOPPO-indep[a]", "MOPPO-indep[b]") in _pairs((tmp_path / "rep" / "report.md").read_text())
