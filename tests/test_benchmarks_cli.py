"""Bad arguments of `python -m benchmarks run` give clear errors naming the parameter."""

import pytest

from benchmarks.cli import main
from benchmarks.config import parse_overrides, resolve_algo, resolve_env, validate_spec


def _run_args(tmp_path, *extra):
    return ["run", "--out", str(tmp_path / "r"), "--no-progress", *extra]


@pytest.mark.parametrize("argv, needle", [
    (["--algos", "ppo", "--envs", "mo-hopper-2d-v4", "--steps", "10"], "unknown algorithm 'ppo' in --algos"),
    (["--algos", "emos@nope", "--envs", "mo-hopper-2d-v4", "--steps", "10"], "unknown variant 'nope'"),
    (["--algos", "emos", "--envs", "mo-nothing-v0", "--steps", "10"], "unknown env 'mo-nothing-v0' in --envs"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--ref-point", "-100", "-100", "-100"],
     "--ref-point has 3 coordinates but mo-hopper-2d-v4 has 2 objectives"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--preset", "huge"], "unknown --preset 'huge'"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--set", "novelty_k=3"], "--set expects ALGO.KEY"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--set", "sac.lr=3"], "--set names unknown"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--protocol", "gama=1"], "--protocol expects"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--address", "x:1"], "--address needs --backend ray"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4"], "one of the arguments --steps --minutes is required"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "0"], "argument --steps: must be > 0"),
    (["--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--minutes", "1"], "not allowed with argument"),
])
def test_bad_run_arguments(tmp_path, capsys, argv, needle):
    with pytest.raises(SystemExit) as exc:
        main(_run_args(tmp_path, *argv))
    assert exc.value.code == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "r" / "runs").exists() or not list((tmp_path / "r" / "runs").iterdir())


def test_report_on_missing_folder(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["report", str(tmp_path / "none")])
    assert "is not a results folder" in capsys.readouterr().err


def test_resolution_order_defaults_preset_variant_override():
    spec = resolve_algo("emos@intermediate", "laptop", parse_overrides(["emos.novelty_k=5", "emos.train.x=[1, 2]"]))
    assert spec.label == "EMOS[intermediate]" and spec.key == "emos@intermediate"
    assert spec.params["steps_per_iteration"] == 512  # preset over the default 2048
    assert spec.params["warmup_iterations"] == 4
    assert spec.params["adaptive_mutation"] is False  # variant
    assert spec.params["novelty_k"] == 5  # --set
    assert spec.train == {"x": [1, 2]}
    assert resolve_algo("pgmorl").params["warmup_iterations"] == 80  # morl-baselines' default without preset


@pytest.mark.parametrize("variant, charged", [("lean-eval", False), ("lean-eval-charged", True)])
def test_the_lean_evaluation_variants_reach_emos_on_the_m1_schedule(variant, charged):
    from emos_plugin import EMOS

    # against the former default's evaluations (emos@full-eval, 5 full-length episodes), as the variant was defined
    spec, full = resolve_algo(f"emos@{variant}", "m1"), resolve_algo("emos@full-eval", "m1")
    assert spec.label == f"EMOS[{variant}]"
    lean = EMOS("mo-halfcheetah-v4", seed=0, log=False, progress_bar=False, **spec.params).config.to_dict()
    former = EMOS("mo-halfcheetah-v4", seed=0, log=False, progress_bar=False, **full.params).config.to_dict()
    changed = {k: v for k, v in lean.items() if former[k] != v}
    assert changed == {"finetune_updates_statistics": False, "eval_horizon": 600,
                       **({"budget_counts_evaluations": True} if charged else {})}
    with pytest.raises(ValueError, match="variant 'lean-eval' is defined for another base algorithm than 'pgmorl'"):
        resolve_algo("pgmorl@lean-eval")


def test_the_default_evaluates_as_lean_eval_3ep_h700_and_full_eval_as_the_former_default():
    from emos_plugin import EMOS
    from emos_plugin.config import EMOSConfig

    def config(name):
        return EMOS("mo-halfcheetah-v4", seed=0, log=False, progress_bar=False,
                    **resolve_algo(name, "m1").params).config.to_dict()

    assert config("emos") == config("emos@lean-eval-3ep-h700")
    default, former = config("emos"), config("emos@full-eval")
    assert {k: (former[k], v) for k, v in default.items() if former[k] != v} == {
        "finetune_updates_statistics": (True, False), "eval_horizon": (None, 700), "num_eval_episodes": (5, 3)}
    assert (EMOSConfig.finetune_updates_statistics, EMOSConfig.eval_horizon, EMOSConfig.num_eval_episodes) == \
        (False, 700, 3)


def test_none_in_a_toml_file_is_pythons_none_at_any_depth():
    from benchmarks.config import with_none

    assert with_none({"eval_horizon": "none", "learner": {"target_kl": "none", "lr": 3e-4}, "name": "x"}) == \
        {"eval_horizon": None, "learner": {"target_kl": None, "lr": 3e-4}, "name": "x"}
    assert resolve_algo("emos@full-eval", "m1").params["eval_horizon"] is None


def test_env_protocol_presets():
    p = resolve_env("mo-hopper-2d-v4")
    assert p.ref_point == (-100.0, -100.0) and p.gamma == 0.99 and p.num_episodes == 5
    assert p.num_eum_weights == 50 and p.num_conditioned_weights == 100 and p.thesis_curves == "hopper"
    assert resolve_env("mo-hopper-v4").ref_point == (-100.0, -100.0, -100.0)


# ------------------------------------------------------------------ the whole grid is checked before the first run
def _needs_highway(**kwargs):
    raise ModuleNotFoundError("No module named 'highway_env'", name="highway_env")


@pytest.mark.parametrize("extra, needle", [
    (["--set", "emos.novelty_kk=3"], "unknown parameter 'novelty_kk' of emos (--set emos.novelty_kk); allowed: "
                                     "adaptive_mutation, adaptive_novelty,"),
    (["--set", "emos.train.epochs=3"], "unknown train setting 'train.epochs' of emos (--set emos.train.epochs); "
                                       "allowed: none"),
    (["--set", "emos.bench.speed=3"], "unknown bench setting 'bench.speed' of emos (--set emos.bench.speed); "
                                      "allowed: nominal_steps_per_second"),
    (["--set", "emos.seed=3"], "unknown parameter 'seed' of emos"),  # set by the runner itself
    (["--set", "emos.novelty_k=0"], "emos: novelty_k must be an integer >= 1; got 0"),
    (["--set", "emos.num_minibatches=9000"], "emos: num_minibatches must be <= num_envs x steps_per_iteration = "
                                             "2 x 64 = 128"),
])
def test_every_set_key_of_the_grid_is_checked_before_the_first_run(tmp_path, capsys, extra, needle):
    # pgmorl runs first in the grid: a bad emos key must be refused before it starts
    argv = ["--algos", "pgmorl", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--preset", "tiny", *extra]
    with pytest.raises(SystemExit) as exc:
        main(_run_args(tmp_path, *argv))
    err = capsys.readouterr().err
    assert exc.value.code == 2 and needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()


def test_set_keys_of_other_algorithms_are_checked_against_their_signatures(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(_run_args(tmp_path, "--algos", "capql", "gpi-ls", "--envs", "mo-hopper-2d-v4", "--steps", "10",
                       "--set", "gpi-ls.train.timesteps_per_iter=20", "--set", "capql.lr=3"))
    err = capsys.readouterr().err
    assert "unknown parameter 'lr' of capql (--set capql.lr); allowed: alpha, batch_size," in err


def test_every_preset_and_variant_of_the_config_is_valid():
    from benchmarks.config import load_toml, tuned_variants, validate_spec, variant_bases
    from benchmarks.registry import algorithm_names

    cfg = load_toml("algorithms")
    variants = {**cfg["variants"], **tuned_variants()}  # and those `benchmarks tune` wrote (configs/tuned.toml)
    for preset in [None, *cfg["presets"]]:
        for algo in algorithm_names():
            validate_spec(resolve_algo(algo, preset))
        for variant, body in variants.items():
            for base in variant_bases(body["base"]):
                validate_spec(resolve_algo(f"{base}@{variant}", preset))


@pytest.mark.parametrize("base, per_env, vector", [("emos", "per-env-stack", "vector-stack"),
                                                    ("moppo-indep", "per-env-stack-training", "vector-stack-training")])
def test_stack_variants_name_the_former_default_and_the_default(base, per_env, vector):
    from emos_plugin.config import preset_config

    def stack(spec):  # the stack the adapter's EMOS gets: the spec's, else its preset's (default: vector)
        return preset_config(spec.params.get("preset") or "default", 4, **{k: v for k, v in spec.params.items()
                                                                           if k == "env_stack"}).env_stack

    assert stack(resolve_algo(base, "m1")) == stack(resolve_algo(f"{base}@{vector}", "m1")) == "vector"
    assert stack(resolve_algo(f"{base}@{per_env}", "m1")) == "per-env"  # the stack of the records before the switch
    assert stack(resolve_algo("emos@thesis", "m1")) == stack(resolve_algo("moppo-indep@thesis-training", "m1")) \
        == "per-env"  # the thesis's EMOS and its control train as the thesis did
    over = {base: {"learner": {"normalize_reward": False}}}  # a learner only MOPPO's per-env wrappers can apply
    with pytest.raises(ValueError, match=rf"{base}: env_stack='vector' .*\['normalize_reward'\].*'per-env'"):
        validate_spec(resolve_algo(base, "m1", over), over)
    validate_spec(resolve_algo(f"{base}@{per_env}", "m1", over), over)


def test_results_folder_is_checked_before_any_run(tmp_path, capsys):
    (tmp_path / "r").write_text("a file")
    with pytest.raises(SystemExit) as exc:
        main(_run_args(tmp_path, "--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--preset", "tiny"))
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--out " in err and "cannot create the folder: a file of that name exists" in err


def test_missing_extra_of_an_env_names_the_pip_command(tmp_path, capsys):
    import gymnasium as gym

    if "emos-test-needs-highway-v0" not in gym.registry:
        gym.register("emos-test-needs-highway-v0", entry_point=_needs_highway)
    with pytest.raises(SystemExit) as exc:
        main(_run_args(tmp_path, "--algos", "emos", "--envs", "emos-test-needs-highway-v0", "--steps", "10"))
    err = capsys.readouterr().err
    assert exc.value.code == 2 and 'in --envs needs a package that is not installed' in err
    assert 'pip install "mo-gymnasium[highway]"' in err and not (tmp_path / "r").exists()


def test_a_results_folder_takes_one_grid_at_a_time(tmp_path, capsys):
    import os

    from benchmarks.store import grid_lock

    argv = _run_args(tmp_path, "--algos", "emos", "--envs", "mo-hopper-2d-v4", "--steps", "10", "--preset", "tiny",
                     "--wandb-mode", "disabled")
    with grid_lock(tmp_path / "r"):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        err = capsys.readouterr().err
        assert exc.value.code == 2 and f"--out {tmp_path / 'r'} is in use by another grid (pid {os.getpid()})" in err
        assert not (tmp_path / "r" / "runs").exists()  # nothing started
    with grid_lock(tmp_path / "r"):  # released at the end of the holder's block
        pass


def test_the_lock_of_a_killed_grid_is_released(tmp_path):
    import signal
    import subprocess
    import sys
    from pathlib import Path

    from benchmarks.store import grid_lock

    code = ("import sys, time; from benchmarks.store import grid_lock\n"
            f"with grid_lock({str(tmp_path / 'r')!r}):\n    print('held', flush=True); time.sleep(60)")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                              cwd=Path(__file__).resolve().parents[1])
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(ValueError, match=rf"in use by another grid \(pid {holder.pid}\)"):
            with grid_lock(tmp_path / "r"):
                pass
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    with grid_lock(tmp_path / "r"):  # SIGKILL released it
        pass


def test_drain_needs_a_running_grid_and_leaves_its_request_for_it(tmp_path, capsys):
    import os

    from benchmarks.store import ResultsStore, grid_lock

    for folder in (tmp_path / "never-used", tmp_path / "ended"):
        if folder.name == "ended":
            with grid_lock(folder):  # a grid that has ended: its lock file stays, released
                pass
        with pytest.raises(SystemExit) as exc:
            main(["drain", str(folder)])
        assert exc.value.code == 2 and f"--out {folder}: no grid is running" in capsys.readouterr().err
        assert not (folder / ".drain").exists()
    with grid_lock(tmp_path / "r"):
        assert main(["drain", str(tmp_path / "r")]) == 0
        store = ResultsStore(tmp_path / "r")
        assert store.drain_requested() and store.drain_file.read_text() == str(os.getpid())
