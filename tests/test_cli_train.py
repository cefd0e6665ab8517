"""`emos train` writes the front PNG/CSV and summary; bad input fails before training."""

import csv
import json

import numpy as np
import pytest

from emos_plugin.cli import main

TINY = ["--num-envs", "2", "--steps-per-iteration", "128", "--warmup-iterations", "1",
        "--evolutionary-iterations", "1", "--no-progress"]


def built_kwargs(monkeypatch, tmp_path, steps: int, *flags: str) -> dict:
    """The keyword arguments `emos train` on hopper with ``steps`` and ``flags`` builds EMOS with (EMOS replaced
    by a stub that stops the run before anything is written)."""
    import emos_plugin

    seen = {}

    class Built(Exception):
        pass

    def fake_emos(*args, **kwargs):
        seen.update(kwargs)
        raise Built

    monkeypatch.setattr(emos_plugin, "EMOS", fake_emos)
    with pytest.raises(Built):
        main(["train", "--env", "mo-hopper-2d-v4", "--steps", str(steps), "--out", str(tmp_path / "r"),
              "--wandb-mode", "disabled", *flags])
    return seen


def test_train_writes_front_and_summary(tmp_path):
    out = tmp_path / "run"
    # warm-up 4 x 256, then 2 generations of (1 update + 1 child fine-tune) x 256 steps
    rc = main(["train", "--env", "mo-hopper-2d-v4", "--steps", str(1024 + 2 * 512), "--out", str(out),
               "--wandb-mode", "offline", *TINY])
    assert rc == 0
    assert (out / "front.png").stat().st_size > 1000
    rows = list(csv.reader(open(out / "front.csv")))
    assert rows[0] == ["objective_1", "objective_2"] and len(rows) > 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["generations"] == 2 and 1600 < summary["global_step"] <= 2048  # real env steps
    assert summary["eval_steps"] > 0 and summary["preset"] == "default"
    assert np.isfinite(summary["hypervolume"]) and summary["cardinality"] == len(rows) - 1
    # the demo's time and speed: training's wall time covers MOPPO's training time, steps/s = steps / wall time
    assert summary["train_wall_seconds"] >= summary["seconds"]["train"] - 0.1
    assert summary["steps_per_second"] == pytest.approx(summary["global_step"] / summary["train_wall_seconds"], rel=0.02)
    assert list((out / "wandb").glob("offline-run-*"))


@pytest.mark.slow
def test_train_derives_the_schedule_from_the_budget_as_the_api_does(tmp_path):
    """Without --warmup-iterations / --evolutionary-iterations the CLI runs budget_schedule's lengths (PGMORL's
    80-iteration warm-up would need 80 x 4 x 256 = 81,920 steps here); a given value is kept."""
    from emos_plugin.config import budget_schedule

    sizes = ["--num-envs", "2", "--steps-per-iteration", "128", "--no-progress", "--wandb-mode", "disabled"]
    steps = 3 * 4 * 256 * 2  # warm-up 6144 // (3 x 4 x 256) = 2 iterations, generations 2 // 4 -> 1
    assert budget_schedule(steps, 4, 256) == (2, 1)
    rc = main(["train", "--env", "mo-hopper-2d-v4", "--steps", str(steps), "--out", str(tmp_path / "a"), *sizes])
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert rc == 0 and (summary["warmup_iterations"], summary["evolutionary_iterations"]) == (2, 1)
    assert summary["generations"] >= 1 and summary["global_step"] >= 2 * 4 * 256
    rc = main(["train", "--env", "mo-hopper-2d-v4", "--steps", str(steps), "--out", str(tmp_path / "b"), *sizes,
               "--warmup-iterations", "1"])
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert rc == 0 and (summary["warmup_iterations"], summary["evolutionary_iterations"]) == (1, 1)


def test_train_rejects_small_budget_before_training(tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        main(["train", "--env", "mo-hopper-2d-v4", "--steps", "100", "--out", str(tmp_path / "r"),
              "--wandb-mode", "offline", *TINY])
    assert err.value.code == 2
    assert "total_timesteps must be >= 1024 for the warm-up" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()  # nothing written, no wandb run opened


@pytest.mark.parametrize("extra, needle", [
    (["--workers", "0"], "--workers/--backend/--address: workers must be an integer >= 1"),
    (["--workers", "2", "--preset", "thesis"], "needs member_normalizers=True"),
    (["--workers", "2"], "needs member_normalizers=True"),  # the default shares one set of statistics
    (["--workers", "2", "--member-normalizers", "--no-member-normalizers"], "(--member-normalizers)"),
    (["--workers", "2", "--member-normalizers", "--backend", "ray", "--address", "127.0.0.1:1"],
     "no Ray cluster answers at 127.0.0.1:1"),
])
def test_train_rejects_bad_parallel_settings_before_any_folder(tmp_path, capsys, extra, needle):
    with pytest.raises(SystemExit) as err:
        main(["train", "--env", "mo-hopper-2d-v4", "--steps", "100000", "--out", str(tmp_path / "r"),
              "--wandb-mode", "offline", *TINY, *extra])
    assert err.value.code == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("flag, expected", [(["--member-normalizers"], True), (["--no-member-normalizers"], False),
                                            ([], None)])
def test_member_normalizers_flag_reaches_the_configuration(tmp_path, monkeypatch, flag, expected):
    seen = built_kwargs(monkeypatch, tmp_path, 100000, *TINY, *flag)
    assert seen.get("member_normalizers") is expected  # None: not given, the preset decides


@pytest.mark.parametrize("flag, preset, expected", [(["--env-stack", "per-env"], "default", "per-env"),
                                                    (["--env-stack", "vector"], "thesis", "vector"),
                                                    ([], "default", "vector"), ([], "thesis", "per-env")])
def test_env_stack_flag_reaches_the_configuration(tmp_path, monkeypatch, flag, preset, expected):
    # without --env-stack the preset decides: the default's vector stack, the thesis's per-env one
    seen = built_kwargs(monkeypatch, tmp_path, 100000, "--preset", preset, *TINY, *flag)
    from emos_plugin.config import preset_config

    given = {k: v for k, v in seen.items() if k == "env_stack"}
    assert preset_config(preset, 4, **given).env_stack == expected
    assert ("env_stack" in seen) == bool(flag)


@pytest.mark.parametrize("flag, expected", [([], [1]), (["--torch-threads", "2"], [2]), (["--torch-threads", "0"], [])])
def test_torch_threads_are_set_before_the_run_is_built(tmp_path, monkeypatch, flag, expected):
    import torch

    calls = []
    monkeypatch.setattr(torch, "set_num_threads", calls.append)
    built_kwargs(monkeypatch, tmp_path, 100000, *TINY, *flag)
    assert calls == expected  # 0 leaves torch's own default


def test_negative_torch_threads_are_refused_before_any_folder(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--env", "mo-hopper-2d-v4", "--steps", "100000", "--out", str(tmp_path / "r"),
              "--wandb-mode", "disabled", "--torch-threads", "-1"])
    assert exc.value.code == 2 and "--torch-threads must be an integer >= 0" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("flags, expected", [([], (2, 64)), (["--steps-per-iteration", "128"], (2, 128)),
                                             (["--num-envs", "3", "--steps-per-iteration", "32"], (3, 32))])
def test_train_sizes_left_out_are_the_env_learners(tmp_path, monkeypatch, flags, expected):
    """Without --num-envs / --steps-per-iteration `emos train` builds EMOS with the env's learner's rollout (its
    LEARNER_PRESETS entry), as EMOS(env_id) does, not morl-baselines' 4 x 2048 over the entry; a given value wins."""
    from emos_plugin import learner as L

    monkeypatch.setitem(L.LEARNER_PRESETS, "mo-hopper-2d-v4", {"num_envs": 2, "steps_per_iteration": 64,
                                                               "num_minibatches": 4})
    seen = built_kwargs(monkeypatch, tmp_path, 100000, "--no-progress", *flags)
    assert (seen["num_envs"], seen["steps_per_iteration"]) == expected


@pytest.mark.parametrize("preset, flags, expected", [("thesis", [], (4, 2048)), ("default", [], (2, 64)),
                                                     ("independent", [], (2, 64)),
                                                     ("thesis", ["--steps-per-iteration", "128"], (4, 128))])
def test_train_sizes_left_out_are_the_presets_learners(tmp_path, monkeypatch, preset, flags, expected):
    """--preset thesis trains with morl-baselines' learner (4 x 2048) whatever the env's filled entry; the other
    presets take the entry; EMOS is built with that preset and those sizes, the learner EMOS(preset=...) resolves."""
    from emos_plugin import learner as L

    monkeypatch.setitem(L.LEARNER_PRESETS, "mo-hopper-2d-v4", {"num_envs": 2, "steps_per_iteration": 64,
                                                               "num_minibatches": 4, "learning_rate": 1e-3})
    seen = built_kwargs(monkeypatch, tmp_path, 1000000, "--no-progress", "--preset", preset, *flags)
    assert (seen["preset"], seen["num_envs"], seen["steps_per_iteration"]) == (preset, *expected)


def test_train_budget_check_uses_the_env_learners_rollout(tmp_path, monkeypatch, capsys):
    # pop 4 x warm-up 1 x the entry's 2 x 64 steps = 512 (morl-baselines' 4 x 2048 would ask for 32,768)
    from emos_plugin import learner as L

    monkeypatch.setitem(L.LEARNER_PRESETS, "mo-hopper-2d-v4", {"num_envs": 2, "steps_per_iteration": 64,
                                                               "num_minibatches": 4})
    with pytest.raises(SystemExit) as err:
        main(["train", "--env", "mo-hopper-2d-v4", "--steps", "100", "--out", str(tmp_path / "r"),
              "--wandb-mode", "disabled", "--no-progress", "--warmup-iterations", "1"])
    assert err.value.code == 2
    assert "total_timesteps must be >= 512 for the warm-up" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("option", ["--num-envs", "--steps-per-iteration"])
def test_train_refuses_a_size_below_one_naming_the_option(tmp_path, capsys, option):
    with pytest.raises(SystemExit) as err:
        main(["train", "--env", "mo-hopper-2d-v4", "--steps", "100000", "--out", str(tmp_path / "r"),
              "--wandb-mode", "disabled", option, "0"])
    assert err.value.code == 2 and f"{option} must be an integer >= 1; got 0" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
