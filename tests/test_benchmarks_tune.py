"""`python -m benchmarks tune`: search-space checks, the objective's wiring to run_one, resume, variant, bad input.

Every test but the last runs no env training: trials run the real ``run_one`` with a fake adapter.
"""

from __future__ import annotations

import json
import logging
import shutil
import time

import numpy as np
import optuna
import pytest

from benchmarks import tune, tune_report
from benchmarks.cli import main
from benchmarks.config import CONFIG_DIR, resolve_algo
from benchmarks.runner import run_one
from benchmarks.space import DEFAULT_SPACE, grid_space, load_space
from tests.benchmark_helpers import tiny_env

optuna.logging.set_verbosity(optuna.logging.WARNING)
ENV = "mo-hopper-2d-v4"


def _space_file(tmp_path, body: str):
    path = tmp_path / "space.toml"
    path.write_text(body)
    return path


@pytest.mark.parametrize("body, needle", [
    ('[params.no_such_knob]\ntype = "float"\nlow = 0.0\nhigh = 1.0\n', "'no_such_knob' is not an EMOS parameter"),
    ('[params.recombination_rate]\ntype = "float"\nlow = 0.9\nhigh = 0.1\n', "'recombination_rate': low must be < high"),
    ('[params.recombination_rate]\ntype = "real"\nlow = 0.0\nhigh = 1.0\n', "'recombination_rate': type must be one of"),
    ('[params.update_strategy]\ntype = "categorical"\nchoices = []\n', "'update_strategy': choices must be a non-empty"),
    ('[params.novelty_k]\ntype = "int"\nlow = 1.5\nhigh = 5\n', "'novelty_k': low must be an integer"),
    ('[params.novelty_k]\ntype = "int"\nlow = 1\n', "'novelty_k': int needs high"),
    ('[params.base_mutation_rate]\ntype = "float"\nlow = 0.0\nhigh = 1.0\nlog = true\n', "'base_mutation_rate': log scale needs low > 0"),
    ('[params.novelty_scale]\ntype = "float"\nlow = 0.0\nhigh = 1.0\ngrid = [0.5, 2.0]\n', "'novelty_scale': grid value 2.0 lies outside"),
    ('[params.novelty_scale]\ntype = "float"\nlow = 0.0\nhigh = 1.0\nchoices = [1]\n', "'novelty_scale': unknown key(s) ['choices']"),
    ('[params]\nnovelty_scale = 0.5\n', "'novelty_scale' must be a table"),
    ('[param.novelty_scale]\ntype = "float"\n', "unknown top-level key(s) ['param']"),
    ('[params]\n', "no parameters"),
    ('[params.novelty_scale\n', "not a readable TOML file"),
])
def test_bad_space_file_names_the_parameter_and_the_problem(tmp_path, body, needle):
    with pytest.raises(ValueError) as err:
        load_space(_space_file(tmp_path, body))
    assert needle in str(err.value) and str(tmp_path) in str(err.value)


def test_default_spaces_are_valid_and_gridable(tmp_path):
    for path in (DEFAULT_SPACE, CONFIG_DIR / "tune_space_laptop.toml"):
        space = load_space(path)
        grid = grid_space(space)
        assert {p.name for p in space} == set(grid) and all(grid.values())
    no_grid = _space_file(tmp_path, '[params.novelty_k]\ntype = "int"\nlow = 1\nhigh = 5\n')
    with pytest.raises(ValueError, match=r"needs grid .*'novelty_k'"):
        grid_space(load_space(no_grid))


# --------------------------------------------------------------------------- objective with a fake adapter
class FakeAdapter:
    """Trains nothing: its front at step s is one point whose hypervolume grows with s and recombination_rate."""

    protocols = ("frozen-obs",)
    trained = []  # last step reached by every run (class-level, read by the tests)

    def __init__(self, spec, env, seed):
        self.spec, self.step = spec, 0
        self.rate = float(spec.params.get("recombination_rate", 0.5))

    def total_steps(self, steps, minutes):
        return steps

    def train(self, total, hook):
        try:
            for self.step in range(100, total + 1, 100):
                if hook(self.step):
                    break
        finally:
            FakeAdapter.trained.append(self.step)

    def global_step(self):
        return self.step

    train_steps = global_step

    def eval_steps(self):
        return 0

    def candidates(self, final=True):
        ref = -100.0
        return {"frozen-obs": np.array([[ref + 1 + self.step * self.rate / 100, ref + 2.0]])}

    def final_candidates_differ(self):
        return False

    def current_policies(self, protocol):
        return None

    def summary(self):
        return {}


@pytest.fixture
def fake_adapter(monkeypatch):
    import benchmarks.adapters

    FakeAdapter.trained = []
    monkeypatch.setattr(benchmarks.adapters, "make_adapter", lambda spec, env, seed: FakeAdapter(spec, env, seed))
    return FakeAdapter


def _space(tmp_path):
    return load_space(_space_file(tmp_path, '[params.recombination_rate]\ntype = "float"\nlow = 0.1\nhigh = 1.0\n'
                                            'grid = [0.2, 0.6, 1.0]\n'))


def _objective(tmp_path, run_fn=run_one, steps=1000):
    env = tiny_env(ENV)
    return tune.Objective(base=resolve_algo("emos", "tiny"), env=env, space=tuple(_space(tmp_path)), steps=steps,
                          eval_every_steps=steps // 5, run_fn=run_fn, code={"tag": "test"})


def _settings(tmp_path, **kw):
    return tune.study_settings("emos", ENV, "steps1000", "tiny", 0, _space(tmp_path), kw.get("sampler", "tpe"))


def test_objective_value_is_the_final_hypervolume_of_the_record(tmp_path, fake_adapter):
    records = []

    def run(task, on_eval):
        records.append(run_one(task, on_eval))
        return records[-1]
    study = optuna.create_study(direction="maximize")
    study.optimize(_objective(tmp_path, run), n_trials=3)
    assert len(records) == 3
    for trial, rec in zip(study.trials, records):
        assert rec["status"] == "finished"
        assert trial.value == rec["final"]["frozen-obs"]["hypervolume"]
        assert trial.params["recombination_rate"] == rec["task"]["algo"]["params"]["recombination_rate"]
        intermediate = {r["global_step"]: r["hypervolume"] for r in rec["evaluations"] if not r["final"]}
        assert intermediate and trial.intermediate_values == intermediate


class AlwaysPrune(optuna.pruners.BasePruner):
    def prune(self, study, trial):
        return True


def test_a_pruned_trial_stops_its_run_at_the_first_evaluation(tmp_path, fake_adapter):
    study = optuna.create_study(direction="maximize", pruner=AlwaysPrune())
    study.optimize(_objective(tmp_path), n_trials=2)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.PRUNED] * 2
    assert fake_adapter.trained == [200, 200]  # the first evaluation point of 1000 steps / 5
    assert all(len(t.intermediate_values) == 1 and t.user_attrs["status"] == "stopped" for t in study.trials)


def test_a_failed_run_fails_only_its_trial(tmp_path, fake_adapter):
    calls = []

    def run(task, on_eval):
        calls.append(1)
        if len(calls) == 1:
            return {"status": "failed", "error": "RuntimeError: boom"}
        return run_one(task, on_eval)
    url = f"sqlite:///{tmp_path / 's.db'}"
    study = tune.run_study(url, "s", _objective(tmp_path, run), _settings(tmp_path), trials=3)
    assert [t.state.name for t in study.trials] == ["FAIL", "COMPLETE", "COMPLETE"]
    assert "boom" in study.trials[0].user_attrs["error"]


def test_resume_retries_the_trial_a_killed_run_left_running(tmp_path, fake_adapter):
    url = f"sqlite:///{tmp_path / 's.db'}"
    settings = _settings(tmp_path)
    tune.run_study(url, "s", _objective(tmp_path), settings, trials=2, heartbeat_s=1, grace_s=1)
    storage = tune.open_storage(url, heartbeat_s=1, grace_s=1)
    study = optuna.load_study(study_name="s", storage=storage)
    stuck = study.ask({"recombination_rate": optuna.distributions.FloatDistribution(0.1, 1.0)})
    storage.record_heartbeat(stuck._trial_id)  # a worker that died mid-trial: RUNNING, heartbeat going stale
    time.sleep(2.5)
    study = tune.run_study(url, "s", _objective(tmp_path), settings, trials=4, heartbeat_s=1, grace_s=1)
    states = [t.state.name for t in study.trials]
    assert sum(s in ("COMPLETE", "PRUNED") for s in states) == 4  # the fake's low rates may be pruned
    assert states[stuck.number] == "FAIL" and "RUNNING" not in states
    retry = [t for t in study.trials if t.system_attrs.get("failed_trial") == stuck.number]
    assert len(retry) == 1 and retry[0].params == study.trials[stuck.number].params
    assert tune.done_trials(study) == 4
    again = tune.run_study(url, "s", _objective(tmp_path), settings, trials=4)  # nothing left to do
    assert len(again.trials) == len(study.trials)


def test_variant_of_the_best_trial_resolves_as_a_runner_variant(tmp_path, fake_adapter):
    url = f"sqlite:///{tmp_path / 's.db'}"
    study = tune.run_study(url, "s", _objective(tmp_path), _settings(tmp_path), trials=3)
    shutil.copy(CONFIG_DIR / "algorithms.toml", tmp_path / "algorithms.toml")
    tune_report.write_variant(study, "tuned-x", url, "python -m benchmarks tune ...", tmp_path / "tuned.toml")
    tune_report.write_variant(study, f"tuned-{ENV}", url, "cmd", tmp_path / "tuned.toml")  # a second block, first kept
    for name in ("tuned-x", f"tuned-{ENV}"):
        spec = resolve_algo(f"emos@{name}", "tiny", config_dir=tmp_path)
        assert spec.variant == name
        assert spec.params["recombination_rate"] == pytest.approx(study.best_params["recombination_rate"], abs=1e-6)
    text = (tmp_path / "tuned.toml").read_text()
    assert f"trial {study.best_trial.number}" in text and url in text
    out = tune_report.write_report(study, tmp_path / "report")
    assert f"| {study.best_trial.number} | COMPLETE |" in out.read_text()
    assert (tmp_path / "report" / "optimization_history.png").stat().st_size > 0


def test_variant_pins_the_learner_the_study_trained_with(tmp_path, fake_adapter, monkeypatch):
    # the study recorded its resolved learner (hopper's entry at the time); the env's entry changes afterwards:
    # the written variant still trains the recorded learner, the trial's values over it
    from benchmarks.config import emos_configs
    from emos_plugin import learner as L

    url = f"sqlite:///{tmp_path / 's.db'}"
    study = tune.run_study(url, "s", _objective(tmp_path), _settings(tmp_path), trials=2)
    # the study's learner under the tiny preset (its flat sizes and epochs), with values a later entry changes
    then = L.learner_for(ENV, None).replace(num_envs=2, steps_per_iteration=64, num_minibatches=4, update_epochs=1,
                                            learning_rate=1.234567e-4, gae_lambda=0.9123)
    study.set_user_attr("tune", {**study.user_attrs["tune"],
                                 tune.RESOLVED: {"learner": json.loads(json.dumps(then.to_dict()))}})
    shutil.copy(CONFIG_DIR / "algorithms.toml", tmp_path / "algorithms.toml")
    tune_report.write_variant(study, "tuned-x", url, "cmd", tmp_path / "tuned.toml")
    monkeypatch.setitem(L.LEARNER_PRESETS, ENV, {"learning_rate": 1e-3, "gamma": 0.9, "activation": "tanh"})
    spec = resolve_algo("emos@tuned-x", "tiny", config_dir=tmp_path)
    learner = emos_configs(spec, ENV)[1]
    assert learner.learning_rate == 1.234567e-4 and learner.gamma == then.gamma and learner.activation == then.activation
    assert learner.to_dict() == then.to_dict()  # the study's learner, field for field
    assert "# learner: the one the study's trials trained with" in (tmp_path / "tuned.toml").read_text()
    with pytest.raises(ValueError, match=r"cannot write the learner's obs_clip = None as TOML"):
        tune_report.pinned_learner({**then.to_dict(), "obs_clip": None})


# ------------------------------------------------------------------------------------------- bad input
def _tune_args(tmp_path, url, *extra):
    return ["tune", "--env", ENV, "--trials", "2", "--steps", "1000", "--preset", "tiny", "--storage", url,
            "--variant-file", str(tmp_path / "tuned.toml"), *extra]


@pytest.mark.parametrize("make_url, needle", [
    (lambda p: f"sqlite:///{p / 'missing' / 's.db'}", "does not exist"),
    (lambda p: f"sqlite:///{p / 'notadb.db'}", "is not an sqlite database"),
    (lambda p: f"sqlite:///{p / 'other.db'}", "database of another program"),
    (lambda p: "sqlite:///:memory:", "in-memory database"),
    (lambda p: str(p / "s.db"), "not a database URL"),
])
def test_bad_storage_is_refused_before_any_trial(tmp_path, capsys, make_url, needle):
    import sqlite3

    (tmp_path / "notadb.db").write_text("not a database " * 100)
    con = sqlite3.connect(tmp_path / "other.db")
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    with pytest.raises(SystemExit) as exc:
        main(_tune_args(tmp_path, make_url(tmp_path)))
    assert exc.value.code == 2 and needle in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before


@pytest.mark.parametrize("extra, needle", [
    (["--workers", "0"], "--workers: must be > 0"),
    (["--trials", "0"], "--trials: must be > 0"),
    (["--space", "nope.toml"], "no such file"),
    (["--sampler", "grid", "--space", "INT_SPACE"], "--sampler grid needs grid"),
    (["--env", "mo-no-such-env-v0"], "mo-no-such-env-v0"),
])
def test_bad_arguments_leave_an_existing_study_unchanged(tmp_path, capsys, fake_adapter, extra, needle):
    url = f"sqlite:///{tmp_path / 's.db'}"
    name = "emos-mo-hopper-2d-v4-steps1000-tiny"
    settings = tune.study_settings("emos", ENV, "steps1000", "tiny", 0, load_space(None), "tpe")
    tune.run_study(url, name, _objective(tmp_path), settings, trials=2)
    before = (tmp_path / "s.db").read_bytes()
    int_space = _space_file(tmp_path, '[params.novelty_k]\ntype = "int"\nlow = 1\nhigh = 5\n')
    extra = [str(int_space) if e == "INT_SPACE" else e for e in extra]
    with pytest.raises(SystemExit) as exc:
        main(_tune_args(tmp_path, url, *extra))
    assert exc.value.code == 2 and needle in capsys.readouterr().err
    assert (tmp_path / "s.db").read_bytes() == before


def test_an_existing_study_with_another_space_is_refused_unchanged(tmp_path, capsys, fake_adapter):
    url = f"sqlite:///{tmp_path / 's.db'}"
    name = "emos-mo-hopper-2d-v4-steps1000-tiny"
    tune.run_study(url, name, _objective(tmp_path), _settings(tmp_path), trials=2)  # its own small space
    before = [(t.number, t.state, t.value, t.params) for t in optuna.load_study(study_name=name, storage=url).trials]
    with pytest.raises(SystemExit) as exc:
        main(_tune_args(tmp_path, url))  # the default space
    assert exc.value.code == 2 and "another search space" in capsys.readouterr().err
    after = [(t.number, t.state, t.value, t.params) for t in optuna.load_study(study_name=name, storage=url).trials]
    assert after == before
    with pytest.raises(ValueError, match="direction"):
        optuna.create_study(storage=url, study_name="min", direction="minimize")
        tune.run_study(url, "min", _objective(tmp_path), _settings(tmp_path), trials=1)


# ---------------------------------------------------------------------- the base's resolved configuration
def _resume_args(tmp_path, url, trials):
    space = _space_file(tmp_path, '[params.recombination_rate]\ntype = "float"\nlow = 0.1\nhigh = 1.0\n')
    return [*_tune_args(tmp_path, url, "--space", str(space)), "--trials", str(trials)]


_STUDY = f"emos-{ENV}-steps1000-tiny"


def _change_env_stack_default(monkeypatch):
    from dataclasses import fields

    from emos_plugin.config import EMOSConfig

    names = [f.name for f in fields(EMOSConfig)]
    defaults = list(EMOSConfig.__init__.__defaults__)
    defaults[names.index("env_stack") - (len(names) - len(defaults))] = "per-env"
    monkeypatch.setattr(EMOSConfig.__init__, "__defaults__", tuple(defaults))
    assert EMOSConfig().env_stack == "per-env"


def _change_learner_preset(monkeypatch):
    from emos_plugin import learner

    monkeypatch.setitem(learner.LEARNER_PRESETS, ENV, {"ent_coef": 0.01})


@pytest.mark.parametrize("change, needle", [
    (_change_env_stack_default, "emos.env_stack 'vector' -> 'per-env'"),
    (_change_learner_preset, "learner.ent_coef 0.0 -> 0.01"),
])
def test_a_study_resumed_after_a_code_default_changed_is_refused_unchanged(tmp_path, capsys, monkeypatch,
                                                                           fake_adapter, change, needle):
    from emos_plugin import learner

    # the study starts on morl-baselines' values (the needle's ent_coef 0.0), whatever the env's entry holds
    monkeypatch.setitem(learner.LEARNER_PRESETS, ENV, {})
    url = f"sqlite:///{tmp_path / 's.db'}"
    assert main(_resume_args(tmp_path, url, 2)) == 0
    before = (tmp_path / "s.db").read_bytes()
    capsys.readouterr()
    change(monkeypatch)
    with pytest.raises(SystemExit) as exc:
        main(_resume_args(tmp_path, url, 3))
    err = capsys.readouterr().err
    assert exc.value.code == 2 and needle in err and "(stored -> now)" in err and "another --study-name" in err
    assert len(err.strip().splitlines()) == 1
    assert (tmp_path / "s.db").read_bytes() == before


def test_a_study_stored_without_its_resolved_configuration_resumes_and_records_it(tmp_path, caplog,
                                                                                 fake_adapter):
    from benchmarks.config import resolved_config

    url = f"sqlite:///{tmp_path / 's.db'}"
    assert main(_resume_args(tmp_path, url, 2)) == 0
    study = optuna.load_study(study_name=_STUDY, storage=url)
    old = {k: v for k, v in study.user_attrs["tune"].items() if k != "resolved"}  # as stored before the key existed
    study.set_user_attr("tune", old)
    caplog.set_level(logging.WARNING, logger="benchmarks")
    assert main(_resume_args(tmp_path, url, 3)) == 0
    assert f"study {_STUDY!r}: its settings had no resolved base configuration" in caplog.text
    assert "its 2 earlier trials ran before it was recorded" in caplog.text
    study = optuna.load_study(study_name=_STUDY, storage=url)
    assert len(study.trials) == 3
    resolved = study.user_attrs["tune"]["resolved"]
    assert {k: v for k, v in resolved.items() if k != "protocol"} == resolved_config(resolve_algo("emos", "tiny"), ENV)
    assert study.user_attrs["tune"] == {**old, "resolved": resolved}


def test_a_study_resumed_with_another_reference_point_is_refused_naming_it(tmp_path, capsys, fake_adapter):
    url = f"sqlite:///{tmp_path / 's.db'}"
    assert main(_resume_args(tmp_path, url, 2)) == 0
    stored = optuna.load_study(study_name=_STUDY, storage=url).user_attrs["tune"]["resolved"]["protocol"]
    assert stored["env_id"] == ENV and stored["num_episodes"] >= 1 and "thesis_curves" not in stored
    before = (tmp_path / "s.db").read_bytes()
    capsys.readouterr()
    point = [str(v - 7) for v in stored["ref_point"]]
    with pytest.raises(SystemExit) as exc:
        main([*_resume_args(tmp_path, url, 3), "--ref-point", *point])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "protocol.ref_point" in err and "(stored -> now)" in err
    assert (tmp_path / "s.db").read_bytes() == before


def _study_without(tmp_path, url, section: str):
    """A 2-trial study whose stored resolved configuration lacks ``section`` (as stored before it was recorded);
    returns the removed value."""
    assert main(_resume_args(tmp_path, url, 2)) == 0
    study = optuna.load_study(study_name=_STUDY, storage=url)
    settings = study.user_attrs["tune"]
    value = settings["resolved"].pop(section)
    study.set_user_attr("tune", settings)
    return value


def test_a_study_stored_without_its_protocol_resumes_and_records_it(tmp_path, caplog, fake_adapter):
    url = f"sqlite:///{tmp_path / 's.db'}"
    protocol = _study_without(tmp_path, url, "protocol")
    caplog.set_level(logging.WARNING, logger="benchmarks")
    assert main(_resume_args(tmp_path, url, 3)) == 0
    assert f"study {_STUDY!r}: its settings had no evaluation protocol" in caplog.text
    study = optuna.load_study(study_name=_STUDY, storage=url)
    assert len(study.trials) == 3 and study.user_attrs["tune"]["resolved"]["protocol"] == protocol


def test_a_study_stored_without_its_schedule_resumes_and_records_it(tmp_path, caplog, fake_adapter):
    url = f"sqlite:///{tmp_path / 's.db'}"
    schedule = _study_without(tmp_path, url, "schedule")
    assert schedule == {"warmup_iterations": 1, "evolutionary_iterations": 1}  # preset tiny
    caplog.set_level(logging.WARNING, logger="benchmarks")
    assert main(_resume_args(tmp_path, url, 3)) == 0
    assert f"study {_STUDY!r}: its settings had no iteration schedule" in caplog.text
    assert "evaluation protocol" not in caplog.text
    study = optuna.load_study(study_name=_STUDY, storage=url)
    assert len(study.trials) == 3 and study.user_attrs["tune"]["resolved"]["schedule"] == schedule


def test_a_study_resumed_with_unchanged_code_keeps_its_resolved_configuration(tmp_path, caplog, fake_adapter):
    url = f"sqlite:///{tmp_path / 's.db'}"
    assert main(_resume_args(tmp_path, url, 2)) == 0
    stored = optuna.load_study(study_name=_STUDY, storage=url).user_attrs["tune"]["resolved"]
    assert stored["emos"]["env_stack"] == "vector" and stored["emos"]["eval_horizon"] == 700
    assert (stored["learner"]["num_envs"], stored["learner"]["steps_per_iteration"]) == (2, 64)  # preset tiny
    from emos_plugin.learner import learner_for

    assert stored["learner"]["actor_hidden"] == list(learner_for(ENV).actor_hidden)  # JSON values: the env's widths
    caplog.set_level(logging.WARNING, logger="benchmarks")
    assert main(_resume_args(tmp_path, url, 3)) == 0
    assert "resolved base configuration" not in caplog.text
    study = optuna.load_study(study_name=_STUDY, storage=url)
    assert len(study.trials) == 3 and study.user_attrs["tune"]["resolved"] == stored


@pytest.mark.parametrize("algo", ["emos", "moppo-indep"])
def test_the_resolved_configuration_is_what_the_adapter_builds(monkeypatch, algo):
    from benchmarks.adapters.emos import EMOSAdapter, IndependentMOPPOAdapter
    from benchmarks.config import resolved_config
    from emos_plugin import learner

    monkeypatch.setitem(learner.LEARNER_PRESETS, ENV, {"ent_coef": 0.01})  # the env's learner preset applies
    spec = resolve_algo(algo, "tiny")
    adapter = object.__new__(IndependentMOPPOAdapter if algo == "moppo-indep" else EMOSAdapter)
    adapter.spec, adapter.env, adapter.seed = spec, tiny_env(ENV), 0
    agent = adapter.make_agent()
    resolved = resolved_config(spec, ENV)
    schedule = {"warmup_iterations": agent.warmup_iterations, "evolutionary_iterations": agent.evolutionary_iterations}
    assert resolved == json.loads(json.dumps({"emos": agent.config.to_dict(), "learner": agent.learner.to_dict(),
                                              "schedule": schedule}))
    assert resolved["learner"]["ent_coef"] == 0.01 and resolved["emos"]["evolution"] == (algo == "emos")


def test_resolved_changes_name_each_field_and_read_unrecorded_emos_fields_as_their_old_values():
    from benchmarks.config import resolved_changes

    emos = {"env_stack": "vector", "eval_horizon": None, "finetune_updates_statistics": True, "novelty_k": 3}
    now = {"emos": emos, "learner": {"num_envs": 4, "gamma": None}}
    assert resolved_changes(now, now) == []
    older = {"emos": {"eval_horizon": None, "finetune_updates_statistics": True, "novelty_k": 3},  # env_stack
             "learner": {"num_envs": 8}}  # unrecorded: the per-env stack ran
    assert resolved_changes(older, now) == ["emos.env_stack 'per-env' -> 'vector'", "learner.gamma (absent) -> None",
                                            "learner.num_envs 8 -> 4"]
    assert resolved_changes(older, {**now, "emos": {**emos, "env_stack": "per-env"}}) == \
        ["learner.gamma (absent) -> None", "learner.num_envs 8 -> 4"]


def test_report_of_a_missing_study_names_the_known_ones(tmp_path, capsys, fake_adapter):
    url = f"sqlite:///{tmp_path / 's.db'}"
    tune.run_study(url, "mine", _objective(tmp_path), _settings(tmp_path), trials=1)
    with pytest.raises(SystemExit) as exc:
        main(_tune_args(tmp_path, url, "--report"))
    assert exc.value.code == 2 and "['mine']" in capsys.readouterr().err


# ------------------------------------------------------------------------------------- one real study
@pytest.mark.slow
def test_a_tiny_real_study_runs_in_two_workers_and_resumes(tmp_path, capsys):
    """Real EMOS (preset tiny, 1,500 steps): two spawned workers on one sqlite study, then a re-run that
    continues it to exactly --trials done trials."""
    space = _space_file(tmp_path, '[params.recombination_rate]\ntype = "float"\nlow = 0.1\nhigh = 1.0\n')
    url = f"sqlite:///{tmp_path / 's.db'}"
    args = ["tune", "--env", ENV, "--steps", "1500", "--preset", "tiny", "--storage", url, "--space", str(space),
            "--variant-file", str(tmp_path / "tuned.toml"), "--protocol", "num_episodes=1",
            "--protocol", "num_eum_weights=10"]
    assert main(args + ["--trials", "2", "--workers", "2"]) == 0
    name = "emos-mo-hopper-2d-v4-steps1500-tiny"
    first = optuna.load_study(study_name=name, storage=url).trials
    assert 2 <= len(first) <= 3  # a worker may start one more before the other's trial ends
    assert main(args + ["--trials", "4"]) == 0
    study = optuna.load_study(study_name=name, storage=url)
    states = [t.state.name for t in study.trials]
    assert len(states) == max(4, len(first)) and set(states) <= {"COMPLETE", "PRUNED"}
    assert len({t.params["recombination_rate"] for t in study.trials}) == len(study.trials)  # workers' seeds differ
    assert all(t.intermediate_values for t in study.trials)
    assert all(t.value > 0 for t in study.trials if t.state.name == "COMPLETE")
    assert f"best: trial {study.best_trial.number}" in capsys.readouterr().out
    assert "[variants.tuned-mo-hopper-2d-v4]" in (tmp_path / "tuned.toml").read_text()


# ------------------------------------------------------------------------------------------- start points
def test_committed_start_points_are_points_of_the_learner_space():
    from benchmarks.space import LEARNER_SPACE, load_start_points

    space = load_space(LEARNER_SPACE, "moppo-indep")
    for name in ("halfcheetah", "hopper"):
        points = load_start_points(CONFIG_DIR / f"tune_start_{name}.toml", space)
        assert points and all(set(p) == {q.name for q in space} for p in points)
    zoo = load_start_points(CONFIG_DIR / "tune_start_halfcheetah.toml", space)[0]
    assert zoo["learning_rate"] == 2.0633e-5 and zoo["update_epochs"] == 20 and zoo["learner.gamma"] == 0.98


_POINT = ('[[trial]]\nrecombination_rate = 0.6\n', '[[trial]]\nrecombination_rate = 0.05\n',
          '[[trial]]\nrecombination_rate = 0.6\nnovelty_k = 3\n', '[[trial]]\n', 'recombination_rate = 0.6\n')


@pytest.mark.parametrize("body, needle", [
    (_POINT[1], "trial 1: recombination_rate = 0.05 lies outside [low, high] = [0.1, 1.0]"),
    (_POINT[0] + _POINT[2], "trial 2: not a point of the search space (unknown ['novelty_k'])"),
    (_POINT[3], "trial 1: not a point of the search space (missing ['recombination_rate'])"),
    (_POINT[4], "expected [[trial]] tables only"),
    ('[[trial]]\nrecombination_rate = "0.6"\n', "recombination_rate must be a number"),
])
def test_bad_start_points_name_the_point_and_the_parameter(tmp_path, body, needle):
    from benchmarks.space import load_start_points

    path = tmp_path / "start.toml"
    path.write_text(body)
    with pytest.raises(ValueError) as err:
        load_start_points(path, _space(tmp_path))
    assert needle in str(err.value) and str(path) in str(err.value)


def test_a_categorical_start_point_must_be_one_of_the_choices(tmp_path):
    from benchmarks.space import load_start_points

    space = load_space(_space_file(tmp_path, '[params.protect_updated]\ntype = "categorical"\nchoices = [true, false]\n'))
    path = tmp_path / "start.toml"
    path.write_text('[[trial]]\nprotect_updated = 1\n')  # 1 == True in Python, not a choice here
    with pytest.raises(ValueError, match=r"protect_updated = 1 is not one of its choices \[True, False\]"):
        load_start_points(path, space)
    path.write_text('[[trial]]\nprotect_updated = false\n')
    assert load_start_points(path, space) == [{"protect_updated": False}]


def test_start_points_run_first_and_once_per_study(tmp_path, fake_adapter):
    url = f"sqlite:///{tmp_path / 's.db'}"
    seen = []

    def run(task, on_eval):
        seen.append(task.algo.params["recombination_rate"])
        return run_one(task, on_eval)
    points = ({"recombination_rate": 0.123}, {"recombination_rate": 0.987})
    objective = _objective(tmp_path, run_fn=run)
    tune.run_study(url, "s", objective, _settings(tmp_path), trials=3, start_points=points)
    assert seen[:2] == [0.123, 0.987] and len(seen) == 3
    tune.run_study(url, "s", objective, _settings(tmp_path), trials=4, start_points=points)  # resumed
    study = optuna.load_study(study_name="s", storage=url)
    values = [t.params["recombination_rate"] for t in study.trials]
    assert len(values) == 4 and values.count(0.123) == 1 and values.count(0.987) == 1


def test_the_control_may_have_one_member_and_emos_needs_its_parents():
    from benchmarks.config import validate_spec

    validate_spec(resolve_algo("moppo-indep", "m1", {"moppo-indep": {"pop_size": 1}}))
    with pytest.raises(ValueError, match=r"pop_size must be an integer >= 3; got 2"):
        validate_spec(resolve_algo("emos", "m1", {"emos": {"pop_size": 2}}))


def test_small_floats_keep_their_significant_digits_in_written_variants():
    assert tune_report._toml_value(2.0633e-5) == "2.0633e-05" and tune_report._toml_value(4.0176e-7) == "4.0176e-07"
    assert tune_report._toml_value(0.123456789) == "0.123457" and \
        tune_report._toml_value(0.123456789, exact=True) == "0.123456789"


def test_the_best_trials_export_as_start_points_of_another_study(tmp_path, fake_adapter):
    from benchmarks.space import load_start_points

    url = f"sqlite:///{tmp_path / 's.db'}"
    study = tune.run_study(url, "cheap", _objective(tmp_path), _settings(tmp_path), trials=4)
    numbers = tune_report.write_start_points(study, 2, tmp_path / "top.toml", url)
    complete = sorted((t for t in study.trials if t.state.name == "COMPLETE"), key=lambda t: -t.value)
    assert numbers == [t.number for t in complete[:2]]
    points = load_start_points(tmp_path / "top.toml", _space(tmp_path))
    assert points == [t.params for t in complete[:2]]  # exact values, the best first
    seen = []

    def run(task, on_eval):
        seen.append(task.algo.params["recombination_rate"])
        return run_one(task, on_eval)
    tune.run_study(url, "long", _objective(tmp_path, run_fn=run), _settings(tmp_path), trials=2,
                   start_points=tuple(points))
    assert seen == [p["recombination_rate"] for p in points]
