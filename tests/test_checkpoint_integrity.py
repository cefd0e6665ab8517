"""Checkpoints are sealed: damaged, hand-edited or foreign files are refused with one line, never re-saved."""

import copy
import logging
import os
import re
import shutil
import struct
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch

from emos_plugin import EMOS
from emos_plugin import persistence as P

# morl-baselines' learner whatever the env's LEARNER_PRESETS entry, so the network shapes below are its 64x64
KW = dict(seed=0, pop_size=3, num_envs=2, steps_per_iteration=64, warmup_iterations=1, evolutionary_iterations=1,
          num_minibatches=2, update_epochs=1, gamma=0.99, log=False, progress_bar=False, num_eval_episodes=1,
          learner="morl-baselines")
REF = np.array([-100.0, -100.0])


def warmup(agent):
    return agent.warmup_steps_needed()


@pytest.fixture(scope="module")
def ckpt_dir(tmp_path_factory):
    """A folder with the latest.pt of a tiny finished warm-up."""
    folder = tmp_path_factory.mktemp("sealed")
    agent = EMOS("mo-hopper-2d-v4", **KW)
    agent.train(warmup(agent), ref_point=REF, checkpoint_dir=folder)
    return folder


@pytest.fixture
def copy_of(ckpt_dir, tmp_path):
    """A private copy of the sealed checkpoint (folder with latest.pt)."""
    folder = tmp_path / "ckpt"
    folder.mkdir()
    shutil.copy(ckpt_dir / P.LATEST, folder / P.LATEST)
    return folder


def flip_tensor_bytes(path, nbytes=4096):
    """XOR ``nbytes`` bytes inside the largest tensor record of a torch zip file (the data, not the pickle)."""
    with zipfile.ZipFile(path) as z:
        rec = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    with open(path, "r+b") as f:
        f.seek(rec.header_offset + 26)
        name_len, extra_len = struct.unpack("<HH", f.read(4))
        start = rec.header_offset + 30 + name_len + extra_len
        f.seek(start)
        data = f.read(min(nbytes, rec.file_size))
        f.seek(start)
        f.write(bytes(b ^ 0x5A for b in data))


def raw(path):
    return torch.load(path, map_location="cpu", weights_only=True)


def test_checkpoint_carries_a_seal_that_verifies(ckpt_dir):
    ckpt = raw(ckpt_dir / P.LATEST)
    seal = ckpt["seal"]
    assert seal["schema_version"] == P.SEAL_VERSION and seal["algorithm"] == "sha256" and len(seal["digest"]) == 64
    assert "members[0]" in seal["parts"] and "init_args.env_id" in seal["parts"]
    payload = P.read_checkpoint(ckpt_dir)
    assert "seal" not in payload and 0 < payload["progress"]["global_step"] <= 3 * 2 * 64  # real env steps


def test_flipped_tensor_bytes_are_detected_and_never_resaved(copy_of):
    path = copy_of / P.LATEST
    flip_tensor_bytes(path)
    damaged = path.read_bytes()
    raw(path)  # torch itself loads the damaged file without complaint
    with pytest.raises(P.CheckpointError, match=r"is damaged: the contents of members\[\d\]") as err:
        P.read_checkpoint(path)
    assert "\n" not in str(err.value)
    agent = EMOS("mo-hopper-2d-v4", **KW)
    with pytest.raises(P.CheckpointError, match="is damaged"):
        agent.train(warmup(agent) + 2 * 64, ref_point=REF, checkpoint_dir=copy_of, resume=True)
    assert path.read_bytes() == damaged and agent.global_step == 0  # nothing trained, the file not re-saved
    with pytest.raises(P.CheckpointError, match="is damaged"):
        EMOS.load(path)


def test_random_bytes_are_reported_as_damaged_not_as_unsafe(tmp_path):
    path = tmp_path / "latest.pt"
    path.write_bytes(np.random.default_rng(0).bytes(50_000))
    with pytest.raises(P.CheckpointError, match="not an emos-plugin checkpoint, or it is damaged") as err:
        P.read_checkpoint(path)
    assert not isinstance(err.value, P.UnsafeCheckpointError) and "unpickle" not in str(err.value)


def test_truncated_and_pickle_damaged_files_are_one_line(copy_of, tmp_path):
    path = copy_of / P.LATEST
    data = path.read_bytes()
    torn = tmp_path / "torn.pt"
    torn.write_bytes(data[: len(data) // 2])
    with pytest.raises(P.CheckpointError, match="damaged") as err:
        P.read_checkpoint(torn)
    assert "\n" not in str(err.value) and not isinstance(err.value, P.UnsafeCheckpointError)


def test_edited_payload_fails_the_digest_naming_the_key(copy_of):
    path = copy_of / P.LATEST
    ckpt = raw(path)
    ckpt["evaluations"] = ckpt["evaluations"] + 1.0
    del ckpt["fitness_values"]
    torch.save(ckpt, path)
    with pytest.raises(P.CheckpointError, match=r"the contents of evaluations, fitness_values \(missing\) differ"):
        P.read_checkpoint(path)


def resealed(path, edit):
    """Rewrite a checkpoint after ``edit(payload)`` with a valid seal (a hand-made or foreign file)."""
    payload = P.read_checkpoint(path)
    edit(payload)
    torch.save(P.seal(payload), path)


@pytest.mark.parametrize("edit, message", [
    (lambda c: c.pop("evaluations"), r"checkpoint key evaluations is missing"),
    (lambda c: c["members"][1]["network"].pop("critic.0.weight"), r"checkpoint key members\[1\]\.network\.critic\.0\.weight is missing"),
    (lambda c: c["members"][0]["network"].__setitem__("actor_mean.0.weight", torch.zeros(7, 3)),
     r"checkpoint key members\[0\]\.network\.actor_mean\.0\.weight: expected a tensor of shape \(64, 11\) "
     r"\(torch.float32\), found a tensor of shape \(7, 3\)"),
    (lambda c: c["env_statistics"].pop(), r"checkpoint key env_statistics: expected 1 entries, found 0"),
    (lambda c: c["archive"][-1]["network"].__setitem__("critic.2.bias", torch.zeros(5)),
     r"checkpoint key archive\[\d+\]\.network\.critic\.2\.bias: expected a tensor of shape \(64,\)"),
    (lambda c: c["env_statistics"][0].__setitem__("obs_mean", [0.0] * 11),
     r"checkpoint key env_statistics\[0\]\.obs_mean: expected a tensor of shape \(11,\) \(torch.float64\), found a list"),
    (lambda c: c["progress"].__setitem__("global_step", "many"),
     r"checkpoint key progress\.global_step: expected a number, found a string"),
])
def test_missing_keys_and_wrong_shapes_are_one_line_naming_the_key(copy_of, edit, message):
    resealed(copy_of / P.LATEST, edit)
    with pytest.raises(P.CheckpointError, match=message) as err:
        EMOS.load(copy_of)
    assert "\n" not in str(err.value)
    agent = EMOS("mo-hopper-2d-v4", **KW)
    with pytest.raises(P.CheckpointError, match=message):
        agent.train(warmup(agent) + 2 * 64, ref_point=REF, checkpoint_dir=copy_of, resume=True)
    assert agent.global_step == 0


def test_missing_init_args_is_one_line(copy_of):
    resealed(copy_of / P.LATEST, lambda c: c.pop("init_args"))
    with pytest.raises(P.CheckpointError, match="checkpoint key init_args is missing"):
        EMOS.load(copy_of)


def test_structure_check_is_generic():
    ref = {"a": torch.zeros(2, 3), "b": [1, 2], "c": {"d": None}, "e": []}
    P.check_structure(ref, {"a": torch.ones(2, 3), "b": [3, 4.5], "c": {"d": [1]}, "e": [1, 2, 3], "extra": 1})
    with pytest.raises(P.CheckpointError, match=r"checkpoint key b\[1\]: expected a number, found a string"):
        P.check_structure(ref, {"a": torch.ones(2, 3), "b": [3, "x"], "c": {"d": 1}, "e": []})
    with pytest.raises(P.CheckpointError, match="checkpoint key c is missing"):
        P.check_structure(ref, {"a": torch.ones(2, 3), "b": [3, 4], "e": []})
    P.check_structure(ref, {"a": torch.ones(2, 3), "b": [3, 4], "e": []}, allow_missing=True)  # an older format
    with pytest.raises(P.CheckpointError, match=r"expected a tensor of shape \(2, 3\) \(torch.float32\), found a "
                                                r"tensor of shape \(2, 3\) \(torch.float64\)"):
        P.check_structure(ref, {"a": torch.ones(2, 3, dtype=torch.float64), "b": [1, 2], "c": {"d": 1}, "e": []})


def test_unsealed_checkpoint_loads_only_with_the_explicit_flag(copy_of, caplog):
    """A file without its seal (older, or the seal removed and values edited) is refused unless allow_unsealed."""
    path = copy_of / P.LATEST
    ckpt = raw(path)
    del ckpt["seal"]
    ckpt["evaluations"] = ckpt["evaluations"] + 1.0  # an edit the missing seal cannot reveal
    torch.save(ckpt, path)
    with pytest.raises(P.CheckpointError, match=r"has no seal \(digest\).*not loaded.*allow_unsealed=True"):
        EMOS.load(path)
    agent = EMOS("mo-hopper-2d-v4", **KW)
    with pytest.raises(P.CheckpointError, match="has no seal"):
        agent.train(warmup(agent) + 128, ref_point=REF, checkpoint_dir=copy_of, resume=True)
    assert agent.global_step == 0
    with caplog.at_level(logging.WARNING, logger="emos_plugin.persistence"):
        loaded = EMOS.load(path, allow_unsealed=True)
    assert loaded.global_step == ckpt["progress"]["global_step"] > 0
    assert "has no digest" in caplog.text
    assert "unreadable" not in P.describe_checkpoint(path)  # still described in messages


@pytest.mark.parametrize("change, needle", [
    ({"seed": 1}, r"seed 0 -> 1"),
    # (on the checkpoint's stack: the thesis preset's own, per-env, cannot continue it: test_persistence)
    ({"preset": "thesis", "env_stack": "vector"},
     r"preset 'default' -> 'thesis'.*emos_config\.child_finetune_iterations 1 -> 0"),
    ({"member_normalizers": True}, r"emos_config\.member_normalizers False -> True"),
    ({"gamma": 0.9}, r"gamma 0\.99 -> 0\.9"),
])
def test_resume_refuses_a_different_run_unless_the_change_is_allowed(copy_of, caplog, change, needle):
    agent = EMOS("mo-hopper-2d-v4", **{**KW, **change})
    total = warmup(agent) + 2 * 128
    with pytest.raises(P.CheckpointError, match=rf"checkpoint is of a different run \(checkpoint -> this run: .*"
                                                rf"{needle}.*\); refused.*resume_changes=True.*--allow-config-change"):
        agent.train(total, ref_point=REF, checkpoint_dir=copy_of, resume=True)
    assert agent.global_step == 0 and agent.generation == 0  # nothing restored, nothing trained
    before = (copy_of / P.LATEST).read_bytes()
    agent = EMOS("mo-hopper-2d-v4", **{**KW, **change})

    class Restored(Exception):
        pass

    def stop(*args, **kwargs):  # the first step after the restore: stop there
        raise Restored
    agent.evaluate_members = stop
    with caplog.at_level(logging.WARNING, logger="emos_plugin.persistence"):
        with pytest.raises(Restored):
            agent.train(total, ref_point=REF, checkpoint_dir=copy_of, resume=True, resume_changes=True)
    assert agent.warmup_done == 1 and agent.global_step > 0
    assert "resuming with changed settings (checkpoint -> this run)" in caplog.text
    assert re.search(needle, caplog.text)
    assert (copy_of / P.LATEST).read_bytes() == before


def dead_pid():
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_stale_temporary_files_are_removed_by_the_next_write(copy_of):
    path = copy_of / P.LATEST
    stale = [copy_of / f".latest.pt.{dead_pid()}.tmp", copy_of / f".latest.pt.{os.getpid()}.tmp"]
    for s in stale:
        s.write_bytes(b"")  # what a kill during torch.save leaves behind
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        live = copy_of / f".latest.pt.{sleeper.pid}.tmp"  # a write in progress in another live process
        live.write_bytes(b"x")
        other = copy_of / ".other.pt.1.tmp"
        other.write_bytes(b"")
        EMOS.load(path).save(path)
        assert not any(s.exists() for s in stale)
        assert live.exists() and other.exists()
    finally:
        sleeper.kill()
        sleeper.wait()
    P.read_checkpoint(path)


def test_stale_temporary_files_are_removed_on_resume(tmp_path):
    """A kill during the very first checkpoint write leaves only a temporary file; resume removes it."""
    stale = tmp_path / f".latest.pt.{dead_pid()}.tmp"
    stale.write_bytes(b"")
    agent = EMOS("mo-hopper-2d-v4", **KW)
    assert P.checkpoint_to_resume(True, tmp_path) is None  # nothing to resume from: a fresh run
    assert not stale.exists()


def test_library_warns_before_replacing_a_checkpoint(copy_of, caplog):
    agent = EMOS("mo-hopper-2d-v4", **KW)
    with caplog.at_level(logging.WARNING, logger="emos_plugin.persistence"):
        assert P.checkpoint_to_resume(False, copy_of) is None
    step = P.read_checkpoint(copy_of)["progress"]["global_step"]
    assert "will be replaced by this new run" in caplog.text and f"step {step:,}, generation 0" in caplog.text


def test_seal_verifies_a_copy_and_detects_any_changed_value():
    payload = {"format": P.CHECKPOINT_FORMAT, "a": torch.arange(4.0), "b": [1, {"c": (2.5, None, True)}]}
    sealed = P.seal(payload)
    assert set(P.verify_seal(copy.deepcopy(sealed))) == {"format", "a", "b"}
    changed = copy.deepcopy(sealed)
    changed["b"][1]["c"] = (2.5, None, False)
    with pytest.raises(P.CheckpointError, match=r"the contents of b\[1\] differ"):
        P.verify_seal(changed)
