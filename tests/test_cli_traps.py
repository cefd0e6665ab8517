"""Command-line traps: negative and malformed number lists, the option blamed for a bad value, a resume into
another run, an unsealed checkpoint, one default gamma; each refused before any folder or wandb run is made."""

import inspect
import re

import pytest
import torch

from emos_plugin import EMOS
from emos_plugin import persistence as P
from emos_plugin.cli import build_parser, main
from emos_plugin.cliargs import join_negative_values
from emos_plugin.config import DEFAULT_GAMMA

TINY = ["--env", "mo-hopper-2d-v4", "--pop-size", "3", "--num-envs", "2", "--steps-per-iteration", "32", "--num-minibatches", "2",
        "--warmup-iterations", "1", "--evolutionary-iterations", "1", "--no-progress"]
WARMUP = 1 * 3 * 2 * 32


def _fails(argv, capsys) -> str:
    with pytest.raises(SystemExit) as err:
        main(argv)
    assert err.value.code == 2
    return capsys.readouterr().err


def test_negative_reference_point_is_read_as_the_value():
    argv = ["train", "--env", "e", "--steps", "1", "--ref-point", "-100,-100", "--seed", "3"]
    args = build_parser().parse_args(join_negative_values(argv))
    assert args.ref_point == [-100.0, -100.0] and args.seed == 3
    assert join_negative_values(["--ref-point", "--seed", "1"]) == ["--ref-point", "--seed", "1"]  # still missing
    assert join_negative_values(["--target", "-.5,-1e3"]) == ["--target=-.5,-1e3"]


def test_negative_reference_point_reaches_the_later_checks(tmp_path, capsys):
    err = _fails(["train", *TINY, "--steps", "10", "--ref-point", "-100,-100", "--out", str(tmp_path / "r"),
                  "--wandb-mode", "offline"], capsys)
    assert "expected one argument" not in err and "total_timesteps must be >= 192" in err


def test_malformed_number_list_names_the_option(tmp_path, capsys):
    err = _fails(["train", *TINY, "--steps", "1000", "--ref-point", "a,b", "--out", str(tmp_path / "r")], capsys)
    assert "argument --ref-point: expected comma-separated numbers (e.g. -100,-100); got 'a,b'" in err
    assert "_float_list" not in err and "number_list" not in err


def test_pop_size_out_of_range_is_blamed_on_pop_size(tmp_path, capsys):
    err = _fails(["train", *TINY[:2], "--pop-size", "1", "--steps", "100000", "--out", str(tmp_path / "r")], capsys)
    assert "--pop-size 1: pop_size must be an integer >= 3; got 1" in err and "--workers" not in err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("ref, needle", [("-100,-100,-100", "got 3 value(s)"), ("nan,-100", "non-finite"),
                                         ("1e9,1e9", "got [1e+09, 1e+09]")])
def test_bad_reference_point_is_refused_before_any_folder_or_wandb_run(tmp_path, capsys, ref, needle):
    out = tmp_path / "r"
    err = _fails(["train", *TINY, "--steps", "10000", f"--ref-point={ref}", "--out", str(out),
                  "--wandb-mode", "offline"], capsys)
    assert "--ref-point must be 2 finite numbers (one per objective), each below the largest return" in err
    assert needle in err
    assert not out.exists()  # no output folder, so no wandb run under it


def test_schedule_with_a_repeated_step_is_one_line_naming_the_option(tmp_path, capsys):
    err = _fails(["run", str(tmp_path / "missing"), "--schedule", "0:1,0;0:0,1"], capsys)
    assert "--schedule '0:1,0;0:0,1': schedule steps must increase from entry to entry" in err
    assert "ambiguous" not in err
    err = _fails(["run", str(tmp_path / "missing"), "--schedule", "0:1,0;500:0,1;200:1,0"], capsys)
    assert "entry '200:1,0' starts at step 200, not after step 500" in err


def test_one_default_gamma_for_the_command_line_and_the_api():
    api = inspect.signature(EMOS.__init__).parameters["gamma"].default
    cli = build_parser().parse_args(["train", "--env", "e", "--steps", "1"]).gamma
    assert api == cli == DEFAULT_GAMMA == 0.99


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """The checkpoint folder of a finished tiny `emos train` run (seed 0, default preset, shared normalizers)."""
    root = tmp_path_factory.mktemp("cli-run")
    argv = ["train", *TINY, "--steps", str(WARMUP + 128), "--out", str(root / "out"), "--wandb-mode", "disabled",
            "--checkpoint-dir", str(root / "ckpt")]
    assert main(argv) == 0
    return root, argv


@pytest.mark.slow
@pytest.mark.parametrize("change, needle", [
    (["--seed", "1"], "seed 0 -> 1"),
    # a preset that keeps the env's learner (thesis trains morl-baselines' networks, whose widths differ from
    # hopper's tuned entry: the checkpoint's networks cannot load into them)
    (["--preset", "independent"], "preset 'default' -> 'independent'"),
    (["--member-normalizers"], "emos_config.member_normalizers False -> True"),
])
def test_resume_refuses_another_run_before_wandb_unless_allowed(finished, tmp_path, capsys, caplog, change, needle):
    root, argv = finished
    wandb_dir = tmp_path / "out"
    resume = [*argv[:argv.index("--out")], "--out", str(wandb_dir), "--wandb-mode", "offline",
              "--checkpoint-dir", str(root / "ckpt"), "--resume"]
    before = (root / "ckpt" / P.LATEST).read_bytes()
    err = _fails([*resume, *change], capsys)
    assert f"--resume: the checkpoint is of a different run (checkpoint -> this run: " in err and needle in err
    assert "--allow-config-change" in err
    assert not list(wandb_dir.glob("wandb/*run-*"))  # no wandb run was opened
    assert (root / "ckpt" / P.LATEST).read_bytes() == before
    allowed = [*resume[:resume.index("--wandb-mode")], "--wandb-mode", "disabled",
               *resume[resume.index("--checkpoint-dir"):], *change, "--allow-config-change"]
    ckpt_copy = tmp_path / "ckpt"
    ckpt_copy.mkdir()
    (ckpt_copy / P.LATEST).write_bytes(before)
    allowed[allowed.index(str(root / "ckpt"))] = str(ckpt_copy)
    assert main(allowed) == 0  # the finished run resumes at its end: nothing left to train
    assert "resuming with changed settings (checkpoint -> this run)" in caplog.text and needle in caplog.text


@pytest.mark.slow
def test_resume_from_an_unsealed_checkpoint_needs_the_flag(finished, tmp_path, capsys):
    root, argv = finished
    ckpt = torch.load(root / "ckpt" / P.LATEST, weights_only=True)
    del ckpt["seal"]
    (tmp_path / "ckpt").mkdir()
    torch.save(ckpt, tmp_path / "ckpt" / P.LATEST)
    resume = [*argv[:argv.index("--out")], "--out", str(tmp_path / "out"), "--wandb-mode", "disabled",
              "--checkpoint-dir", str(tmp_path / "ckpt"), "--resume"]
    err = _fails(resume, capsys)
    assert "has no seal (digest), so its contents cannot be verified; not loaded" in err and "--allow-unsealed" in err
    assert main([*resume, "--allow-unsealed"]) == 0
    err = _fails([*resume[:-1], "--allow-unsealed"], capsys)
    assert "--allow-config-change and --allow-unsealed apply only with --resume" in err


def test_resume_precheck_refuses_a_checkpoint_with_another_learner():
    # a checkpoint of an API run whose learner the command line cannot express is refused before anything opens
    import argparse

    from emos_plugin.cliargs import check_resume
    from emos_plugin.config import EMOSConfig
    from emos_plugin.learner import learner_for

    args = argparse.Namespace(env="mo-hopper-2d-v4", pop_size=4, num_envs=2, steps_per_iteration=64, seed=0,
                              gamma=0.99, warmup_iterations=1, evolutionary_iterations=1, preset="default")
    config = EMOSConfig().to_dict()
    init = {"pop_size": 4, "seed": 0, "gamma": 0.99, "warmup_iterations": 1, "evolutionary_iterations": 1}
    # the learner the command line builds: the env's (its LEARNER_PRESETS entry) with these sizes
    cli_learner = learner_for(args.env, None, num_envs=2, steps_per_iteration=64)
    same = {"init_args": {**init, "learner": cli_learner.to_dict()}, "emos_config": config, "preset": "default"}
    check_resume(same, args, config, allow_changes=False)  # the same run passes
    other_std = 1.5 if cli_learner.log_std_init != 1.5 else 1.0  # a log-std the command line does not build
    other = {**same, "init_args": {**init, "learner": cli_learner.replace(log_std_init=other_std).to_dict()}}
    with pytest.raises(ValueError, match=r"--resume: the checkpoint is of a different run .*learner.log_std_init "
                                         + re.escape(f"{other_std!r} -> {cli_learner.log_std_init!r}")):
        check_resume(other, args, config, allow_changes=False)
    check_resume(other, args, config, allow_changes=True)  # allowed explicitly


def test_resume_precheck_builds_the_presets_learner(monkeypatch):
    # --preset thesis resumes a checkpoint of morl-baselines' learner (what EMOS(preset="thesis") trained) under a
    # filled env entry, and refuses one of the entry's learner as another run
    import argparse

    from emos_plugin import learner as L
    from emos_plugin.cliargs import check_resume
    from emos_plugin.config import preset_config

    monkeypatch.setitem(L.LEARNER_PRESETS, "mo-hopper-2d-v4", {"learning_rate": 1e-3, "update_epochs": 3})
    args = argparse.Namespace(env="mo-hopper-2d-v4", pop_size=4, num_envs=2, steps_per_iteration=64, seed=0,
                              gamma=0.99, warmup_iterations=1, evolutionary_iterations=1, preset="thesis")
    config = preset_config("thesis", 4).to_dict()
    init = {"pop_size": 4, "seed": 0, "gamma": 0.99, "warmup_iterations": 1, "evolutionary_iterations": 1}
    thesis = L.learner_for(args.env, "morl-baselines", num_envs=2, steps_per_iteration=64)
    ckpt = {"init_args": {**init, "learner": thesis.to_dict()}, "emos_config": config, "preset": "thesis"}
    check_resume(ckpt, args, config, allow_changes=False)
    tuned = {**ckpt, "init_args": {**init, "learner": L.learner_for(args.env, None, num_envs=2,
                                                                    steps_per_iteration=64).to_dict()}}
    with pytest.raises(ValueError, match=r"--resume: the checkpoint is of a different run .*learner.learning_rate "
                                         r"0.001 -> 0.0003"):
        check_resume(tuned, args, config, allow_changes=False)


def test_resume_precheck_refuses_other_network_widths_even_when_changes_are_allowed():
    # hopper's entry trains a 256x256 critic, --preset thesis morl-baselines' 64x64 one: the saved critic cannot
    # load, so the command line is refused before anything opens, naming the widths, with or without the flag
    import argparse

    from emos_plugin.cliargs import check_resume
    from emos_plugin.config import preset_config
    from emos_plugin.learner import learner_for

    args = argparse.Namespace(env="mo-hopper-2d-v4", pop_size=4, num_envs=2, steps_per_iteration=64, seed=0,
                              gamma=0.99, warmup_iterations=1, evolutionary_iterations=1, preset="thesis")
    init = {"pop_size": 4, "seed": 0, "gamma": 0.99, "warmup_iterations": 1, "evolutionary_iterations": 1,
            "learner": learner_for(args.env, None, num_envs=2, steps_per_iteration=64).to_dict()}
    ckpt = {"init_args": init, "emos_config": preset_config("default", 4).to_dict(), "preset": "default"}
    for allowed in (False, True):
        with pytest.raises(ValueError, match=r"^--resume: the checkpoint's networks cannot load into --preset thesis's "
                                             r"learner on mo-hopper-2d-v4: critic_hidden \[64, 64\] \(checkpoint: "
                                             r"\[256, 256\]\); network widths cannot change, not even with "
                                             r"--allow-config-change \(the checkpoint's preset: 'default'\)$"):
            check_resume(ckpt, args, preset_config("thesis", 4).to_dict(), allow_changes=allowed)


def test_resume_precheck_keeps_the_checkpoints_stack():
    # a checkpoint without an env_stack entry (written before it was recorded) trained per-env: the default command
    # line (vector) is refused, naming --env-stack, even with --allow-config-change; --env-stack per-env resumes it
    import argparse

    from emos_plugin.cliargs import check_resume
    from emos_plugin.config import EMOSConfig
    from emos_plugin.learner import learner_for

    args = argparse.Namespace(env="mo-hopper-2d-v4", pop_size=4, num_envs=2, steps_per_iteration=64, seed=0,
                              gamma=0.99, warmup_iterations=1, evolutionary_iterations=1, preset="default")
    init = {"pop_size": 4, "seed": 0, "gamma": 0.99, "warmup_iterations": 1, "evolutionary_iterations": 1,
            "learner": learner_for(args.env, None, num_envs=2, steps_per_iteration=64).to_dict()}
    old_config = {k: v for k, v in EMOSConfig().to_dict().items() if k != "env_stack"}
    old = {"init_args": init, "emos_config": old_config, "preset": "default"}
    for allowed in (False, True):
        with pytest.raises(ValueError, match=r"^--resume: the checkpoint trained on env_stack 'per-env', this run on "
                                             r"'vector' .*cannot be allowed.*\(emos train --env-stack per-env\)$"):
            check_resume(old, args, EMOSConfig().to_dict(), allow_changes=allowed)
    check_resume(old, args, EMOSConfig(env_stack="per-env").to_dict(), allow_changes=False)  # not a change


def test_minibatches_left_out_take_the_learner_s_and_a_given_count_is_kept():
    import argparse

    from emos_plugin.cliargs import resolve_learner_sizes

    def args():
        return argparse.Namespace(env="mo-hopper-2d-v4", preset="default", num_envs=None, steps_per_iteration=None,
                                  num_minibatches=None)

    left_out = args()
    resolve_learner_sizes(left_out)
    assert (left_out.num_envs, left_out.steps_per_iteration, left_out.num_minibatches) == (4, 1024, 64)  # the entry
    small = args()
    small.num_envs, small.steps_per_iteration = 2, 32  # the entry's 64 minibatches would be of one step
    with pytest.raises(ValueError, match=r"^--num-envs/--steps-per-iteration/--num-minibatches: num_minibatches must "
                                         r"be <= num_envs x steps_per_iteration // 2 = 32"):
        resolve_learner_sizes(small)
    given = args()
    given.num_envs, given.steps_per_iteration, given.num_minibatches = 2, 32, 2
    resolve_learner_sizes(given)
    assert given.num_minibatches == 2
    assert build_parser().parse_args(["train", "--env", "e", "--steps", "1", "--num-minibatches", "8"]).num_minibatches == 8
