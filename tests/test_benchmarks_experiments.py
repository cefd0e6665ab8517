"""The results store's manifest (experiments.toml), `report EXPERIMENT`, and the migration of older records."""

import json
import re
from pathlib import Path

import pytest

from benchmarks import experiments
from benchmarks.migrate import migrate_folder, migrate_record
from benchmarks.store import ResultsStore

ROOT = Path(__file__).resolve().parents[1]
ENV = "mo-hopper-2d-v4"


def _record(label="EMOS", algo="emos", seed=0, old=False):
    from benchmarks.protocol import front_metrics

    pts = [[10.0 * (seed + 1), 0.0]]
    rid = f"{ENV}__{algo}__steps1000__s{seed}"
    row = {"run_id": rid, "algo": algo, "variant": "", "label": label, "env": ENV, "seed": seed,
           "budget": "steps1000", "protocol": "frozen-obs", "global_step": 1000, "train_seconds": 10.0,
           "final": True, "num_candidates": 1, **front_metrics(pts, [-100.0, -100.0], 10), "front": pts}
    rec = {"run_id": rid, "status": "finished", "evaluations": [row], "global_step": 1002, "steps_per_second": 1.0,
           "train_seconds": 10.0, "peak_rss_mb": 1.0, "algo_summary": {"eval_steps": 77},
           "final": {"frozen-obs": {k: row[k] for k in ("hypervolume", "eum", "sparsity", "cardinality", "front")}},
           "task": {"label": label, "seed": seed, "budget_tag": "steps1000",
                    "env": {"env_id": ENV, "ref_point": [-100.0, -100.0], "num_eum_weights": 10},
                    "algo": {"algo": algo, "variant": ""}}}
    if not old:
        rec.update(train_steps=1000, eval_steps=50, code={"commit": "abc1234def", "dirty": False, "tag": "abc1234def"})
    return rec


def test_migration_marks_what_a_record_lacks_as_unknown_and_guesses_nothing(tmp_path):
    store = ResultsStore(tmp_path / "old")
    store.save(_record(old=True))
    store.save(_record(seed=1))
    assert migrate_folder(tmp_path / "old") == 2  # the new record lacks the final population only
    old = store.load(f"{ENV}__emos__steps1000__s0")
    assert old["train_steps"] is None and old["eval_steps"] is None  # not global_step's 1002, not the 77
    assert old["code"] == {"commit": None, "dirty": None, "tag": None}
    assert old["missing"] == ["code.commit", "code.dirty", "code.tag", "train_steps", "eval_steps",
                              "final_population"]
    assert old["evaluations"][0]["population"] is None
    new = store.load(f"{ENV}__emos__steps1000__s1")
    assert new["train_steps"] == 1000 and new["missing"] == ["final_population"]
    before = sorted(p.read_text() for p in store.runs_dir.glob("*.json"))
    assert migrate_folder(tmp_path / "old") == 0  # a second migration changes nothing
    assert sorted(p.read_text() for p in store.runs_dir.glob("*.json")) == before
    _, changed = migrate_record(old)
    assert not changed


def test_the_report_shows_unknown_as_such(tmp_path):
    from benchmarks.report import build_report

    store = ResultsStore(tmp_path / "old")
    store.save(_record(old=True))
    store.save(_record(seed=1))
    migrate_folder(tmp_path / "old")
    md = (build_report(tmp_path / "old", tmp_path / "rep", thesis_dir=tmp_path / "none") / "report.md").read_text()
    run0 = next(line for line in md.splitlines() if line.startswith(f"| {ENV} | EMOS | 0 |"))
    assert run0.split(" | ")[3:5] == ["unknown", "unknown"] and run0.endswith("| unknown |")  # steps, commit
    assert "1,002" not in run0
    summary = next(line for line in md.splitlines() if line.startswith(f"| {ENV} | EMOS | (b) every kept policy |"))
    assert "| 1,000 (1 of 2 known) |" in summary
    assert "`train_steps` in 1 of 2 records" in md and "`final_population` in 2 of 2 records" in md


def _manifest(tmp_path, folders):
    path = tmp_path / "experiments.toml"
    path.write_text("[experiments.tiny-grid]\ndescription = \"two seeds\"\n"
                    f"folders = {json.dumps([str(f) for f in folders])}\nreport = \"{tmp_path / 'rep'}\"\n"
                    "[experiments.not-run-yet]\ndescription = \"later\"\n"
                    f"folders = [\"{tmp_path / 'results-later'}\"]\n")
    return path


def test_report_and_ablation_of_an_experiment_by_name(tmp_path, monkeypatch):
    from benchmarks.cli import main

    for name, seed in (("a", 0), ("b", 1)):
        ResultsStore(tmp_path / name).save(_record(seed=seed))
    monkeypatch.setattr(experiments, "MANIFEST", _manifest(tmp_path, [tmp_path / "a", tmp_path / "b"]))
    assert main(["report", "tiny-grid", "--thesis-curves", str(tmp_path / "none")]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()  # the experiment's report folder
    assert "Experiment `tiny-grid`" in md and "2 finished runs" in md
    assert main(["ablation", "tiny-grid", "--out", str(tmp_path / "abl.md"),
                 "--thesis-curves", str(tmp_path / "none")]) == 0
    assert "EMOS" in (tmp_path / "abl.md").read_text()


def test_an_experiment_without_records_is_said_so(tmp_path, monkeypatch, capsys):
    from benchmarks.cli import main

    monkeypatch.setattr(experiments, "MANIFEST", _manifest(tmp_path, [tmp_path / "a"]))
    with pytest.raises(SystemExit) as stop:
        main(["report", "not-run-yet"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "experiment not-run-yet has no records in" in err and "results-later" in err
    assert not (tmp_path / "results-later").exists()  # nothing created
    with pytest.raises(SystemExit):
        main(["report", "no-such-thing"])
    err = capsys.readouterr().err
    assert "no-such-thing is not a results folder (no such folder) nor an experiment" in err and "tiny-grid" in err


def test_the_committed_manifest_names_every_record_folder_and_the_docs_commands_name_its_experiments():
    manifest = experiments.load_manifest()
    listed = {f for e in manifest.values() for f in e.folders}
    committed = {f"benchmarks/{p.name}" for p in (ROOT / "benchmarks").glob("results-*") if (p / "runs").is_dir()}
    assert committed <= listed  # every committed folder belongs to an experiment
    for exp in manifest.values():
        for folder in exp.folders:
            assert (ROOT / folder / "runs").is_dir(), folder
    for doc in ("BENCHMARKS.md", "docs/ablation.md", "docs/tuning.md"):
        for kind, name in re.findall(r"python -m benchmarks (report|ablation) ([a-z0-9-]+)", (ROOT / doc).read_text()):
            if name.startswith("results"):  # a folder argument (the quick start's, a grid's own --out)
                continue
            assert name in manifest, f"{doc}: {kind} {name}"
    # the folder names say the commit of their records (or that the records carry none)
    for folder in committed:
        commits = {(json.loads(p.read_text()).get("code") or {}).get("commit")
                   for p in (ROOT / folder / "runs").glob("*.json")}
        for c in commits:
            assert (c is None and folder.endswith("commit-unknown")) or (c and c[:7] in folder), (folder, c)
