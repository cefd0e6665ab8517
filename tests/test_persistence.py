"""Checkpoints: save/load round trip, refusal of pickled objects, atomic writes, exact resume."""

import os
import pickle

import numpy as np
import pytest
import torch

from emos_plugin import EMOS
from emos_plugin import persistence as P
from emos_plugin.evaluation import evaluate_networks
from emos_plugin.inference import PopulationPolicy

KW = dict(seed=0, pop_size=3, num_envs=2, steps_per_iteration=64, warmup_iterations=2, evolutionary_iterations=1,
          num_minibatches=2, update_epochs=1, gamma=0.99, log=False, progress_bar=False, num_eval_episodes=2,
          child_finetune_iterations=0)
REF = np.array([-100.0, -100.0])


def budget(agent, generations):
    return agent.warmup_steps_needed() + generations * agent.num_envs * agent.steps_per_iteration


def params(agent):
    return [torch.cat([p.detach().flatten() for p in a.networks.parameters()]) for a in agent.agents]


@pytest.fixture(scope="module")
def trained():
    agent = EMOS("mo-hopper-2d-v4", **KW)
    agent.train(budget(agent, 2), ref_point=REF)
    return agent


@pytest.fixture(scope="module")
def saved(trained, tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "pop.pt"
    assert trained.save(path) == path
    return path


def test_round_trip_gives_identical_actions_and_evaluations(trained, saved):
    loaded = EMOS.load(saved)
    obs = np.random.default_rng(0).normal(size=(16, trained.observation_shape[0])) * 2
    for a, b in zip(trained.agents, loaded.agents):
        xa = torch.as_tensor(trained.obs_stats().transform(obs))
        xb = torch.as_tensor(loaded.obs_stats().transform(obs))
        assert torch.equal(a.networks.actor_mean(xa), b.networks.actor_mean(xb))
        assert torch.equal(a.networks.critic(xa), b.networks.critic(xb))
        assert np.array_equal(a.np_weights, b.np_weights) and a.global_step == b.global_step
        sa, sb = a.optimizer.state_dict(), b.optimizer.state_dict()
        assert all(torch.equal(sa["state"][k]["exp_avg"], sb["state"][k]["exp_avg"]) for k in sa["state"])
    for pa, pb in zip(trained.archive.individuals, loaded.archive.individuals):
        assert np.array_equal(pa.eval(obs[0]), pb.eval(obs[0])) and pa.member == pb.member and pa.gamma == pb.gamma
    assert np.array_equal(np.array(trained.archive.evaluations), np.array(loaded.archive.evaluations))
    for name in ("evaluations", "episode_returns", "fitness_values"):
        assert np.array_equal(getattr(trained, name), getattr(loaded, name)), name
    assert (loaded.global_step, loaded.generation, loaded.config) == (trained.global_step, trained.generation, trained.config)
    assert loaded.get_config() == trained.get_config() and loaded.history == trained.history
    assert trained.np_random.bit_generator.state == loaded.np_random.bit_generator.state
    # the same evaluation episodes give the same returns
    nets_a, nets_b = [a.networks for a in trained.agents], [b.networks for b in loaded.agents]
    ra = evaluate_networks(nets_a, trained.env_id, trained.obs_stats(), 2, trained.gamma, seed=5)
    rb = evaluate_networks(nets_b, loaded.env_id, loaded.obs_stats(), 2, loaded.gamma, seed=5)
    assert np.array_equal(ra, rb)


def test_checkpoint_holds_only_plain_values(saved):
    ckpt = torch.load(saved, weights_only=True)
    assert ckpt["format"] == P.CHECKPOINT_FORMAT and ckpt["versions"]["torch"] == torch.__version__
    assert ckpt["init_args"]["env_id"] == "mo-hopper-2d-v4" and ckpt["emos_config"]["pop_size"] == 3
    # the default vector stack holds one pooled set of moments (the per-env stack one per sub-env: test_vecenv)
    assert len(ckpt["env_statistics"]) == 1 and len(ckpt["env_statistics"][0]["reward"]) == 2
    assert {"numpy", "torch", "python"} <= set(ckpt["random"])


def test_population_policy_from_checkpoint_matches_live_population(trained, saved):
    obs = np.random.default_rng(1).normal(size=trained.observation_shape)
    for strategy, w in [("preference", (0.2, 0.8)), ("critic", (0.6, 0.4))]:
        live = PopulationPolicy(trained, strategy, weights=w)
        disk = PopulationPolicy(saved, strategy, weights=w)
        assert np.array_equal(live.eval(obs), disk.eval(obs)) and live.acting == disk.acting
        np.testing.assert_array_equal(live.population.values(obs), disk.population.values(obs))


class Payload:
    """Any class instance: unpickling it would import and run code."""


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_pickled_objects_are_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"format": P.CHECKPOINT_FORMAT, "x": Payload()}, path)
    with pytest.raises(P.UnsafeCheckpointError, match="refusing to load .* unpickle Python objects"):
        EMOS.load(path)
    raw = tmp_path / "raw.pkl"
    raw.write_bytes(pickle.dumps(Payload()))
    with pytest.raises(P.UnsafeCheckpointError):
        P.read_checkpoint(raw)


def test_other_files_are_rejected_clearly(tmp_path, saved):
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(P.CheckpointError, match="not an emos-plugin checkpoint"):
        P.read_checkpoint(tmp_path / "other.pt")
    torn = tmp_path / "torn.pt"
    torn.write_bytes(saved.read_bytes()[:5000])
    with pytest.raises(P.CheckpointError):
        P.read_checkpoint(torn)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        EMOS.load(tmp_path / "missing.pt")
    with pytest.raises(FileNotFoundError, match="without latest.pt"):
        P.read_checkpoint(tmp_path)


def test_atomic_write_keeps_previous_checkpoint_on_failure(tmp_path, trained, monkeypatch):
    path = tmp_path / "latest.pt"
    trained.save(path)
    before = path.read_bytes()

    def failing_save(obj, f):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(P.th, "save", failing_save)
    with pytest.raises(OSError, match="disk full"):
        trained.save(path)
    assert path.read_bytes() == before and os.listdir(tmp_path) == ["latest.pt"]


def test_resume_into_incompatible_run_fails(tmp_path, saved):
    other = EMOS("mo-hopper-2d-v4", **{**KW, "pop_size": 4})
    with pytest.raises(P.CheckpointError, match="pop_size=3 .run: 4."):
        other.train(budget(other, 1), ref_point=REF, resume=saved)
    with pytest.raises(ValueError, match="resume=True needs checkpoint_dir"):
        other.train(budget(other, 1), ref_point=REF, resume=True)
    with pytest.raises(ValueError, match="checkpoint_every must be an integer >= 1"):
        other.train(budget(other, 1), ref_point=REF, checkpoint_dir=tmp_path, checkpoint_every=0)


# ----------------------------------------------------------------- checkpoints written before env_stack was recorded
@pytest.fixture(scope="module")
def unrecorded_stack(tmp_path_factory):
    """A per-env run's checkpoint as written before env_stack and eval_horizon were recorded (entries removed)."""
    agent = EMOS("mo-hopper-2d-v4", **{**KW, "env_stack": "per-env"})
    path = tmp_path_factory.mktemp("old") / P.LATEST
    ckpt = P.read_checkpoint(agent.save(path))
    for key in ("env_stack", "eval_horizon"):
        del ckpt["emos_config"][key]
    P.save_checkpoint(ckpt, path)
    return path


def test_a_checkpoint_without_env_stack_loads_as_the_per_env_run_it_was(unrecorded_stack):
    loaded = EMOS.load(unrecorded_stack)  # not today's default stack (vector)
    assert loaded.config.env_stack == "per-env" and loaded.config.eval_horizon is None
    assert len(loaded.env.envs) == 2 and all(a.envs is loaded.env for a in loaded.agents)  # MOPPO's wrappers per sub-env


def test_resuming_it_on_another_stack_is_refused_naming_the_setting(unrecorded_stack):
    default = EMOS("mo-hopper-2d-v4", **KW)  # the default stack: vector
    for allowed in (False, True):  # 2 sub-envs' moments do not become one pooled set, even with changes allowed
        with pytest.raises(P.CheckpointError, match=r"trained on env_stack 'per-env', this run on 'vector' \(checkpoints "
                                                    r"without an env_stack entry.*cannot be allowed: resume it with "
                                                    r"env_stack='per-env' \(emos train --env-stack per-env\)"):
            default.train(budget(default, 1), ref_point=REF, resume=unrecorded_stack, resume_changes=allowed)
    assert default.global_step == 0
    same = EMOS("mo-hopper-2d-v4", **{**KW, "env_stack": "per-env", "eval_horizon": None})
    P.check_fits(same.state_dict(), P.read_checkpoint(unrecorded_stack))  # its own stack and settings: no change


def test_resuming_it_with_the_default_horizon_is_refused_naming_eval_horizon(unrecorded_stack):
    # read as full-length evaluations (None), it differs from today's default of 700 in value, not in kind
    horizon = EMOS("mo-hopper-2d-v4", **{**KW, "env_stack": "per-env"})
    with pytest.raises(P.CheckpointError, match=r"eval_horizon"):
        P.check_fits(horizon.state_dict(), P.read_checkpoint(unrecorded_stack))
    P.check_fits(horizon.state_dict(), P.read_checkpoint(unrecorded_stack), allow_changes=True)


class Crash(Exception):
    pass


@pytest.fixture(scope="module")
def uninterrupted():
    reference = EMOS("mo-hopper-2d-v4", **KW)
    reference.train(budget(reference, 3), ref_point=REF)
    return reference


@pytest.mark.parametrize("crash_at", [(0, 1), (1, 2)], ids=["mid-warm-up", "after-generation-1"])
def test_resume_after_crash_equals_uninterrupted_run(tmp_path, crash_at, uninterrupted):
    """(generation, warm-up iterations done) at the crash; the resumed run ends bit-identical."""
    reference = uninterrupted
    total = budget(reference, 3)

    def crash(agent):
        if (agent.generation, agent.warmup_done) == crash_at:
            raise Crash

    first = EMOS("mo-hopper-2d-v4", **KW)
    with pytest.raises(Crash):
        first.train(total, ref_point=REF, checkpoint_dir=tmp_path, callback=crash)
    ckpt = P.read_checkpoint(tmp_path)
    assert (ckpt["progress"]["generation"], ckpt["progress"]["warmup_done"]) == crash_at

    resumed = EMOS("mo-hopper-2d-v4", **KW)
    resumed.train(total, ref_point=REF, checkpoint_dir=tmp_path, resume=True)
    assert (resumed.global_step, resumed.generation) == (reference.global_step, reference.generation)
    assert reference.generation == 3 and reference.global_step <= total  # real env steps: within the budget
    assert all(torch.equal(a, b) for a, b in zip(params(reference), params(resumed)))
    assert np.array_equal(reference.evaluations, resumed.evaluations)
    assert np.array_equal(np.array(reference.archive.evaluations), np.array(resumed.archive.evaluations))
    assert [h["global_step"] for h in resumed.history] == [h["global_step"] for h in reference.history]
    final = P.read_checkpoint(tmp_path)  # the final checkpoint is the finished run
    assert final["progress"]["global_step"] == reference.global_step and final["progress"]["generation"] == 3


def test_checkpoints_are_written_and_checked_from_payloads_alone(tmp_path, trained, saved):
    # persistence is given payloads (EMOS.state_dict()), never the run: write, read and fit checks on dicts
    ckpt = P.read_checkpoint(saved)
    again = P.read_checkpoint(P.save_checkpoint(ckpt, tmp_path / "copy.pt"))
    assert again["progress"] == ckpt["progress"] and again["init_args"] == ckpt["init_args"]
    reference = trained.state_dict()
    P.check_fits(reference, again)  # the run's own payload fits
    other_seed = dict(again, init_args={**again["init_args"], "seed": 99})
    with pytest.raises(P.CheckpointError, match="seed 99 -> 0"):
        P.check_fits(reference, other_seed)
    P.check_fits(reference, other_seed, allow_changes=True)  # an explicit change is allowed (and logged)
    smaller = dict(again, members=again["members"][:2], init_args={**again["init_args"], "pop_size": 2})
    with pytest.raises(P.CheckpointError, match="pop_size=2 .run: 3."):
        P.check_fits(reference, smaller)


def test_a_checkpoint_without_finetune_updates_statistics_loads_and_resumes_as_true(tmp_path, saved):
    # files written before the field existed ran with the fine-tune updating the statistics (True)
    ckpt = P.read_checkpoint(saved)
    assert ckpt["emos_config"]["finetune_updates_statistics"] is False  # today's default
    del ckpt["emos_config"]["finetune_updates_statistics"]
    older = P.save_checkpoint(ckpt, tmp_path / "older.pt")
    loaded = EMOS.load(older)
    assert loaded.config.finetune_updates_statistics is True
    assert loaded.global_step > 0 and np.array_equal(loaded.evaluations, P._np(ckpt["evaluations"]))
    assert P.run_differences(P.read_checkpoint(older), {}, loaded.config.to_dict(), loaded.preset) == []
    # resuming it: a run with the option on fits; today's default (off) is a different run, refused naming the field
    lean = EMOS("mo-hopper-2d-v4", **KW)
    with pytest.raises(P.CheckpointError, match=r"emos_config\.finetune_updates_statistics True -> False"):
        lean.train(budget(lean, 3), ref_point=REF, resume=older)
    assert lean.global_step == 0
    same = EMOS("mo-hopper-2d-v4", **{**KW, "finetune_updates_statistics": True})
    same.load_state_dict(P.read_checkpoint(older))  # the structure and settings checks of a resume
    assert same.global_step == loaded.global_step and same.config.finetune_updates_statistics is True
