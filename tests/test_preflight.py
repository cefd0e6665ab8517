"""`emos train` checks env ids and every output location before training, and never overwrites a checkpoint silently."""

import errno
import os

import gymnasium as gym
import pytest
import torch

from emos_plugin import preflight
from emos_plugin.cli import main

TINY = ["--env", "mo-hopper-2d-v4", "--num-envs", "2", "--steps-per-iteration", "128", "--warmup-iterations", "1",
        "--evolutionary-iterations", "1", "--no-progress", "--wandb-mode", "disabled"]
WARMUP = 4 * 2 * 128


def fails(argv, capsys):
    """Run ``emos argv`` expecting exit code 2; returns the error output (one line)."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err  # one line, no traceback
    return err


# ------------------------------------------------------------------ output folders
def test_output_dir_is_created_and_probed(tmp_path):
    out = preflight.check_output_dir(tmp_path / "a" / "b", "--out")
    assert out.is_dir() and os.listdir(out) == []  # the probe file is gone


def test_file_in_place_of_the_folder_or_of_a_parent(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ValueError, match=r"^--out .*f: cannot create the folder: a file of that name exists$"):
        preflight.check_output_dir(tmp_path / "f", "--out")
    with pytest.raises(ValueError, match=r"^--checkpoint-dir .*f/c: cannot create the folder: Not a directory$"):
        preflight.check_output_dir(tmp_path / "f" / "c", "--checkpoint-dir")


@pytest.mark.parametrize("code, text", [(errno.ENOSPC, "No space left on device"),
                                        (errno.EROFS, "Read-only file system"), (errno.EACCES, "Permission denied")])
def test_full_or_read_only_location(tmp_path, monkeypatch, code, text):
    real_write = os.write

    def write(fd, data):
        if os.readlink(f"/proc/self/fd/{fd}").endswith(f".emos-write-probe.{os.getpid()}"):
            raise OSError(code, os.strerror(code))
        return real_write(fd, data)

    monkeypatch.setattr(preflight.os, "write", write)
    with pytest.raises(ValueError, match=f"^--out .*: the folder is not writable: {text}$"):
        preflight.check_output_dir(tmp_path / "full", "--out")
    assert os.listdir(tmp_path / "full") == []  # no probe left behind


@pytest.mark.parametrize("option", ["--out", "--checkpoint-dir"])
def test_train_refuses_unwritable_outputs_before_training(tmp_path, capsys, option):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    argv = ["train", *TINY, "--steps", str(WARMUP), "--out", str(tmp_path / "out"), option, str(blocker / "sub")]
    err = fails(argv, capsys)
    assert err.startswith(f"emos: error: {option} ") and "Not a directory" in err
    assert not list(tmp_path.glob("**/front.csv"))


def test_train_refuses_a_file_as_wandb_folder(tmp_path, capsys):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "wandb").write_text("x")
    argv = ["train", *[a for a in TINY if a not in ("--wandb-mode", "disabled")], "--wandb-mode", "offline",
            "--steps", str(WARMUP), "--out", str(tmp_path / "out")]
    assert "--out (its wandb folder)" in fails(argv, capsys)


# ------------------------------------------------------------------ env ids
def test_unknown_env_id_before_any_folder(tmp_path, capsys):
    argv = ["train", *TINY, "--steps", str(WARMUP), "--out", str(tmp_path / "out"), "--checkpoint-dir",
            str(tmp_path / "ck")]
    argv[argv.index("mo-hopper-2d-v4")] = "mo-nothing-v0"
    assert "unknown env 'mo-nothing-v0' in --env" in fails(argv, capsys)
    assert os.listdir(tmp_path) == []


def _needs_highway(**kwargs):
    raise ModuleNotFoundError("No module named 'highway_env'", name="highway_env")


def test_missing_extra_names_the_pip_command(tmp_path, capsys):
    if "emos-test-needs-highway-v0" not in gym.registry:
        gym.register("emos-test-needs-highway-v0", entry_point=_needs_highway)
    argv = ["train", *TINY, "--steps", str(WARMUP), "--out", str(tmp_path / "out")]
    argv[argv.index("mo-hopper-2d-v4")] = "emos-test-needs-highway-v0"
    err = fails(argv, capsys)
    assert "needs a package that is not installed (No module named 'highway_env')" in err
    assert 'install it with: pip install "mo-gymnasium[highway]"' in err
    assert os.listdir(tmp_path) == []


def test_missing_extra_from_the_entry_point():
    assert preflight.missing_extra("mo-highway-v0", ImportError("anything")) == "highway"
    assert preflight.missing_extra("mo-lunar-lander-continuous-v3",
                                   gym.error.DependencyNotInstalled("Box2D is not installed")) == "box2d"
    assert preflight.missing_extra("mo-nothing-v0", ImportError("anything")) is None


# ------------------------------------------------------------------ an existing checkpoint
@pytest.fixture(scope="module")
def existing(tmp_path_factory):
    root = tmp_path_factory.mktemp("existing")
    assert main(["train", *TINY, "--steps", str(WARMUP), "--out", str(root / "first"),
                 "--checkpoint-dir", str(root / "ck")]) == 0
    return root


def test_existing_checkpoint_is_refused_without_resume_or_overwrite(existing, tmp_path, capsys):
    latest = existing / "ck" / "latest.pt"
    before = latest.read_bytes()
    err = fails(["train", *TINY, "--steps", str(WARMUP), "--out", str(tmp_path / "o"),
                 "--checkpoint-dir", str(existing / "ck")], capsys)
    step = torch.load(latest, weights_only=True)["progress"]["global_step"]  # real env steps of the warm-up
    assert "--checkpoint-dir" in err and f"already holds a checkpoint (env mo-hopper-2d-v4, step {step:,}, generation 0)" in err
    assert "--resume" in err and "--overwrite" in err
    assert latest.read_bytes() == before


def test_resume_of_another_env_is_refused_up_front(existing, tmp_path, capsys):
    argv = ["train", *TINY, "--steps", str(WARMUP), "--out", str(tmp_path / "o"), "--checkpoint-dir",
            str(existing / "ck"), "--resume"]
    argv[argv.index("mo-hopper-2d-v4")] = "mo-halfcheetah-v4"
    assert "was trained on mo-hopper-2d-v4, not --env mo-halfcheetah-v4" in fails(argv, capsys)


def test_resume_and_overwrite_exclude_each_other(existing, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", *TINY, "--steps", str(WARMUP), "--checkpoint-dir", str(existing / "ck"), "--resume", "--overwrite"])
    assert exc.value.code == 2 and "not allowed with argument" in capsys.readouterr().err


def test_overwrite_replaces_the_checkpoint(existing, tmp_path):
    import torch

    ck = tmp_path / "ck"
    ck.mkdir()
    (ck / "latest.pt").write_bytes((existing / "ck" / "latest.pt").read_bytes())
    assert main(["train", *TINY, "--seed", "1", "--steps", str(WARMUP), "--out", str(tmp_path / "o"),
                 "--checkpoint-dir", str(ck), "--overwrite"]) == 0
    assert torch.load(ck / "latest.pt", weights_only=True)["init_args"]["seed"] == 1
