"""Every algorithm runs through the benchmark runner on a tiny budget and is evaluated by the protocol."""

import dataclasses

import numpy as np
import pytest

from benchmarks.config import resolve_algo, resolve_env
from benchmarks.runner import RunTask, run_one

ENV = "mo-hopper-2d-v4"


def tiny_env(env_id: str = ENV):
    """The env's protocol with fewer episodes and weights, so a test evaluates in seconds."""
    return dataclasses.replace(resolve_env(env_id), num_episodes=2, num_conditioned_weights=6, num_eum_weights=10)


def task(algo: str, steps: int = 600, **kw) -> RunTask:
    return RunTask(algo=resolve_algo(algo, "tiny", kw.pop("overrides", None)), env=kw.pop("env", tiny_env()),
                   seed=kw.pop("seed", 0), steps=steps, eval_every_steps=kw.pop("every", 300), wandb_mode="disabled",
                   **kw)


@pytest.mark.parametrize("algo, protocols", [("emos", {"frozen-obs"}), ("pgmorl", {"frozen-obs", "raw-obs"}),
                                             ("pgmorl-frozen", {"frozen-obs"}), ("capql", {"conditioned"}),
                                             ("gpi-ls", {"conditioned"}), ("morld", {"policies"})])
@pytest.mark.slow
def test_every_algorithm_on_a_tiny_step_budget(algo, protocols):
    rec = run_one(task(algo))
    assert rec["status"] == "finished", rec.get("traceback")
    assert 0 < rec["global_step"] <= 600 + 512  # population methods stop at their next iteration boundary
    assert rec["steps_per_second"] > 0 and rec["peak_rss_mb"] > 0
    assert set(rec["final"]) == protocols
    assert rec["versions"]["morl-baselines"].startswith("1.3")
    assert rec["code"]["commit"] and isinstance(rec["code"]["dirty"], bool) and rec["code"]["tag"] in rec["run_id"]
    evals = rec["evaluations"]
    assert {e["protocol"] for e in evals} == protocols
    assert sum(e["final"] for e in evals) == len(protocols)  # exactly one final point per protocol
    # every protocol evaluated by the rollout records its truncation error (PGMORL's raw-obs points are its own)
    assert set(rec["truncation"]["protocols"]) == protocols - {"raw-obs"}
    steps = sorted({e["global_step"] for e in evals})
    assert steps[-1] == rec["global_step"]
    for e in evals:
        front = np.asarray(e["front"])
        assert e["cardinality"] == len(front) >= 1 and e["hypervolume"] > 0
        assert e["train_seconds"] <= rec["train_seconds"] + 1e-3
        if e["protocol"] == "conditioned":
            assert e["num_candidates"] == 6  # the conditioned policy at num_conditioned_weights weights


def test_wall_clock_budget_stops_training():
    # 12 s: longer than CAPQL's first step in a fresh process (torch and MuJoCo warm-up, up to ~9 s here),
    # which the clock counts
    rec = run_one(dataclasses.replace(task("capql"), steps=None, minutes=0.2, eval_every_steps=None,
                                      eval_every_seconds=2.0))
    assert rec["status"] == "finished", rec.get("traceback")
    assert 12.0 <= rec["train_seconds"] < 15.0  # checked every env step
    assert len({e["global_step"] for e in rec["evaluations"]}) >= 2  # 2 s evaluation points + the final one
    assert rec["ended_before_budget"] is False


def test_a_wall_clock_run_that_reaches_its_step_estimate_first_is_flagged(tmp_path, caplog):
    # 1 step/s of nominal speed: EMOS gets its warm-up (512 steps) as step total and ends long before 30 s
    slow = {"emos": {"bench": {"nominal_steps_per_second": 1}}}
    rec = run_one(dataclasses.replace(task("emos", overrides=slow), steps=None, minutes=0.5, eval_every_steps=None,
                                      eval_every_seconds=60.0))
    assert rec["status"] == "finished", rec.get("traceback")
    assert rec["global_step"] <= 512 and rec["train_seconds"] < 0.95 * 30  # real steps: autoresets not counted
    assert rec["ended_before_budget"] is True
    assert any("raise its nominal_steps_per_second" in m for m in caplog.messages)
    from benchmarks.report import _load
    from benchmarks.store import ResultsStore
    from benchmarks.tables import runs_table

    ResultsStore(tmp_path).save(rec)
    _, ev, runs = _load(tmp_path)
    row = next(line for line in runs_table(ev, runs, "min0.5").splitlines() if line.startswith(f"| {ENV} | EMOS"))
    assert " (step total) |" in row


def test_pgmorl_raw_protocol_is_pgmorls_own_archive():
    rec = run_one(task("pgmorl"))
    raw = [e for e in rec["evaluations"] if e["protocol"] == "raw-obs"]
    frozen = [e for e in rec["evaluations"] if e["protocol"] == "frozen-obs"]
    assert len(raw) == len(frozen) and [e["global_step"] for e in raw] == [e["global_step"] for e in frozen]
    assert all(e["num_candidates"] >= 1 for e in raw)
    # the frozen protocol evaluates the archive plus the 4 current agents
    assert all(f["num_candidates"] >= r["num_candidates"] + 4 for f, r in zip(frozen, raw))


def test_emos_variant_and_failure_is_recorded():
    rec = run_one(task("emos@intermediate"))
    assert rec["status"] == "finished" and rec["task"]["label"] == "EMOS[intermediate]"
    assert rec["task"]["algo"]["params"]["adaptive_mutation"] is False
    # the record carries the resolved configuration (what the report compares under one label)
    from emos_plugin.config import EMOSConfig

    config = dict(rec["algo_summary"]["config"])
    learner, schedule = config.pop("learner"), config.pop("schedule")
    assert config == EMOSConfig(adaptive_mutation=False, adaptive_novelty=False).to_dict()
    from benchmarks.config import resolved_config, resolve_algo

    spec = resolve_algo("emos@intermediate", "tiny")
    resolved = resolved_config(spec, rec["task"]["env"]["env_id"])
    assert schedule == resolved["schedule"]  # what it trained on
    assert learner == resolved["learner"]  # the env's learner (its LEARNER_PRESETS entry) with the preset's sizes
    assert learner["num_envs"] == rec["task"]["algo"]["params"]["num_envs"]
    bad = run_one(task("emos", overrides={"emos": {"num_parents": 1}}))
    assert bad["status"] == "failed" and "num_parents" in bad["error"] and "Traceback" in bad["traceback"]
    small = run_one(task("emos", steps=100))
    assert small["status"] == "failed" and "below EMOS's warm-up of 512 steps" in small["error"]


def test_run_id_changes_with_settings_and_code_not_with_wandb():
    a, b = task("capql"), task("capql", overrides={"capql": {"batch_size": 32}})
    assert a.run_id != b.run_id and a.run_id.startswith(f"{ENV}__capql__steps600__s0__")
    assert dataclasses.replace(a, wandb_mode="offline", command="x", timeout_minutes=3).run_id == a.run_id
    other_commit = dict(a.code, commit="0" * 40, tag="000000000000")
    dirty = dict(a.code, dirty=True, tag=a.code["tag"].split("-")[0] + "-dirty-12345678")
    ids = {a.run_id, dataclasses.replace(a, code=other_commit).run_id, dataclasses.replace(a, code=dirty).run_id}
    assert len(ids) == 3  # another commit, or uncommitted changes, never reuse a result


def test_code_version_tracks_uncommitted_changes(tmp_path, monkeypatch):
    import subprocess

    from benchmarks import provenance

    repo = tmp_path / "repo"
    repo.mkdir()
    git = ["git", "-C", str(repo), "-c", "user.email=t@t", "-c", "user.name=t"]
    subprocess.run(git + ["init", "-q"], check=True)
    (repo / "a.py").write_text("x = 1\n")
    subprocess.run(git + ["add", "a.py"], check=True)
    subprocess.run(git + ["commit", "-qm", "a"], check=True)
    monkeypatch.setattr(provenance, "PROJECT_ROOT", repo)
    versions = []
    for text in (None, "x = 2\n", "x = 3\n"):
        if text is not None:
            (repo / "a.py").write_text(text)
        (repo / "results.json").write_text("{}")  # untracked output files do not make the tree dirty
        provenance.code_version.cache_clear()
        versions.append(provenance.code_version())
    provenance.code_version.cache_clear()
    clean, dirty2, dirty3 = versions
    assert clean["dirty"] is False and clean["tag"] == clean["commit"][:12]
    assert dirty2["dirty"] and dirty3["dirty"] and dirty2["tag"] != dirty3["tag"] != clean["tag"]


@pytest.mark.slow
def test_three_objective_env():
    rec = run_one(task("capql", env=tiny_env("mo-hopper-v4")))
    assert rec["status"] == "finished", rec.get("traceback")
    assert tuple(rec["task"]["env"]["ref_point"]) == (-100.0, -100.0, -100.0)
    assert all(len(p) == 3 for e in rec["evaluations"] for p in e["front"])
    assert rec["final"]["conditioned"]["hypervolume"] > 0


@pytest.mark.slow
def test_the_final_evaluation_records_the_final_populations_front():
    """Archive rule (a) of an archive algorithm: the front of its current policies among the evaluated candidates."""
    from benchmarks.archive import rule_entries
    from benchmarks.protocol import front_metrics

    rec = run_one(task("emos"))
    assert rec["status"] == "finished", rec.get("traceback")
    final = [e for e in rec["evaluations"] if e["final"]][-1]
    pop = final["population"]
    size = len(rec["algo_summary"]["population"])  # the members EMOS evaluated last
    assert pop["num_policies"] == size and final["num_candidates"] >= size
    env = rec["task"]["env"]
    assert pop["hypervolume"] == pytest.approx(front_metrics(pop["front"], env["ref_point"],
                                                             env["num_eum_weights"])["hypervolume"])
    assert pop["hypervolume"] <= final["hypervolume"] + 1e-9  # a subset of the candidates
    by_rule = {e["rule"]: e for e in rule_entries(rec)}
    assert by_rule["final"]["hypervolume"] == pop["hypervolume"] and by_rule["kept"]["hypervolume"] == final["hypervolume"]
    capql = run_one(task("capql"))
    assert all("population" not in e for e in capql["evaluations"])  # its final policy is the whole final row


def test_the_record_logs_every_generations_selection():
    """The record's generation log: one row per generation, each selecting the lowest score it logs (Algorithm 2),
    and a kept child per generation (the default accepts every child)."""
    rec = run_one(task("emos", steps=1400))
    assert rec["status"] == "finished", rec.get("traceback")
    summary = rec["algo_summary"]
    log = summary["generation_log"]
    assert len(log) == summary["generations"] == summary["children"] >= 2
    assert all(g["selected"] == [int(np.argmin(g["scores"]))] and len(g["replaced"]) == 1 for g in log)
    assert [g["generation"] for g in log] == list(range(1, len(log) + 1))
    assert log[-1]["global_step"] <= rec["train_steps"]
