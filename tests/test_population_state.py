"""A member's normalizer state is one thing wherever it is read: the trained EMOS, its checkpoint, inference.

With shared statistics (the default and the thesis's) a member's normalizer is the training env's,
so a checkpoint's population gives the values, observation transforms and reward scales of the EMOS
it was saved from.
"""

import numpy as np
import pytest

from emos_plugin import EMOS
from emos_plugin import persistence
from emos_plugin.inference import Population
from emos_plugin.normalization import NormalizerState

REF = np.array([-100.0, -100.0])
SMALL = dict(pop_size=3, num_envs=2, steps_per_iteration=64, warmup_iterations=2, evolutionary_iterations=1,
             num_minibatches=2, update_epochs=1, num_eval_episodes=2, log=False, progress_bar=False)


@pytest.fixture(scope="module", params=[False, True], ids=["shared", "member"])
def saved(request, tmp_path_factory):
    agent = EMOS("mo-hopper-2d-v4", seed=2, member_normalizers=request.param, **SMALL)
    agent.train(agent.warmup_steps_needed() + 2 * 128, ref_point=REF)
    path = agent.save(tmp_path_factory.mktemp("ckpt") / "run.pt")
    return agent, path


def test_checkpoint_population_gives_the_trained_populations_critic_values(saved):
    agent, path = saved
    live, loaded = Population.from_emos(agent, "population"), Population.from_checkpoint(path, "population")
    obs = np.random.default_rng(0).normal(size=(3,) + agent.observation_shape)
    for o in obs:
        np.testing.assert_allclose(loaded.values(o), live.values(o), rtol=1e-6, atol=1e-9)
    for a, b in zip(live.members, loaded.members):
        np.testing.assert_allclose(b.reward_scale, a.reward_scale, rtol=1e-12)
        np.testing.assert_allclose(b.observe(obs[0]), a.observe(obs[0]))


def test_shared_members_normalizers_are_the_training_envs(saved):
    agent, path = saved
    env = NormalizerState.capture(agent.env)
    ckpt = persistence.read_checkpoint(path)
    from_file = persistence.member_normalizer_states(ckpt)
    for i in range(agent.pop_size):
        mine = agent.member_normalizer(i)
        assert np.allclose(from_file[i].reward_scale(), mine.reward_scale())
        assert np.allclose(agent.normalizers[i].reward_scale(), mine.reward_scale())
        if not agent.config.member_normalizers:
            # the trained moments, not the fresh env's (count > the fresh env's 1e-4 after the warm-up)
            assert np.allclose(mine.reward_scale(), env.reward_scale())
            assert mine.envs[0]["obs_count"] > 100
            saved_member = NormalizerState.from_list(ckpt["members"][i]["normalization"])
            assert np.allclose(saved_member.reward_scale(), env.reward_scale())


def test_only_own_normalizers_take_writes(saved):
    agent, _ = saved
    member = agent.members[0]
    before = member.normalizer
    fresh = EMOS("mo-hopper-2d-v4", seed=2, **SMALL).member_normalizer(0)
    assert not np.allclose(fresh.reward_scale(), before.reward_scale())
    if agent.config.member_normalizers:
        member.normalizer = fresh
        try:
            assert agent.member_normalizer(0) is fresh and agent.normalizers[0] is fresh  # a member's own moments
        finally:
            member.normalizer = before
    else:  # a view of the env: a write is refused, the member keeps the trained statistics
        with pytest.raises(ValueError, match="shared normalizer statistics"):
            member.normalizer = fresh
        np.testing.assert_allclose(agent.member_normalizer(0).reward_scale(), before.reward_scale())
        np.testing.assert_allclose(agent.normalizers[0].reward_scale(), before.reward_scale())


def test_population_arrays_are_read_only_stacks_of_the_members(saved):
    agent, _ = saved
    assert np.array_equal(agent.evaluations, np.stack([m.evaluation for m in agent.members]))
    assert np.array_equal(agent.roots, [m.root for m in agent.members])
    with pytest.raises(ValueError):  # an in-place write would be lost: refused
        agent.evaluations[0] = 1.0
    saved_evals = agent.evaluations.copy()
    try:
        agent.evaluations = saved_evals + 1.0  # a whole assignment writes every member's row
        assert np.array_equal(agent.members[1].evaluation, saved_evals[1] + 1.0)
    finally:
        agent.evaluations = saved_evals
    with pytest.raises(AttributeError, match="read-only"):
        agent.agents = []
