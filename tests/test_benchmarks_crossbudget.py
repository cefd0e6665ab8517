"""Paired comparisons across budgets (benchmarks/crossbudget.py): the manifest's cross_budget field, the report's
section "Paired across budgets", and the rule that pairs only runs on the same library versions."""

import json

import pytest

from benchmarks import experiments
from benchmarks.report import build_report
from benchmarks.store import ResultsStore

ENV = "mo-hopper-2d-v4"
PAIR = ("MORL/D", "steps200", "EMOS", "steps1000")


def _record(label: str, algo: str, seed: int, budget: str, x: float, mujoco: str = "4.1.0") -> dict:
    """A finished run whose final front is the single point (x, 0): HV (x + 100) * 100 from (-100, -100)."""
    from benchmarks.protocol import front_metrics

    pts = [[x, 0.0]]
    rid = f"{ENV}__{algo}__{budget}__s{seed}"
    steps = int(budget.removeprefix("steps"))
    row = {"run_id": rid, "algo": algo, "variant": "", "label": label, "env": ENV, "seed": seed, "budget": budget,
           "protocol": "frozen-obs", "global_step": steps, "train_steps": steps, "eval_steps": 0,
           "train_seconds": 10.0, "final": True, "num_candidates": 1, **front_metrics(pts, [-100.0, -100.0], 10),
           "front": pts}
    return {"run_id": rid, "status": "finished", "evaluations": [row], "global_step": steps, "train_steps": steps,
            "eval_steps": 0, "steps_per_second": 1.0, "train_seconds": 10.0, "peak_rss_mb": 1.0,
            "load_1min_mean": 0.0, "code": {"commit": "abc1234def", "dirty": False, "tag": "abc1234def"},
            "versions": {"mujoco": mujoco, "numpy": "2.4.6"},
            "task": {"label": label, "seed": seed, "budget_tag": budget,
                     "env": {"env_id": ENV, "ref_point": [-100.0, -100.0], "num_eum_weights": 10},
                     "algo": {"algo": algo, "variant": ""}}}


def _store(tmp_path):
    """MORL/D at 200 steps: HV 20,000; 22,000; 24,000 (seeds 0-2); EMOS at 1,000 steps: 10,000 on each seed.
    Seed 3: both ran, on different MuJoCo releases. Seed 4: EMOS only."""
    store = ResultsStore(tmp_path / "res")
    for seed, x in ((0, 100.0), (1, 120.0), (2, 140.0)):
        store.save(_record("MORL/D", "morld", seed, "steps200", x))
        store.save(_record("EMOS", "emos", seed, "steps1000", 0.0))
    store.save(_record("MORL/D", "morld", 3, "steps200", 500.0, mujoco="4.1.0"))
    store.save(_record("EMOS", "emos", 3, "steps1000", 0.0, mujoco="4.0.1"))
    store.save(_record("EMOS", "emos", 4, "steps1000", 0.0))
    return tmp_path / "res"


def _section(md: str) -> str:
    return md.split("## Paired across budgets")[1].split("\n### ")[0]


def test_the_ratio_across_budgets_is_fiellers_on_the_seeds_of_one_library_release(tmp_path):
    out = build_report(_store(tmp_path), tmp_path / "rep", thesis_dir=tmp_path / "none", cross_budget=[PAIR])
    section = _section((out / "report.md").read_text())
    row = next(line for line in section.splitlines() if line.startswith(f"| {ENV} | (b) every kept policy |"))
    # B has no spread, so Fieller's interval is A's t interval over B's mean: mean(A) = 22,000, sd 2,000, n = 3,
    # t(0.975, 2) = 4.3027: 22,000 -+ 4.3027 * 2,000 / sqrt(3) = 22,000 -+ 4,968 -> [1.70, 2.70] of 10,000.
    # p: the differences 10,000, 12,000, 14,000 have t = 12,000 / (2,000 / sqrt(3)) = 10.39 on 2 df: 0.0091
    assert ("| MORL/D@steps200 | EMOS@steps1000 | 0,1,2 | 20,000; 22,000; 24,000 | 10,000; 10,000; 10,000 | "
            "ratio 2.20 | [1.70, 2.70] | MORL/D@steps200 higher | 0.0091 | exploratory |") in row
    # seed 3 (HV 60,000 against 10,000) would move the ratio: it is left out and named with its reason, as is seed 4
    assert "seed 3 (library versions differ: mujoco 4.1.0 / 4.0.1)" in section
    assert "seed 4 (no run of MORL/D@steps200 with this rule's front)" in section
    # rule (a): no final population in these records, so no comparison, and it says why
    final = next(line for line in section.splitlines() if line.startswith(f"| {ENV} | (a) final policies |"))
    assert "not tested (this rule's front not recorded for MORL/D@steps200 and EMOS@steps1000)" in final
    assert "not in the Holm-corrected family" in section


def test_the_comparisons_across_budgets_stay_out_of_the_family(tmp_path):
    out = build_report(_store(tmp_path), tmp_path / "rep", thesis_dir=tmp_path / "none", cross_budget=[PAIR])
    md = (out / "report.md").read_text()
    family = md.split("## Primary comparisons")[1].split("## Paired across budgets")[0]
    assert "MORL/D" not in family and "0 of its 0 comparisons" in family
    # without cross_budget the report has no such section
    plain = build_report(_store(tmp_path), tmp_path / "plain", thesis_dir=tmp_path / "none")
    assert "Paired across budgets" not in (plain / "report.md").read_text()


def test_a_pair_without_runs_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match=r"cross_budget pair .*no runs of MORL/D at budget steps1000 .*"
                                         r"MORL/D@steps200"):
        build_report(_store(tmp_path), tmp_path / "rep", cross_budget=[("MORL/D", "steps1000", "EMOS", "steps200")])
    assert not (tmp_path / "rep").exists()


def _manifest(tmp_path, cross: str):
    path = tmp_path / "experiments.toml"
    path.write_text(f"[experiments.two-budgets]\ndescription = \"x\"\nfolders = [\"{tmp_path / 'res'}\"]\n"
                    f"report = \"{tmp_path / 'rep'}\"\ncross_budget = {cross}\n")
    return path


@pytest.mark.parametrize("cross, says", [
    ('"MORL/D steps200 EMOS steps1000"', "cross_budget must be a list of pairs"),
    ('["MORL/D", "steps200", "EMOS", "steps1000"]', "cross_budget entry 0 'MORL/D' is not a list of 4 non-empty"),
    ('[["MORL/D", "steps200", "EMOS"]]', "entry 0 ['MORL/D', 'steps200', 'EMOS'] is not a list of 4 non-empty"),
    ('[["MORL/D", "200k", "EMOS", "steps1000"]]', "has budget '200k'"),
    ('[["MORL/D", "steps200", "EMOS", "steps200"]]', "pairs one budget (steps200)"),
])
def test_a_bad_cross_budget_entry_is_refused_naming_the_field(tmp_path, cross, says):
    with pytest.raises(ValueError) as err:
        experiments.load_manifest(_manifest(tmp_path, cross))
    text = str(err.value)
    assert says in text and "experiment two-budgets" in text and "steps<N> or min<N>" in text


def test_the_report_command_reads_the_pairs_from_the_manifest(tmp_path, monkeypatch):
    from benchmarks.cli import main

    _store(tmp_path)
    monkeypatch.setattr(experiments, "MANIFEST", _manifest(tmp_path, json.dumps([list(PAIR)])))
    assert experiments.load_manifest()["two-budgets"].cross_budget == (PAIR,)
    assert main(["report", "two-budgets", "--thesis-curves", str(tmp_path / "none")]) == 0
    assert "ratio 2.20 | [1.70, 2.70]" in _section((tmp_path / "rep" / "report.md").read_text())
