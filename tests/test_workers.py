"""Parallel members (emos_plugin.workers): validation, task splitting, worker independence, same result for any
number of workers, the same training plan as the sequential run, resume across worker counts."""

import os
import socket

import numpy as np
import pytest
import torch

from emos_plugin import EMOS
from emos_plugin.normalization import NormalizerState, ObservationStats
from tests.conftest import tiny_budget
from emos_plugin.workers import (MemberWorker, ProcessPool, TrainTask, check_parallel, check_ray_address, eval_tasks,
                                 init_ray, merge_evaluations)

REF = np.array([-100.0, -100.0])


def _tiny(tiny_kwargs, **kw):
    """A tiny EMOS with per-member statistics, which parallel members need (unless ``kw`` says otherwise)."""
    return EMOS("mo-hopper-2d-v4", seed=3, **{**tiny_kwargs, "member_normalizers": True, **kw})


def _same_state(a, b):
    for x, y in zip(a.agents, b.agents):
        for (k, u), v in zip(x.networks.state_dict().items(), y.networks.state_dict().values()):
            assert torch.equal(u, v), k
    assert np.array_equal(a.evaluations, b.evaluations)
    assert np.array_equal(np.array(a.archive.evaluations), np.array(b.archive.evaluations))
    assert a.global_step == b.global_step and a.eval_steps == b.eval_steps and a.generation == b.generation
    assert [h.get("selected_all") for h in a.history] == [h.get("selected_all") for h in b.history]
    assert [c["slot"] for c in a.children] == [c["slot"] for c in b.children]


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


# ------------------------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("kwargs, needle", [
    (dict(workers=0), "workers must be an integer >= 1"),
    (dict(workers=-2), "workers must be an integer >= 1"),
    (dict(workers=1.5), "workers must be an integer >= 1"),
    (dict(workers=2, backend="threads"), "backend must be one of"),
    (dict(workers=2, backend="inline"), "backend 'inline' trains in this process"),
    (dict(workers=2, address="127.0.0.1:6379"), "address is the Ray cluster of backend 'ray'"),
    (dict(workers=2, member_normalizers=False), "needs member_normalizers=True"),
    (dict(workers=2, backend="ray", address="no-port-here"), "address must be 'host:port'"),
])
def test_bad_parallel_settings_are_refused_before_anything_is_built(tiny_kwargs, kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        _tiny(tiny_kwargs, **kwargs)


def test_the_default_shared_statistics_refuse_parallel_members(tiny_kwargs):
    with pytest.raises(ValueError, match="needs member_normalizers=True"):
        EMOS("mo-hopper-2d-v4", seed=3, workers=2, **tiny_kwargs)


def test_a_ray_address_that_does_not_answer_is_a_clear_error():
    port = _closed_port()
    with pytest.raises(ValueError, match=f"no Ray cluster answers at 127.0.0.1:{port}"):
        check_ray_address(f"127.0.0.1:{port}", timeout=2)
    with pytest.raises(ValueError, match="no Ray cluster answers"):
        check_ray_address(f"ray://127.0.0.1:{port}", timeout=2)
    check_ray_address(None)  # a local instance: nothing to check


def test_check_parallel_defaults():
    assert check_parallel(1, None, None, True) == "inline"
    assert check_parallel(1, None, None, False) == "inline"  # the thesis's shared statistics still train in-process
    assert check_parallel(3, None, None, True) == "process"
    assert check_parallel(1, "process", None, True) == "process"


# ------------------------------------------------------------------------------------------------ pure helpers
def test_eval_tasks_split_whole_members_and_merge_back():
    nets = [{"id": i} for i in range(5)]
    stats = [ObservationStats(np.full(2, i, float), np.ones(2)) for i in range(5)]
    parts = eval_tasks(nets, stats, 3, 2, 0.99, 7, True)
    assert [rows for rows, _ in parts] == [[0, 1, 2], [3, 4]]
    assert all(t.seed == 7 and t.num_episodes == 3 for _, t in parts)
    assert [t.obs_stats[0]["mean"][0] for _, t in parts] == [0.0, 3.0]
    parts = eval_tasks(nets[:1], stats[:1], 3, 4, 0.99, 7, True)  # fewer members than workers: one task
    assert [rows for rows, _ in parts] == [[0]]
    parts = eval_tasks(nets, stats, 2, 2, 0.99, 7, True)
    results = [(np.full((len(rows), 2, 2), float(rows[0])), np.full((len(rows), 2), 10 + rows[0])) for rows, _ in parts]
    returns, lengths = merge_evaluations(parts, results, 5, 2, 2)
    assert returns[:, 0, 0].tolist() == [0, 0, 0, 3, 3] and lengths[:, 1].tolist() == [10, 10, 10, 13, 13]


# ------------------------------------------------------------------------------------------------ workers
@pytest.mark.slow
def test_a_task_gives_the_same_state_in_this_process_and_in_a_worker_process(tiny_kwargs):
    agent = _tiny(tiny_kwargs, workers=2)
    spec = agent._worker_spec()
    a0 = agent.agents[1]
    task = TrainTask(1, a0.networks.state_dict(), a0.optimizer.state_dict(), a0.np_weights.copy(),
                     agent.normalizers[1].to_list(), [4, 9], 10)
    here = MemberWorker(spec).train(task)
    pool = ProcessPool(spec, 2)
    try:
        there = pool.map("train", [task, task])
    finally:
        pool.close()
    for other in there:
        assert all(torch.equal(here.network[k], other.network[k]) for k in here.network)
        assert here.steps == other.steps
        assert NormalizerState.from_list(here.normalizer).obs_stats().mean.tolist() == \
            NormalizerState.from_list(other.normalizer).obs_stats().mean.tolist()
    # two iterations of 2 envs x 128 vector steps: the real steps are those minus the autoreset steps
    assert 0 < here.steps <= 2 * agent.num_envs * agent.steps_per_iteration
    assert not all(torch.equal(here.network[k], v) for k, v in a0.networks.state_dict().items())  # it trained


@pytest.mark.slow
def test_workers_shuffle_minibatches_with_the_members_own_generators(tiny_kwargs):
    # one seeding regime for the minibatch order: each member's learner generator, carried by its task to the
    # worker and back, advances exactly as in process (and is checkpointed with the member)
    runs = []
    for workers in (1, 2):
        agent = _tiny(tiny_kwargs, workers=workers)
        agent.train(agent.warmup_steps_needed(), ref_point=REF)
        runs.append(agent)
    inline, pooled = runs
    assert inline.backend == "inline" and pooled.backend == "process"
    fresh = _tiny(tiny_kwargs)
    for here, there, start in zip(inline.agents, pooled.agents, fresh.agents):
        assert here.np_random.bit_generator.state == there.np_random.bit_generator.state
        assert here.np_random.bit_generator.state != start.np_random.bit_generator.state  # it was drawn from


@pytest.mark.slow
def test_same_seed_gives_the_same_run_with_one_or_two_worker_processes(tiny_kwargs):
    kw = dict(num_updates=2)
    one = _tiny(tiny_kwargs, backend="process", workers=1, **kw)
    one.train(tiny_budget(one, 3), ref_point=REF)
    two = _tiny(tiny_kwargs, workers=2, **kw)
    two.train(tiny_budget(two, 3), ref_point=REF)
    assert two.generation == 3
    _same_state(one, two)
    # one execution path and one seeding regime: the same run in this process (no pool)
    inline = _tiny(tiny_kwargs, **kw)
    inline.train(tiny_budget(inline, 3), ref_point=REF)
    assert inline.backend == "inline"
    _same_state(inline, two)


@pytest.mark.slow
def test_parallel_and_sequential_runs_follow_the_same_training_plan(tiny_kwargs, monkeypatch):
    plans = {}
    original = EMOS._train_round

    def recording(self, members, iterations, **kwargs):
        plans.setdefault(self.backend, []).append((list(members), int(iterations)))
        return original(self, members, iterations, **kwargs)

    monkeypatch.setattr(EMOS, "_train_round", recording)
    runs = {}
    for backend, workers in (("inline", 1), ("process", 2)):
        agent = _tiny(tiny_kwargs, workers=workers, backend=backend, num_updates=2)
        agent.train(tiny_budget(agent, 3), ref_point=REF)
        runs[backend] = agent
    seq, par = runs["inline"], runs["process"]
    warmup = [(list(range(seq.pop_size)), 1)] * seq.warmup_iterations
    assert plans["inline"][:seq.warmup_iterations] == plans["process"][:seq.warmup_iterations] == warmup
    # generations: as many members, as many iterations each (which members depends on the data each run saw)
    assert [(len(m), k) for m, k in plans["inline"]] == [(len(m), k) for m, k in plans["process"]]
    assert seq.train_iterations == par.train_iterations and seq.generation == par.generation == 3
    assert len(seq.children) == len(par.children) and len(seq.history) == len(par.history)
    vector_steps = seq.train_iterations * seq.num_envs * seq.steps_per_iteration
    for agent in (seq, par):  # real env steps: the vector steps less the autoreset steps (< 1 per 10 here)
        assert 0.9 * vector_steps < agent.global_step <= vector_steps
    assert seq.env_steps() == seq.global_step  # this process stepped its own envs
    assert par.env_steps() == 0  # the workers did


@pytest.mark.slow
def test_a_parallel_checkpoint_resumes_with_another_worker_count(tiny_kwargs, tmp_path):
    whole = _tiny(tiny_kwargs, workers=2)
    whole.train(tiny_budget(whole, 3), ref_point=REF)
    first = _tiny(tiny_kwargs, workers=2)
    first.train(tiny_budget(first, 3), ref_point=REF, checkpoint_dir=tmp_path, callback=lambda a: a.generation >= 1)
    assert first.generation == 1
    resumed = _tiny(tiny_kwargs, backend="process", workers=1)
    resumed.train(tiny_budget(resumed, 3), ref_point=REF, checkpoint_dir=tmp_path, resume=True)
    _same_state(whole, resumed)


@pytest.mark.slow
def test_a_local_ray_instance_runs_its_workers_at_the_drivers_niceness(monkeypatch):
    import ray

    monkeypatch.delenv("RAY_worker_niceness", raising=False)
    init_ray(num_cpus=1)
    try:
        assert ray.get(ray.remote(lambda: os.nice(0)).remote()) == os.nice(0)  # a lambda travels by value
    finally:
        ray.shutdown()


@pytest.mark.slow
def test_ray_actors_on_a_local_instance_give_the_process_pool_result(tiny_kwargs):
    runs = []
    for kw in (dict(backend="ray", workers=2), dict(backend="process", workers=2)):
        agent = _tiny(tiny_kwargs, **kw)
        agent.train(tiny_budget(agent, 2), ref_point=REF)
        runs.append(agent)
    assert runs[0].generation == 2
    _same_state(*runs)
