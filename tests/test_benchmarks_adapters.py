"""Tests that pin the protocol for every adapter: recorded fronts re-roll, frozen statistics, real step counts."""

import numpy as np
import pytest
import torch

import benchmarks.adapters
import benchmarks.runner
from benchmarks.protocol import EnvPool, eval_weights, pareto_front
from benchmarks.runner import run_one
from emos_plugin.evaluation import act, evaluate_networks, training_obs_stats

from benchmark_helpers import ENV, StepLedger, sequential_returns, task

ALGOS = ("emos", "pgmorl", "pgmorl-frozen", "capql", "gpi-ls", "morld")
STEPS = 730  # divides none of the algorithms' batches, iterations or exchanges
EVALUATES = {"emos", "pgmorl", "pgmorl-frozen", "gpi-ls", "morld"}  # algorithms with evaluations of their own


def _mlp_policy(net, stats):
    return lambda obs: act(net, obs[None] if stats is None else stats.transform(obs)[None])[0]


def final_candidates(algo: str, adapter, env) -> list:
    """The final candidate policies, rebuilt from the trained agent (not from ``adapter.candidates``)."""
    a = adapter.agent
    if algo == "emos":
        own = a.config.member_normalizers  # each member's own moments, or the population's shared ones
        return ([_mlp_policy(p.network, p.obs_stats) for p in a.archive.individuals]
                + [_mlp_policy(m.networks, a.normalizers[i].obs_stats() if own else training_obs_stats(a.env))
                   for i, m in enumerate(a.agents)])
    if algo.startswith("pgmorl"):
        return ([_mlp_policy(p.networks, p.bench_obs_stats) for p in a.archive.individuals]
                + [_mlp_policy(m.networks, training_obs_stats(a.env)) for m in a.agents])
    if algo in ("capql", "gpi-ls"):
        def conditioned(w):
            return lambda obs: a.eval(torch.as_tensor(obs[None], dtype=torch.float32),
                                      torch.as_tensor(w[None], dtype=torch.float32))[0]
        return [conditioned(w) for w in eval_weights(env.reward_dim, env.num_conditioned_weights)]
    if algo == "morld":
        def sac(actor):
            def policy(obs):
                with torch.no_grad():
                    mean, _ = actor(torch.as_tensor(obs[None], dtype=torch.float32))
                    return (torch.tanh(mean) * actor.action_scale + actor.action_bias)[0].numpy()
            return policy
        return [sac(p.wrapped.actor) for p in list(a.archive.individuals) + list(a.population)]
    raise AssertionError(algo)


@pytest.fixture
def traced(monkeypatch):
    """run_one with the adapter and the protocol's env instances kept for the test."""
    seen = {"protocol": set()}
    make = benchmarks.adapters.make_adapter

    def keep_adapter(*args):
        seen["adapter"] = make(*args)
        return seen["adapter"]

    class RecordingPool(EnvPool):
        def get(self, n):
            envs = super().get(n)
            seen["protocol"].update(id(e.unwrapped) for e in envs)
            return envs

    monkeypatch.setattr(benchmarks.adapters, "make_adapter", keep_adapter)
    monkeypatch.setattr(benchmarks.runner, "EnvPool", RecordingPool)
    return seen


@pytest.mark.parametrize("algo", ALGOS)
def test_recorded_front_and_step_counters_are_real(algo, monkeypatch, traced):
    ledger = StepLedger(monkeypatch)
    t = task(algo, steps=STEPS)
    rec = run_one(t)
    assert rec["status"] == "finished", rec.get("traceback")
    adapter = traced["adapter"]

    # step counters == real env steps, counted per env instance by the ledger
    train_ids = set(ledger.vector_members)
    if hasattr(adapter, "train_env"):
        train_ids.add(id(adapter.train_env.unwrapped))
    protocol_ids = traced["protocol"]
    own_eval_ids = set(ledger.steps) - train_ids - protocol_ids
    assert rec["train_steps"] == ledger.total(train_ids) >= STEPS * 0.8
    # PGMORL's own counter (the budget's) also counts vector envs' autoreset calls, which are no steps;
    # EMOS counts the real steps of its sub-environments
    assert rec["global_step"] >= rec["train_steps"]
    if algo == "emos":
        assert rec["global_step"] == rec["train_steps"]
    elif not hasattr(adapter, "train_env"):
        assert rec["global_step"] > rec["train_steps"]
    assert rec["eval_steps"] == ledger.total(own_eval_ids)
    assert rec["benchmark_eval_steps"] == ledger.total(protocol_ids) > 0
    assert (rec["eval_steps"] > 0) == (algo in EVALUATES)
    assert rec["evaluations"][-1]["eval_steps"] == rec["eval_steps"]

    # the recorded final front == an independent re-roll of the final candidates (same seeds, gamma, episodes)
    env = t.env
    protocol = next(p for p in rec["final"] if p != "raw-obs")
    policies = final_candidates(algo, adapter, env)
    points = sequential_returns(policies, ENV, env.num_episodes, env.gamma, env.eval_seed)
    recorded = np.asarray(rec["final"][protocol]["front"])
    expected = pareto_front(points).round(4)
    final_row = next(e for e in rec["evaluations"] if e["final"] and e["protocol"] == protocol)
    assert final_row["num_candidates"] == len(policies)
    np.testing.assert_allclose(np.array(sorted(map(tuple, recorded))), np.array(sorted(map(tuple, expected))),
                               atol=2e-3)


@pytest.mark.parametrize("algo", ["emos", "pgmorl-frozen"])
def test_own_evaluation_uses_frozen_statistics(algo, traced):
    rec = run_one(task(algo, steps=STEPS))
    assert rec["status"] == "finished", rec.get("traceback")
    a = traced["adapter"].agent
    stats = training_obs_stats(a.env)
    nets = [m.networks for m in a.agents]
    frozen = evaluate_networks(nets, ENV, stats, 2, a.gamma, seed=5).mean(axis=1)
    raw = evaluate_networks(nets, ENV, None, 2, a.gamma, seed=5).mean(axis=1)
    assert np.abs(frozen - raw).max() > 1e-3  # the two evaluations differ on these policies
    # what entered the archive is the frozen-statistics evaluation of the archived policy, not the raw one
    if algo == "emos":
        seeds = sorted({int(ind.eval_seed) for ind in a.archive.individuals})  # each archived with its seed
        episodes = a.config.num_eval_episodes
    else:
        seeds = [(a.seed or 0) + 10_000 * k for k in range(1, a.frozen_eval_calls + 1)]
        episodes = a.frozen_eval_episodes
    for ind, value in zip(a.archive.individuals, a.archive.evaluations):
        net, ind_stats = (ind.network, ind.obs_stats) if algo == "emos" else (ind.networks, ind.bench_obs_stats)
        again = [evaluate_networks([net], ENV, ind_stats, episodes, a.gamma, seed=s).mean(axis=1)[0] for s in seeds]
        assert any(np.allclose(v, value, atol=1e-6) for v in again)
        raw = [evaluate_networks([net], ENV, None, episodes, a.gamma, seed=s).mean(axis=1)[0] for s in seeds]
        assert not any(np.allclose(v, value, atol=1e-6) for v in raw)


def test_pgmorl_origin_is_the_reference_point_and_origin0_is_kept(traced):
    ref = np.array(task("pgmorl").env.ref_point)
    for name, origin in (("pgmorl", ref), ("pgmorl-frozen", ref), ("pgmorl@origin0", np.zeros(2))):
        adapter = benchmarks.adapters.make_adapter(task(name).algo, task(name).env, 0)
        np.testing.assert_array_equal(adapter.agent.population.origin, -origin)  # PerformanceBuffer stores -origin
    assert "raw-obs" in benchmarks.adapters.make_adapter(task("pgmorl").algo, task("pgmorl").env, 0).protocols


def test_conditioned_fronts_use_fewer_weights_only_at_intermediate_points():
    from benchmark_helpers import tiny_env

    rec = run_one(task("capql", steps=STEPS, env=tiny_env(num_conditioned_weights_intermediate=3)))
    assert rec["status"] == "finished", rec.get("traceback")
    counts = {e["final"]: {e["num_candidates"]} for e in rec["evaluations"]}
    assert counts == {False: {3}, True: {6}}
