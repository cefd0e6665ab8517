"""finetune_updates_statistics=False: the children's fine-tune trains with the normalizer moments frozen, so only the
children are evaluated after it (inline, on a worker, on both env stacks; flags undone, also after an exception)."""

import numpy as np
import pytest
import torch

from emos_plugin import EMOS
from emos_plugin.config import EMOSConfig
from emos_plugin.normalization import NormalizerState, frozen_statistics, normalizer_wrappers
from emos_plugin.workers import MemberWorker, ProcessPool

REF = np.array([-100.0, -100.0])
SMALL = dict(num_envs=2, steps_per_iteration=64, warmup_iterations=1, evolutionary_iterations=1,
             num_minibatches=2, update_epochs=1, num_eval_episodes=2, log=False, progress_bar=False)
STACKS = ["per-env", "vector"]


def _warmed(env_id="mo-hopper-2d-v4", seed=0, **kw):
    """An agent after its warm-up and first evaluation, ready for a generation by hand."""
    agent = EMOS(env_id, seed=seed, **{**SMALL, **kw})
    agent.train(agent.warmup_steps_needed(), ref_point=REF)
    agent.total_timesteps = agent.global_step + 10**6
    return agent


def _same_state(a: NormalizerState, b: NormalizerState) -> bool:
    """Every moment (and running discounted return) of ``a`` equals ``b``'s exactly."""
    if len(a.envs) != len(b.envs):
        return False
    for x, y in zip(a.envs, b.envs):
        if not (np.array_equal(x["obs_mean"], y["obs_mean"]) and np.array_equal(x["obs_var"], y["obs_var"])
                and x["obs_count"] == y["obs_count"]):
            return False
        for r, s in zip(x["reward"], y["reward"]):
            if not (np.array_equal(r["mean"], s["mean"]) and np.array_equal(r["var"], s["var"])
                    and r["count"] == s["count"] and np.array_equal(r["discounted_reward"], s["discounted_reward"])):
                return False
    return True


def _recording_evaluations(agent) -> list:
    """Record the member lists of every ``evaluate_members`` call of ``agent`` (None: all members)."""
    calls, real = [], agent.evaluate_members

    def recording(members=None):
        calls.append(None if members is None else [int(i) for i in members])
        return real(members)
    agent.evaluate_members = recording
    return calls


def _params(agent):
    return [torch.nn.utils.parameters_to_vector(a.networks.parameters()).detach().clone() for a in agent.agents]


# ------------------------------------------------------------------------------------------------ validation
@pytest.mark.parametrize("value", ["no", 0, 1, None])
def test_a_non_bool_is_refused_naming_the_field(value):
    with pytest.raises(ValueError, match="finetune_updates_statistics must be True or False"):
        EMOSConfig(finetune_updates_statistics=value)


def test_the_default_freezes_the_statistics_through_the_fine_tune_and_the_thesis_preset_does_not():
    from emos_plugin.config import PRESETS

    assert EMOSConfig().finetune_updates_statistics is False
    assert EMOSConfig(**PRESETS["thesis"]).finetune_updates_statistics is True


# ------------------------------------------------------------------------------------------------ the env layer
@pytest.mark.parametrize("stack", STACKS)
def test_frozen_statistics_keep_the_moments_and_undo_the_flags_also_after_an_exception(stack):
    agent = EMOS("mo-hopper-2d-v4", seed=1, env_stack=stack, **SMALL)
    wrappers = normalizer_wrappers(agent.env)
    assert len(wrappers) == (2 if stack == "vector" else agent.num_envs * (1 + agent.reward_dim))
    before = NormalizerState.capture(agent.env)
    actions = np.zeros((agent.num_envs,) + agent.action_space.shape, dtype=np.float32)

    class Boom(Exception):
        pass

    with pytest.raises(Boom):
        with frozen_statistics(agent.env) as entry:
            assert _same_state(entry, before)
            assert all(w.update_running_mean is False for w in wrappers)
            agent.env.reset(seed=5)
            for _ in range(20):
                agent.env.step(actions)
            raise Boom
    assert all(w.update_running_mean is True for w in wrappers)
    assert _same_state(NormalizerState.capture(agent.env), before)
    for _ in range(5):  # unfrozen, the same steps move the moments: the check above can fail
        agent.env.step(actions)
    assert not _same_state(NormalizerState.capture(agent.env), before)


# ------------------------------------------------------------------------------------------------ inline
@pytest.mark.slow
@pytest.mark.parametrize("stack", STACKS)
def test_the_fine_tune_leaves_the_shared_moments_as_they_were(stack):
    agent = _warmed(seed=21, env_stack=stack, finetune_updates_statistics=False)
    before, params, step = NormalizerState.capture(agent.env), _params(agent), agent.global_step
    seen = []  # the flags while a child trains: frozen
    for a in agent.agents:
        real = a.train
        a.train = lambda *args, _real=real: (seen.append([w.update_running_mean for w in
                                                          normalizer_wrappers(agent.env)]), _real(*args))[1]
    extra = agent._evolution_phase(np.array([0]), agent.num_envs * agent.steps_per_iteration)
    child = extra["replaced"]
    assert agent.global_step > step and not torch.equal(_params(agent)[child], params[child])  # the child trained
    assert seen and all(flag is False for flags in seen for flag in flags)
    assert all(w.update_running_mean is True for w in normalizer_wrappers(agent.env))
    assert _same_state(NormalizerState.capture(agent.env), before)
    assert all(_same_state(n, before) for n in agent.normalizers)  # the members' views of the shared statistics
    moving = _warmed(seed=21, env_stack=stack, finetune_updates_statistics=True)  # the option on: the fine-tune moves them
    before = NormalizerState.capture(moving.env)
    moving._evolution_phase(np.array([0]), moving.num_envs * moving.steps_per_iteration)
    assert not _same_state(NormalizerState.capture(moving.env), before)


@pytest.mark.parametrize("stack", STACKS)
def test_an_exception_inside_the_fine_tune_leaves_the_flags_and_moments_as_before(stack):
    agent = _warmed(seed=22, env_stack=stack, finetune_updates_statistics=False)
    before = NormalizerState.capture(agent.env)

    class Crash(Exception):
        pass

    def crash(*args):
        for _ in range(10):  # a partial rollout, frozen, then the crash
            agent.env.step(np.zeros((agent.num_envs,) + agent.action_space.shape, dtype=np.float32))
        assert all(w.update_running_mean is False for w in normalizer_wrappers(agent.env))
        raise Crash
    for a in agent.agents:
        a.train = crash
    with pytest.raises(Crash):
        agent._evolution_phase(np.array([0]), agent.num_envs * agent.steps_per_iteration)
    assert all(w.update_running_mean is True for w in normalizer_wrappers(agent.env))
    assert _same_state(NormalizerState.capture(agent.env), before)


# ------------------------------------------------------------------------------------------------ evaluations
@pytest.mark.parametrize("frozen", [True, False])
def test_after_the_fine_tune_only_the_children_are_evaluated(frozen):
    # halfcheetah's episodes never end before the horizon: each evaluated member costs exactly E x H steps
    H = 12
    agent = _warmed("mo-halfcheetah-v4", seed=23, eval_horizon=H, finetune_updates_statistics=not frozen)
    E, P = agent.config.num_eval_episodes, agent.pop_size
    calls, steps, before = _recording_evaluations(agent), agent.eval_steps, agent.evaluations.copy()
    extra = agent._evolution_phase(np.array([0]), agent.num_envs * agent.steps_per_iteration)
    child = extra["replaced"]
    if frozen:
        assert calls == [[child]] and agent.eval_steps - steps == 1 * E * H
        others = [i for i in range(P) if i != child]
        assert np.array_equal(agent.evaluations[others], before[others])  # their evaluations stand
    else:
        assert calls == [None] and agent.eval_steps - steps == P * E * H


@pytest.mark.slow
@pytest.mark.parametrize("frozen", [True, False])
def test_a_whole_run_counts_the_evaluation_steps_of_its_schedule(frozen):
    # the real counters of a short run against the schedule: an evaluation of all P members before and after the
    # warm-up; per generation one after the update, then the child alone (frozen) or all P again
    H, G = 10, 3
    agent = EMOS("mo-halfcheetah-v4", seed=24, eval_horizon=H, finetune_updates_statistics=not frozen, **SMALL)
    E, P = agent.config.num_eval_episodes, agent.pop_size
    batch = agent.num_envs * agent.steps_per_iteration
    calls = _recording_evaluations(agent)
    agent.train(agent.warmup_steps_needed() + G * 2 * batch, ref_point=REF)  # a generation: 1 update + 1 fine-tune
    assert agent.generation == G and all(c["finetune_iterations"] == 1 for c in agent.children)
    assert calls[:2] == [None, None]
    after_finetune = [[c["slot"]] for c in agent.children] if frozen else [None] * G
    assert calls[2:] == [x for pair in zip([None] * G, after_finetune) for x in pair]
    per_generation = P * E * H + (E * H if frozen else P * E * H)
    assert agent.eval_steps == 2 * P * E * H + G * per_generation


@pytest.mark.slow
def test_a_restored_member_keeps_its_evaluation_when_the_statistics_were_frozen():
    agent = _warmed(seed=20, child_acceptance="hypervolume", finetune_updates_statistics=False)
    agent.fitness_values = np.array([3.0, 2.0, 1.0, 0.0])  # member 3 the weakest: the child's slot
    agent.members[3].evaluation = np.array([1e4, 1e4])  # dominates every real policy: the child is rejected
    calls = _recording_evaluations(agent)
    extra = agent._evolution_phase(np.array([0]), agent.num_envs * agent.steps_per_iteration)
    assert extra["replaced"] == 3 and extra["child_accepted"] == 0
    assert calls == [[3]]  # the child only; the restored member is not re-evaluated
    assert np.array_equal(agent.evaluations[3], [1e4, 1e4])


# ------------------------------------------------------------------------------------------------ workers
def _own_agent(**kw):
    """Parallel members need each member's own statistics (check_parallel): the worker path of a frozen task."""
    return EMOS("mo-hopper-2d-v4", seed=3, member_normalizers=True, workers=2, **{**SMALL, **kw})


@pytest.mark.parametrize("stack", STACKS)
def test_a_frozen_task_returns_the_normalizer_it_was_given(stack):
    agent = _own_agent(env_stack=stack)
    worker = MemberWorker(agent._worker_spec())
    task = agent.members[1].train_task([0, 1], 10, 0, 0.0, update_statistics=False)
    given = NormalizerState.from_list(task.normalizer)
    result = worker.train(task)
    assert result.steps > 0 and not all(torch.equal(result.network[k], v) for k, v in task.network.items())
    assert _same_state(NormalizerState.from_list(result.normalizer), given)
    assert all(w.update_running_mean is True for w in normalizer_wrappers(worker.env))
    moving = worker.train(agent.members[1].train_task([0, 1], 10, 0, 0.0))  # the same task, not frozen
    assert not _same_state(NormalizerState.from_list(moving.normalizer), given)


@pytest.mark.slow
def test_a_frozen_round_on_the_pool_keeps_every_members_moments():
    agent = _own_agent()
    agent.total_timesteps, agent.start_time = 10**6, 0.0
    before, params = [n.copy() for n in agent.normalizers], _params(agent)
    agent._pool = ProcessPool(agent._worker_spec(), 2)
    try:
        agent._train_round([1, 2], 1, update_statistics=False)
        assert all(_same_state(n, b) for n, b in zip(agent.normalizers, before))
        after = _params(agent)
        assert all(not torch.equal(after[i], params[i]) for i in (1, 2)) and agent.global_step > 0
        agent._train_round([1], 1)  # a round that updates them moves member 1's own moments
        assert not _same_state(agent.normalizers[1], before[1]) and _same_state(agent.normalizers[2], before[2])
    finally:
        agent._pool.close()
        agent._pool = None
