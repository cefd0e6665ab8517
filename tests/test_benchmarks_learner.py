"""The learner in the benchmark: learner tables of algorithms.toml, the raw-scalarization variants, the
learner search space of the control, and tuned learner variants that serve EMOS and the control."""

from __future__ import annotations

import shutil

import optuna
import pytest

from benchmarks import tune, tune_report
from benchmarks.cli import main
from benchmarks.config import CONFIG_DIR, parse_overrides, parse_protocol, resolve_algo, resolve_env, validate_spec
from benchmarks.runner import run_one
from benchmarks.space import LEARNER_SPACE, grid_space, load_space, nest_params
from emos_plugin.learner import LEARNER_PRESETS, LearnerConfig
from tests.benchmark_helpers import tiny_env
from tests.test_benchmarks_tune import FakeAdapter, fake_adapter  # noqa: F401 (fixture)

optuna.logging.set_verbosity(optuna.logging.WARNING)
ENV = "mo-hopper-2d-v4"


@pytest.mark.parametrize("algo", ["emos", "moppo-indep"])
def test_raw_scalarization_variant_reaches_the_learner(algo):
    from emos_plugin.learner import learner_for

    spec = resolve_algo(f"{algo}@raw-scalarization", "m1")
    validate_spec(spec)
    assert spec.params["learner"]["scalarization"] == "raw"  # the complete learner: morl-baselines' values, raw
    assert learner_for(ENV, spec.params["learner"]) == LearnerConfig(scalarization="raw")
    assert resolve_algo(algo, "m1").params.get("learner") is None  # the plain rows keep MOPPO's scalarization


def test_the_variant_is_refused_for_an_algorithm_without_the_learner():
    with pytest.raises(ValueError, match="variant 'raw-scalarization' is defined for another base algorithm than 'pgmorl'"):
        resolve_algo("pgmorl@raw-scalarization")


def test_learner_fields_from_set_are_checked_before_any_run():
    over = parse_overrides(["emos.learner.scalarization=raw", "emos.learner.actor_hidden=[256, 256]"])
    spec = resolve_algo("emos", "tiny", over)
    validate_spec(spec, over)
    assert spec.params["learner"] == {"scalarization": "raw", "actor_hidden": [256, 256]}
    bad = parse_overrides(["emos.learner.activation=elu"])
    with pytest.raises(ValueError, match=r"emos: activation must be one of \['tanh', 'relu'\]; got 'elu'"):
        validate_spec(resolve_algo("emos", "tiny", bad), bad)
    unknown = parse_overrides(["moppo-indep.learner.width=3"])
    with pytest.raises(ValueError, match=r"moppo-indep: unknown learner field\(s\) \['width'\]"):
        validate_spec(resolve_algo("moppo-indep", "tiny", unknown), unknown)


def test_learner_space_is_valid_gridable_and_nests_into_the_learner(tmp_path):
    space = load_space(LEARNER_SPACE, "moppo-indep")
    names = {p.name for p in space}
    assert {"learner.scalarization", "learner.actor_hidden", "learner.log_std_init", "learning_rate"} <= names
    assert set(grid_space(space)) == names
    params = nest_params({"learner.actor_hidden": "256,256", "learner.scalarization": "raw", "update_epochs": 20},
                         {"preset": "independent", "learner": {"gamma": 0.98}})
    assert params == {"preset": "independent", "update_epochs": 20,
                      "learner": {"gamma": 0.98, "actor_hidden": [256, 256], "scalarization": "raw"}}
    bad = tmp_path / "bad.toml"
    bad.write_text('[params."learner.width"]\ntype = "categorical"\nchoices = [1, 2]\n')
    with pytest.raises(ValueError, match="'learner.width' is not a learner field; allowed: activation, actor_hidden"):
        load_space(bad, "moppo-indep")


def _learner_objective(tmp_path, steps=1000):
    path = tmp_path / "space.toml"
    path.write_text('[params."learner.scalarization"]\ntype = "categorical"\nchoices = ["normalized", "raw"]\n'
                    '[params."learner.actor_hidden"]\ntype = "categorical"\nchoices = ["16,16", "32"]\n')
    space = load_space(path, "moppo-indep")
    return tune.Objective(base=resolve_algo("moppo-indep", "tiny"), env=tiny_env(ENV), space=tuple(space),
                          steps=steps, eval_every_steps=steps // 5, run_fn=run_one, code={"tag": "test"}), space


def test_tuned_learner_variant_serves_emos_and_the_control(tmp_path, fake_adapter):  # noqa: F811
    objective, space = _learner_objective(tmp_path)
    task = objective.task({"learner.scalarization": "raw", "learner.actor_hidden": "32"})
    assert task.algo.params["learner"] == {"scalarization": "raw", "actor_hidden": [32]}
    url = f"sqlite:///{tmp_path / 's.db'}"
    settings = tune.study_settings("moppo-indep", ENV, "steps1000", "tiny", 100, space, "tpe")
    study = tune.run_study(url, "s", objective, settings, trials=3)
    shutil.copy(CONFIG_DIR / "algorithms.toml", tmp_path / "algorithms.toml")
    tune_report.write_variant(study, "learner-x", url, "cmd", tmp_path / "tuned.toml", ["moppo-indep", "emos"])
    best = nest_params(study.best_params)["learner"]
    for algo in ("moppo-indep", "emos"):
        spec = resolve_algo(f"{algo}@learner-x", "tiny", config_dir=tmp_path)
        validate_spec(spec)
        assert spec.params["learner"] == best
    assert "--algos moppo-indep@learner-x emos@learner-x" in (tmp_path / "tuned.toml").read_text()


def test_a_written_variant_is_a_learner_on_the_trials_schedule_in_env_steps(tmp_path):
    """A best trial that drew a 512-step rollout: the variant carries it in its learner table, so under m1 the
    control warms up 4 x 10 = 40 iterations and trains 4 x 1 per generation, as its trial did."""
    params = {"steps_per_iteration": 512, "update_epochs": 11, "learner.actor_hidden": "64,64",
              "learner.scalarization": "raw"}
    assert tune_report.learner_table(nest_params(params)) == {"learner": {"steps_per_iteration": 512,
                                                                          "update_epochs": 11,
                                                                          "actor_hidden": [64, 64],
                                                                          "scalarization": "raw"}}
    assert tune_report.learner_table({"pop_size": 2}) == {"pop_size": 2}
    study = optuna.create_study(direction="maximize")
    study.add_trial(optuna.trial.create_trial(params=params, value=1.0, distributions={
        "steps_per_iteration": optuna.distributions.CategoricalDistribution([512, 2048]),
        "update_epochs": optuna.distributions.IntDistribution(5, 20),
        "learner.actor_hidden": optuna.distributions.CategoricalDistribution(["64,64", "256,256"]),
        "learner.scalarization": optuna.distributions.CategoricalDistribution(["normalized", "raw"])}))
    study.set_user_attr("tune", {"preset": "m1", "budget": "steps1000000", "seed": 100, "env": ENV})
    shutil.copy(CONFIG_DIR / "algorithms.toml", tmp_path / "algorithms.toml")
    tune_report.write_variant(study, "learner-y", "sqlite:///x.db", "cmd", tmp_path / "tuned.toml",
                              ["moppo-indep", "emos"])
    from benchmarks.config import resolved_config

    control = resolved_config(resolve_algo("moppo-indep@learner-y", "m1", config_dir=tmp_path), ENV)
    assert (control["learner"]["steps_per_iteration"], control["learner"]["update_epochs"]) == (512, 11)
    trial = tune.Objective(base=resolve_algo("moppo-indep", "m1"), env=tiny_env(ENV), space=(), steps=1000,
                           eval_every_steps=200, run_fn=run_one, code={"tag": "test"}).task(params)
    assert control["schedule"] == resolved_config(trial.algo, ENV)["schedule"] == \
        {"warmup_iterations": 40, "evolutionary_iterations": 4}


def test_tune_cli_takes_the_control_and_its_learner_space(tmp_path, capsys, fake_adapter):  # noqa: F811
    url = f"sqlite:///{tmp_path / 's.db'}"
    assert main(["tune", "--algo", "moppo-indep", "--env", ENV, "--trials", "2", "--steps", "1000", "--preset", "tiny",
                 "--storage", url, "--seed", "100", "--variant-file", str(tmp_path / "tuned.toml")]) == 0
    study = optuna.load_study(study_name=f"moppo-indep-{ENV}-steps1000-tiny", storage=url)
    assert {p.name for p in load_space(LEARNER_SPACE, "moppo-indep")} == set(study.trials[0].params)
    text = (tmp_path / "tuned.toml").read_text()
    assert f"[variants.learner-{ENV}]" in text and 'base = ["moppo-indep", "emos"]' in text and "learner = {" in text
    assert f"--algos moppo-indep@learner-{ENV} emos@learner-{ENV}" in capsys.readouterr().out


@pytest.mark.parametrize("algo", ["emos", "moppo-indep"])
def test_zoo_learner_variant_builds_rl_zoo_halfcheetah_ppo_on_the_m1_schedule(algo):
    from emos_plugin import EMOS

    name = f"{algo}@zoo-learner" if algo == "emos" else f"{algo}@zoo-learner-training"
    spec, m1 = resolve_algo(name, "m1"), resolve_algo(algo, "m1")
    validate_spec(spec)
    agent = EMOS("mo-halfcheetah-v4", seed=0, log=False, progress_bar=False, **spec.params)
    got = agent.learner
    assert (list(got.actor_hidden), list(got.critic_hidden), got.activation) == ([256, 256], [256, 256], "relu")
    assert (got.log_std_init, got.ortho_init, got.gamma) == (-2.0, False, 0.98)
    assert (got.steps_per_iteration, got.num_minibatches, got.update_epochs) == (512, 32, 20)
    assert got.num_envs * got.steps_per_iteration // got.num_minibatches == 64  # rl-zoo's minibatch
    assert (got.learning_rate, got.gae_lambda, got.clip_coef) == (2.0633e-5, 0.92, 0.1)
    assert (got.ent_coef, got.vf_coef, got.max_grad_norm) == (4.01762e-4, 0.58096, 0.8)
    assert agent.gamma == 0.99  # the protocol's evaluation discount is not the training one
    # warm-up and generations span the same env steps per member as the m1 preset's rows
    from benchmarks.schedule import REFERENCE_BATCH

    batch, m1_batch = 4 * 512, REFERENCE_BATCH  # the m1 preset's counts are stated for 4 x 2048-step iterations
    assert spec.params["warmup_iterations"] * batch == m1.params["warmup_iterations"] * m1_batch
    assert spec.params["evolutionary_iterations"] * batch == m1.params["evolutionary_iterations"] * m1_batch


def test_a_trial_with_shorter_iterations_keeps_the_base_schedule_in_env_steps():
    from benchmarks.schedule import keep_schedule_in_steps

    base = resolve_algo("moppo-indep", "m1").params  # LearnerConfig's 4 envs x 2048 steps, warm-up 10, generations of 1
    objective = tune.Objective(base=resolve_algo("moppo-indep", "m1"), env=tiny_env(ENV), space=(), steps=1000)
    for drawn, warm, gen in (({"steps_per_iteration": 512}, 40, 4), ({"steps_per_iteration": 1024}, 20, 2),
                             ({"steps_per_iteration": 2048}, 10, 1)):
        params = objective.task(drawn).algo.params
        assert (params["warmup_iterations"], params["evolutionary_iterations"]) == (warm, gen)
    # a length the trial draws itself is kept; a length the base leaves to the budget stays unset; >= 1
    kept = keep_schedule_in_steps({**base, "steps_per_iteration": 512, "warmup_iterations": 3}, base,
                                  {"steps_per_iteration": 512, "warmup_iterations": 3})
    assert (kept["warmup_iterations"], kept["evolutionary_iterations"]) == (3, 4)
    free = {k: v for k, v in base.items() if k != "warmup_iterations"}
    assert "warmup_iterations" not in keep_schedule_in_steps({**free, "steps_per_iteration": 512}, free, {})
    longer = keep_schedule_in_steps({**base, "steps_per_iteration": 8192}, base, {"steps_per_iteration": 8192})
    assert (longer["warmup_iterations"], longer["evolutionary_iterations"]) == (2, 1)  # 10/4 -> 2, 1/4 -> 1


def test_tune_set_fixes_the_base_of_every_trial_and_is_part_of_the_study(tmp_path, capsys, fake_adapter):  # noqa: F811
    from benchmarks.provenance import code_version

    url = f"sqlite:///{tmp_path / 's.db'}"
    args = ["tune", "--algo", "moppo-indep", "--env", ENV, "--trials", "1", "--steps", "1000", "--preset", "tiny",
            "--storage", url, "--seed", "100", "--variant-file", str(tmp_path / "tuned.toml")]
    assert main(args + ["--set", "moppo-indep.budget_counts_evaluations=true"]) == 0
    study = optuna.load_study(study_name=f"moppo-indep-{ENV}-steps1000-tiny", storage=url)
    run_id = study.trials[0].user_attrs["run_id"]

    def trial_run_id(over):
        base = resolve_algo("moppo-indep", "tiny", over)
        objective = tune.Objective(base=base, env=resolve_env(ENV, None, protocol=parse_protocol([])), space=(),
                                   seed=100, steps=1000, eval_every_steps=200, code=code_version())
        return objective.task(study.trials[0].params).run_id

    assert trial_run_id({"moppo-indep": {"budget_counts_evaluations": True}}) == run_id  # ran on the charged base
    assert trial_run_id({}) != run_id
    assert study.user_attrs["tune"]["overrides"] == {"budget_counts_evaluations": True}
    before = (tmp_path / "s.db").read_bytes()
    for extra, needle in ((["--trials", "2"], "exists with other overrides"),
                          (["--trials", "2", "--set", "emos.novelty_k=3"], "only moppo-indep.KEY=VALUE"),
                          (["--trials", "2", "--set", "moppo-indep.pop_size=0"], "pop_size")):
        with pytest.raises(SystemExit) as exc:
            main(args + extra)
        assert exc.value.code == 2 and needle in capsys.readouterr().err
    assert (tmp_path / "s.db").read_bytes() == before


def test_a_trial_on_a_named_learner_goes_on_top_of_that_learner(monkeypatch):
    from emos_plugin import learner as L

    monkeypatch.setitem(L.LEARNER_PRESETS, ENV, {"learning_rate": 5e-4})
    nested = nest_params({"learner.scalarization": "raw"}, {"learner": "morl-baselines", "pop_size": 1})
    assert nested["pop_size"] == 1 and nested["learner"]["scalarization"] == "raw"
    resolved = L.learner_for(ENV, nested["learner"])
    assert resolved == L.LearnerConfig(scalarization="raw")  # the env's preset does not come back


# Every LearnerConfig field at a value none of the benchmark's learners uses (a filled env preset).
EVERY_FIELD = dict(actor_hidden=[7, 5], critic_hidden=[9], activation="relu", log_std_init=-1.5, ortho_init=False,
                   num_envs=3, steps_per_iteration=96, num_minibatches=6, update_epochs=3, learning_rate=1e-3,
                   anneal_lr=True, anneal_floor=0.5, gamma=0.97, gae=False, gae_lambda=0.8, clip_coef=0.3,
                   ent_coef=0.01, vf_coef=1.5, clip_vloss=False, max_grad_norm=2.0, norm_adv=False, target_kl=0.05,
                   normalize_obs=False, obs_clip=4.0, normalize_reward=False, reward_clip=3.0, scalarization="raw")
# Variants that are a fixed, named learner (rl-baselines3-zoo's, morl-baselines' with either scalarization).
FIXED = ["emos@zoo-learner", "moppo-indep@zoo-learner-training", "pgmorl-frozen@zoo-learner",
         "emos@raw-scalarization", "moppo-indep@raw-scalarization", "emos@morl-baselines",
         "moppo-indep@morl-baselines", "emos@eval-budget-morl-baselines", "moppo-indep@eval-budget-morl-baselines-training"]


def _resolved(name: str, preset: str = "m1"):
    """(learner, schedule counts) that ``name`` trains with on ENV, resolved as the adapters resolve them."""
    from benchmarks.adapters.pgmorl_learner import resolve_learner
    from benchmarks.config import emos_configs, scheduled_params

    spec = resolve_algo(name, preset)
    validate_spec(spec)
    learner = resolve_learner(ENV, spec.params)[1] if spec.algo == "pgmorl-frozen" else emos_configs(spec, ENV)[1]
    counts = scheduled_params(spec, ENV)
    return learner, (counts["warmup_iterations"], counts["evolutionary_iterations"])


def test_every_field_of_the_filled_preset_is_set_and_off_every_default():
    assert set(EVERY_FIELD) == set(LearnerConfig().to_dict())  # a new field must be given a value here
    filled = LearnerConfig.from_dict(EVERY_FIELD).to_dict()
    assert all(filled[k] != v for k, v in LearnerConfig().to_dict().items())


@pytest.mark.parametrize("name", FIXED)
def test_a_fixed_named_learner_variant_keeps_its_learner_and_schedule_under_a_filled_preset(monkeypatch, name):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, {})
    empty = _resolved(name)
    monkeypatch.setitem(LEARNER_PRESETS, ENV, dict(EVERY_FIELD))
    assert _resolved(name) == empty


# Variants that train as the thesis trains: preset "thesis"'s learner (morl-baselines' MOPPO values).
THESIS = ["emos@thesis", "moppo-indep@thesis-training"]


@pytest.mark.parametrize("name", THESIS)
def test_the_thesis_variants_keep_morl_baselines_learner_and_schedule_under_a_filled_preset(monkeypatch, name):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, {})
    empty = _resolved(name)
    assert empty[0] == LearnerConfig()
    monkeypatch.setitem(LEARNER_PRESETS, ENV, dict(EVERY_FIELD))
    assert _resolved(name) == empty


def test_the_thesis_and_its_control_train_the_same_learner_as_the_thesis_preset(monkeypatch):
    # emos@thesis takes its learner from the preset (PRESET_LEARNERS), its control names it in algorithms.toml
    from emos_plugin.config import PRESET_LEARNERS
    from emos_plugin.learner import learner_for

    monkeypatch.setitem(LEARNER_PRESETS, ENV, dict(EVERY_FIELD))
    assert resolve_algo("moppo-indep@thesis-training", "m1").params["learner"] == PRESET_LEARNERS["thesis"]
    for preset in ("m1", None):
        thesis, control = _resolved("emos@thesis", preset)[0], _resolved("moppo-indep@thesis-training", preset)[0]
        assert thesis == control == learner_for(ENV, None, preset="thesis") == learner_for(ENV, "morl-baselines")


@pytest.mark.parametrize("name", ["emos", "moppo-indep", "pgmorl-frozen@tuned", "emos@eval-budget"])
def test_the_env_s_learner_rows_follow_a_filled_preset(monkeypatch, name):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, dict(EVERY_FIELD))
    learner, _ = _resolved(name, None)
    assert learner == LearnerConfig.from_dict(EVERY_FIELD)


def test_the_fixed_learners_are_the_ones_their_comments_name(monkeypatch):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, dict(EVERY_FIELD))
    zoo = LearnerConfig(actor_hidden=(256, 256), critic_hidden=(256, 256), activation="relu", log_std_init=-2.0,
                        ortho_init=False, num_envs=4, steps_per_iteration=512, num_minibatches=32, update_epochs=20,
                        learning_rate=2.0633e-5, anneal_lr=False, gamma=0.98, gae_lambda=0.92, clip_coef=0.1,
                        ent_coef=4.01762e-4, vf_coef=0.58096, max_grad_norm=0.8, scalarization="normalized")
    for name, want in (("emos@zoo-learner", (zoo, (40, 8))), ("moppo-indep@zoo-learner-training", (zoo, (40, 4))),
                       ("pgmorl-frozen@zoo-learner", (zoo, (32, 16))),
                       ("emos@raw-scalarization", (LearnerConfig(scalarization="raw"), (10, 2))),
                       ("moppo-indep@morl-baselines", (LearnerConfig(), (10, 1)))):
        assert _resolved(name) == want, name


def test_a_named_learner_table_takes_its_fields_then_the_flat_arguments(monkeypatch):
    from benchmarks.config import complete_named_learner

    monkeypatch.setitem(LEARNER_PRESETS, ENV, dict(EVERY_FIELD))
    monkeypatch.setitem(LEARNER_PRESETS, "mo-halfcheetah-v4", {"ent_coef": 0.02, "update_epochs": 4})
    params = {"pop_size": 2, "update_epochs": 7, "learner": {"from": "mo-halfcheetah-v4", "ent_coef": 0.03,
                                                             "update_epochs": 5}}
    got = complete_named_learner(params, "emos@x", "emos")
    assert got["pop_size"] == 2 and got["update_epochs"] == 7
    assert LearnerConfig.from_dict(got["learner"]) == LearnerConfig(ent_coef=0.03, update_epochs=7)
    plain = {"learner": {"ent_coef": 0.03}}  # no `from`: the env's preset fills the rest later
    assert complete_named_learner(plain, "emos@x", "emos") == plain
    with pytest.raises(ValueError, match=r"emos@x: learner \(from = 'pgmorl'\): learner must be 'morl-baselines' or an env"):
        complete_named_learner({"learner": {"from": "pgmorl"}}, "emos@x", "emos")
    with pytest.raises(ValueError, match=r"emos@x: learner \(from = 'morl-baselines'\): unknown learner field\(s\) \['width'\]"):
        complete_named_learner({"learner": {"from": "morl-baselines", "width": 3}}, "emos@x", "emos")
    with pytest.raises(ValueError, match="pgmorl-frozen@x: learner.ent_coef = 0.03 contradicts PGMORL's argument ent_coef"):
        complete_named_learner({"ent_coef": 0.0, "learner": {"from": "morl-baselines", "ent_coef": 0.03}},
                               "pgmorl-frozen@x", "pgmorl-frozen")


def test_a_set_learner_field_goes_on_top_of_a_named_learner_variant(monkeypatch):
    monkeypatch.setitem(LEARNER_PRESETS, ENV, dict(EVERY_FIELD))
    over = parse_overrides(["emos@raw-scalarization.learner.ent_coef=0.01", "emos@raw-scalarization.num_envs=2"])
    spec = resolve_algo("emos@raw-scalarization", "m1", over)
    validate_spec(spec, over)
    from benchmarks.config import emos_configs

    assert emos_configs(spec, ENV)[1] == LearnerConfig(scalarization="raw", ent_coef=0.01, num_envs=2)


def test_the_committed_hopper_study_variant_trains_what_its_trials_trained():
    """The laptop study of configs/tuned.toml ran morl-baselines' learner on the per-env stack; its variant
    names both, so the env's tuned learner entry and the vector default do not change what it trains."""
    from benchmarks.config import emos_configs

    spec = resolve_algo("emos@tuned-mo-hopper-2d-v4", "laptop")
    validate_spec(spec)
    config, learner = emos_configs(spec, ENV)
    assert learner == emos_configs(resolve_algo("emos@morl-baselines", "laptop"), ENV)[1]  # morl-baselines' values
    assert learner != emos_configs(resolve_algo("emos", "laptop"), ENV)[1]  # not the env's tuned entry
    assert config.env_stack == "per-env" and config.pop_size == 4
