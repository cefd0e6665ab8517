"""Bad input gets a clear ValueError naming the parameter and its range, before any training."""

import gymnasium as gym
import numpy as np
import pytest

from emos_plugin import EMOS, EMOSConfig


@pytest.mark.parametrize("kwargs, match", [
    ({"recombination_rate": 1.2}, r"recombination_rate must lie in \[0, 1\]"),
    ({"recombination_rate": -0.1}, r"recombination_rate must lie in \[0, 1\]"),
    ({"novelty_weight": 2.0}, r"novelty_weight must lie in \[0, 1\]"),
    ({"exploration_scale": -1.0}, r"exploration_scale must lie in \[0, 1\]"),
    ({"base_mutation_rate": 0.0}, r"base_mutation_rate must lie in \(0, 1\]"),
    ({"base_mutation_rate": -0.05}, r"base_mutation_rate must lie in \(0, 1\]"),
    ({"num_parents": 1}, r"num_parents must be an integer >= 2"),
    ({"pop_size": 2}, r"pop_size must be an integer >= 3"),
    ({"pop_size": 4, "num_parents": 4}, r"pop_size must be an integer >= 5"),
    ({"novelty_k": 0}, r"novelty_k must be an integer >= 1"),
    ({"update_strategy": "median"}, r"update_strategy must be one of \['worst', 'best'\]"),
    ({"regret_reference": "nadir"}, r"regret_reference must be one of"),
    ({"uncertainty_mode": "entropy"}, r"uncertainty_mode must be one of"),
    ({"novelty_neighbours": "world"}, r"novelty_neighbours must be one of"),
    ({"weight_strategy": "greedy"}, r"weight_strategy must be one of"),
    ({"fitness_mode": "crowding"}, r"fitness_mode must be one of \['thesis', 'hv-contribution'\]"),
    ({"child_acceptance": "better"}, r"child_acceptance must be one of \['always', 'hypervolume'\]"),
    ({"num_updates": 9}, r"num_updates must be an integer \[1, 4\]"),
    ({"replacement": "oldest"}, r"replacement must be one of \['weakest', 'dominated'\]"),
    ({"base_iterations": -1}, r"base_iterations must be an integer >= 0"),
    ({"base_iterations": 0.5}, r"base_iterations must be an integer >= 0"),
    ({"num_eval_episodes": 0}, r"num_eval_episodes must be an integer >= 1"),
    ({"budget_counts_evaluations": "yes"}, r"budget_counts_evaluations must be True or False"),
    ({"mutation": 0.1}, r"unknown EMOS parameter\(s\) \['mutation'\]"),
    ({"steps_per_iteration": 0}, r"steps_per_iteration must be an integer >= 1"),
    ({"num_envs": 1, "steps_per_iteration": 16, "num_minibatches": 32},
     r"num_minibatches must be <= num_envs x steps_per_iteration = 1 x 16 = 16 \(MOPPO's minibatch size"),
    ({"gamma": 1.5}, r"gamma must lie in \(0, 1\]"),
    ({"origin": np.zeros(3)}, r"origin must have length 2"),
    ({"wandb_mode": "cloud"}, r"wandb_mode must be one of"),
])
def test_constructor_rejects(kwargs, match, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    kwargs = {"wandb_mode": "offline", **kwargs}
    with pytest.raises(ValueError, match=match):
        EMOS("mo-hopper-2d-v4", log=True, wandb_dir=str(tmp_path), **kwargs)
    assert not (tmp_path / "wandb").exists()  # nothing was logged before the error


def test_non_box_action_space():
    with pytest.raises(ValueError, match=r"continuous \(Box\) action space"):
        EMOS("deep-sea-treasure-v0", log=False)


class FourObjectiveEnv(gym.Env):
    """A continuous-action env with a 4-dimensional vector reward."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    reward_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), np.zeros(4, np.float32), True, False, {}


def test_unsupported_reward_dimension():
    if "four-objective-test-v0" not in gym.registry:
        gym.register("four-objective-test-v0", entry_point=FourObjectiveEnv)
    with pytest.raises(ValueError, match=r"reward dimension must be one of \[2, 3\]; four-objective-test-v0 has 4"):
        EMOS("four-objective-test-v0", log=False)


def test_train_rejects_bad_ref_point_and_small_budget(tiny_kwargs):
    agent = EMOS("mo-hopper-2d-v4", **tiny_kwargs)
    with pytest.raises(ValueError, match="ref_point must be 2 finite numbers"):
        agent.train(10**6, ref_point=np.array([-100.0, -100.0, -100.0]))
    need = agent.warmup_steps_needed()
    assert need == 1 * 4 * 2 * 128
    with pytest.raises(ValueError, match=f"total_timesteps must be >= {need} for the warm-up"):
        agent.train(need - 1, ref_point=np.array([-100.0, -100.0]))
    with pytest.raises(ValueError, match="ref_point is required"):
        agent.train(need)
    assert agent.global_step == 0  # nothing trained


def test_moppo_batch_rule_on_its_own():
    from emos_plugin.config import check_moppo_batch

    check_moppo_batch(2, 8, 8)  # minibatches of two steps work
    check_moppo_batch(2, 8, 16, norm_adv=False)  # of one step only without per-minibatch advantage standardization
    with pytest.raises(ValueError, match=r"num_minibatches must be <= num_envs x steps_per_iteration // 2 = 8 with "
                                         r"norm_adv"):
        check_moppo_batch(2, 8, 16)
    with pytest.raises(ValueError, match="num_minibatches must be <= num_envs x steps_per_iteration = 2 x 8 = 16"):
        check_moppo_batch(2, 8, 17)


def test_config_is_validated_on_its_own():
    with pytest.raises(ValueError, match="uncertainty_mode='episodes'"):
        EMOSConfig(uncertainty_mode="episodes", num_eval_episodes=1)
    assert EMOSConfig().to_dict()["pop_size"] == 4


@pytest.mark.parametrize("ref, needle", [([float("nan"), -100.0], "non-finite"), ([-100.0, float("inf")], "non-finite"),
                                         ([1e9, 1e9], r"got \[1e\+09, 1e\+09\]"), ([-100.0, 1e6], "got")])
def test_train_refuses_a_reference_point_no_return_can_dominate(tiny_kwargs, tmp_path, ref, needle):
    """NaN/inf components, and components at or above the largest reachable return, fail before anything is written."""
    agent = EMOS("mo-hopper-2d-v4", **tiny_kwargs)
    with pytest.raises(ValueError, match=rf"ref_point must be 2 finite numbers .*below the largest return .*{needle}"):
        agent.train(agent.warmup_steps_needed(), ref_point=np.array(ref), checkpoint_dir=tmp_path / "ckpt")
    assert agent.global_step == 0 and not (tmp_path / "ckpt").exists()


def test_reference_rule_uses_the_env_reward_bounds_where_they_exist():
    from emos_plugin.reference import MAX_REFERENCE, check_ref_point, return_bound

    assert return_bound([1.0, -2.0], 1000, 2).tolist() == [1000.0, 0.0]  # 1000 steps x max(0, high)
    assert return_bound([float("inf"), 0.5], 10, 2).tolist() == [MAX_REFERENCE, 5.0]
    assert return_bound(None, None, 3).tolist() == [MAX_REFERENCE] * 3
    bound = return_bound([1.0, 1.0], 100, 2)
    assert check_ref_point([99.0, -5.0], bound).tolist() == [99.0, -5.0]
    with pytest.raises(ValueError, match=r"--ref-point must be 2 finite numbers .*\(\[100, 100\]\).*got \[100, 0\]"):
        check_ref_point([100.0, 0.0], bound, "--ref-point")
    with pytest.raises(ValueError, match="got 1 value"):
        check_ref_point([1.0], bound)
    with pytest.raises(ValueError, match="must be 2 numbers"):
        check_ref_point(["a", "b"], bound)
