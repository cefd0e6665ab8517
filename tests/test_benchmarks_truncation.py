"""Truncated discounted returns of the protocol's rollouts: hand-computed sums, the same numbers as a horizon-H
evaluation, the run record's ``truncation`` entry and the report's table."""

import numpy as np
import pytest
import torch

from benchmarks.config import TRUNCATION_HORIZONS
from benchmarks.protocol import DiscountedReturns, EnvPool, network_policies, rollout
from benchmarks.truncation import horizons_for, truncation_errors, truncation_table
from tests.test_benchmarks_protocol import ToyMOEnv


def test_accumulated_truncated_and_full_returns_hand_computed():
    acc = DiscountedReturns(2, 2, gamma=0.5, horizons=(10, 1, 3))
    for r in ([4, 1], [2, -2], [8, 0], [16, 4]):  # episode 0: 4 steps
        acc.add(0, np.array(r, dtype=float))
    for r in ([2, 2], [4, 4]):  # episode 1: 2 steps
        acc.add(1, np.array(r, dtype=float))
    # episode 0, full: 4 + 0.5 * 2 + 0.25 * 8 + 0.125 * 16 = 9 and 1 - 0.5 * 2 + 0 + 0.125 * 4 = 0.5
    # first 1 reward: (4, 1); first 3: 4 + 1 + 2 = 7 and 1 - 1 + 0 = 0; first 10 (> 4 steps): the full return
    # episode 1, full: 2 + 0.5 * 4 = 4 per objective; first 1: (2, 2); first 3 and 10 (> 2 steps): (4, 4)
    np.testing.assert_allclose(acc.full, [[9.0, 0.5], [4.0, 4.0]])
    cut = acc.truncated()
    assert sorted(cut) == [1, 3, 10]
    np.testing.assert_allclose(cut[1], [[4.0, 1.0], [2.0, 2.0]])
    np.testing.assert_allclose(cut[3], [[7.0, 0.0], [4.0, 4.0]])
    np.testing.assert_allclose(cut[10], [[9.0, 0.5], [4.0, 4.0]])
    assert acc.lengths.tolist() == [4, 2]


@pytest.mark.parametrize("bad", [[0], [3, -1], [2.5], [True], ["300"]])
def test_horizons_must_be_integers_of_at_least_one_step(bad):
    with pytest.raises(ValueError, match="horizons must be integers >= 1"):
        DiscountedReturns(1, 2, 0.9, bad)
    pool = EnvPool(lambda: ToyMOEnv(length=3))
    with pytest.raises(ValueError, match="horizons must be integers >= 1"):
        rollout(lambda obs, index: np.zeros((len(obs), 1)), 1, pool, 1, 0.9, 0, horizons=bad)
    assert pool.count.steps == 0  # refused before any env step


def test_rollout_with_horizons_hand_computed_and_full_returns_unchanged():
    pool = EnvPool(lambda: ToyMOEnv(length=3))

    def act(obs, index):
        return np.array([[0.5 * float(i)] for i in index], dtype=np.float32)  # policy 1: reward 1.5 per step

    plain = rollout(act, 2, pool, num_episodes=2, gamma=0.5, seed=3)
    steps = pool.count.steps
    full, cut = rollout(act, 2, pool, num_episodes=2, gamma=0.5, seed=3, horizons=[2, 5])
    assert pool.count.steps == 2 * steps  # the same episodes, no extra steps
    np.testing.assert_array_equal(full, plain)
    # first 2 rewards: (1 + a) (1 + 0.5) and 2 (1 + 0.5); 5 > 3 steps: the full 1.75 (1 + a) and 3.5
    np.testing.assert_allclose(cut[2][0], [[1.5, 3.0]] * 2)
    np.testing.assert_allclose(cut[2][1], [[2.25, 3.0]] * 2)
    np.testing.assert_allclose(cut[5], full)
    np.testing.assert_allclose(full[1], [[1.5 * 1.75, 3.5]] * 2)


def test_truncated_rollout_equals_a_horizon_h_evaluation_of_the_same_networks():
    import mo_gymnasium as mo_gym
    from morl_baselines.single_policy.ser.mo_ppo import MOPPONet

    from emos_plugin.evaluation import ObservationStats, evaluate_networks

    env_id, gamma, seed, episodes, horizons = "mo-hopper-2d-v4", 0.99, 21, 2, (3, 10, 5000)
    probe = mo_gym.make(env_id)
    obs_dim, act_shape = probe.observation_space.shape[0], probe.action_space.shape
    probe.close()
    torch.manual_seed(0)
    nets = [MOPPONet((obs_dim,), act_shape, 2, net_arch=[16]) for _ in range(2)]
    stats = [None, ObservationStats(mean=np.full(obs_dim, 0.1), var=np.full(obs_dim, 2.0))]
    pool = EnvPool(lambda: mo_gym.make(env_id))
    full, cut = rollout(network_policies(nets, stats), 2, pool, episodes, gamma, seed, horizons)
    pool.close()
    for h in horizons:
        ours = evaluate_networks(nets, env_id, stats, episodes, gamma, seed, horizon=h)
        np.testing.assert_allclose(cut[h], ours, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(full, evaluate_networks(nets, env_id, stats, episodes, gamma, seed), rtol=1e-12)
    np.testing.assert_allclose(cut[5000], full)  # hopper's TimeLimit ends every episode by step 1,000
    assert not np.allclose(cut[3], full)  # the 3-step horizon really cuts these episodes


def test_truncation_errors_hand_computed():
    # 2 policies x 2 episodes x 2 objectives; mean full returns per policy: (10, -4) and (0.5, 0)
    full = np.array([[[9.0, -4.0], [11.0, -4.0]], [[0.5, 1.0], [0.5, -1.0]]])
    cut = np.array([[[9.0, -3.0], [10.0, -4.0]], [[0.4, 1.0], [0.4, -1.0]]])  # means (9.5, -3.5) and (0.4, 0)
    e = truncation_errors(full, {5: cut, 50: full})
    # |9.5 - 10| / 10 = 0.05, |-3.5 + 4| / 4 = 0.125, |0.4 - 0.5| / 0.5 = 0.2, 0 / (the 1e-9 floor) = 0;
    # median of (0.05, 0.125, 0.2, 0) = (0.05 + 0.125) / 2 = 0.0875; largest absolute error 0.5
    assert e["5"] == {"max_rel_error": pytest.approx(0.2), "median_rel_error": pytest.approx(0.0875),
                      "max_abs_error": pytest.approx(0.5), "policies": 2, "episodes": 2}
    assert e["50"]["max_rel_error"] == 0.0 and e["50"]["max_abs_error"] == 0.0


def test_recorded_horizons_are_the_fixed_list_plus_the_runs_own():
    assert horizons_for(None) == tuple(sorted(TRUNCATION_HORIZONS)) == (300, 530, 600, 700)
    assert horizons_for(450) == (300, 450, 530, 600, 700)
    assert horizons_for(600) == (300, 530, 600, 700)
    with pytest.raises(ValueError, match="horizons"):
        horizons_for(0)


def _record(label: str, seed: int, errors: dict, own=None, env="mo-hopper-2d-v4") -> dict:
    by_h = {h: {"max_rel_error": mx, "median_rel_error": md, "max_abs_error": ab, "policies": p, "episodes": 5}
            for h, (mx, md, ab, p) in errors.items()}
    return {"task": {"env": {"env_id": env}, "budget_tag": "steps1000000", "label": label, "seed": seed},
            "truncation": {"gamma": 0.99, "eval_horizon": own, "protocols": {"frozen-obs": by_h}}}


def test_report_table_from_records():
    records = [_record("EMOS", 0, {"300": (0.02, 0.01, 0.3, 12), "600": (0.004, 0.001, 0.05, 12)}, own=600),
               _record("EMOS", 1, {"300": (0.05, 0.03, 0.2, 9), "600": (0.002, 0.003, 0.07, 9)}, own=600),
               _record("MOPPO-indep", 0, {"300": (0.0, 0.0, 0.0, 4)}),
               {"task": {"env": {"env_id": "mo-hopper-2d-v4"}, "budget_tag": "steps1000000", "label": "PGMORL",
                         "seed": 0}}]  # an older record without the field
    text = truncation_table(records)
    lines = text.splitlines()
    assert lines[0] == "## Truncation error of the evaluation horizon"
    rows = [line for line in lines if line.startswith("| mo-hopper")]
    # EMOS at 300: max of (2%, 5%), median of the runs' medians (1%, 3%) = 2%, max abs 0.3, 9-12 policies
    assert rows == ["| mo-hopper-2d-v4 | steps1000000 | EMOS | frozen-obs | 300 | 2 | 9-12 | 5 | 5.000% | 2.000% "
                    "| 0.3000 |",
                    "| mo-hopper-2d-v4 | steps1000000 | EMOS | frozen-obs | 600 (eval_horizon) | 2 | 9-12 | 5 | 0.400% "
                    "| 0.200% | 0.0700 |",
                    "| mo-hopper-2d-v4 | steps1000000 | MOPPO-indep | frozen-obs | 300 | 1 | 4 | 5 | 0.000% | 0.000% "
                    "| 0.0000 |"]
    assert truncation_table(records[3:]) == ""  # only old records: no section


def test_report_has_the_section_only_when_records_carry_the_field(tmp_path):
    from benchmarks.report import build_report
    from benchmarks.store import ResultsStore
    from tests.test_benchmarks_report import ENV, _record as report_record

    store = ResultsStore(tmp_path / "res")
    for seed in (0, 1):  # records as written before the field existed
        store.save(report_record("emos", "EMOS", seed, "frozen-obs", {1000: [[0, 0]], 2000: [[100, 0], [0, 100]]}, 10.0))
    plain = (build_report(tmp_path / "res", tmp_path / "plain", thesis_dir=tmp_path / "none") / "report.md").read_text()
    assert "Truncation error" not in plain and "| EMOS |" in plain
    new = report_record("emos", "EMOS", 1, "frozen-obs", {1000: [[0, 0]], 2000: [[100, 0], [0, 100]]}, 10.0)
    new["truncation"] = _record("EMOS", 1, {"530": (0.006, 0.002, 0.04, 8)})["truncation"]
    store.save(new)
    md = (build_report(tmp_path / "res", tmp_path / "rep", thesis_dir=tmp_path / "none") / "report.md").read_text()
    assert "## Truncation error of the evaluation horizon" in md
    assert f"| {ENV} | min1 | EMOS | frozen-obs | 530 | 1 | 8 | 5 | 0.600% | 0.200% | 0.0400 |" in md


def test_the_runner_records_the_final_evaluations_truncation_error(tmp_path):
    from benchmarks.runner import run_one
    from benchmarks.store import ResultsStore
    from tests.test_benchmarks_runner import task

    rec = run_one(task("emos", overrides={"emos": {"eval_horizon": 5}}))
    assert rec["status"] == "finished", rec.get("traceback")
    final = next(e for e in rec["evaluations"] if e["final"])
    field = rec["truncation"]
    assert field["gamma"] == 0.99 and field["eval_horizon"] == 5 and set(field["protocols"]) == {"frozen-obs"}
    by_h = field["protocols"]["frozen-obs"]
    assert list(by_h) == ["5", "300", "530", "600", "700"]  # the run's own horizon and the fixed list
    for e in by_h.values():
        assert e["policies"] == final["num_candidates"] and e["episodes"] == rec["task"]["env"]["num_episodes"]
        assert 0.0 <= e["median_rel_error"] <= e["max_rel_error"] and e["max_abs_error"] >= 0.0
    assert by_h["5"]["max_abs_error"] > 0.0  # hopper's episodes outlast 5 steps: the cut shows
    ResultsStore(tmp_path).save(rec)  # through the JSON record and into the report's table
    loaded = ResultsStore(tmp_path).load(rec["run_id"])
    assert loaded["truncation"] == field
    assert "| mo-hopper-2d-v4 | steps600 | EMOS | frozen-obs | 5 (eval_horizon) | 1 |" in truncation_table([loaded])


def test_a_final_point_that_reuses_the_last_evaluation_keeps_its_truncation_errors():
    from benchmarks.adapters.base import Adapter
    from benchmarks.runner import Evaluator
    from tests.test_benchmarks_runner import task

    class StillAdapter(Adapter):
        """One policy that always acts 0 (hopper's episodes still outlast 2 steps); own horizon 2."""

        def candidates(self, final=True):
            return {"frozen-obs": (lambda obs, index: np.zeros((len(obs), 3), dtype=np.float32), 1)}

        def eval_horizon(self):
            return 2

        def train_steps(self):
            return 0

    t = task("capql")  # its env protocol (2 episodes); the adapter is the one above
    ev = Evaluator(t, StillAdapter(t.algo, t.env, 0))
    try:
        ev.evaluate(100)
        first = ev.truncation
        steps = ev.pool.count.steps
        assert list(first["frozen-obs"]) == ["2", "300", "530", "600", "700"]
        assert first["frozen-obs"]["2"]["max_abs_error"] > 0.0
        ev.evaluate(100, final=True)  # nothing trained since: the rows (and their rollouts) are reused
        assert ev.pool.count.steps == steps and ev.truncation is first
        assert [r["final"] for r in ev.rows] == [True]
    finally:
        ev.pool.close()
