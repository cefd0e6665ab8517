import numpy as np

from benchmarks.adapters.emos import generation_log
from benchmarks.generations import selection_table, slot_counts
from emos_plugin import EMOS

REF = np.array([-100.0, -100.0])
SMALL = dict(num_envs=2, steps_per_iteration=64, warmup_iterations=1, evolutionary_iterations=1,
             num_minibatches=2, update_epochs=1, num_eval_episodes=2, log=False, progress_bar=False,
             learner="morl-baselines")


def test_the_log_is_what_each_generation_returned_and_selects_the_lowest_score():
    agent = EMOS("mo-hopper-2d-v4", seed=5, **SMALL)
    agent.train(agent.warmup_steps_needed(), ref_point=REF)
    agent.total_timesteps = agent.global_step + 10**6
    infos = [agent.run_generation(REF) for _ in range(3)]
    log = generation_log(agent.history, agent.children)
    assert [g["generation"] for g in log] == [i["generation"] for i in infos] == [1, 2, 3]
    for row, info in zip(log, infos):
        assert row["selected"] == info["selected_all"] == [int(np.argmin(row["scores"]))]
        assert np.allclose(row["scores"], info["scores"])
        assert row["replaced"] == [info["replaced"]] and row["iterations"] == info["iterations"] == 1
    assert log[-1]["global_step"] == agent.global_step


def test_a_restored_child_is_not_counted_as_kept():
    history = [{"generation": 1, "global_step": 10, "selected_all": [2], "scores": [0.1, 0.2, -0.3],
                "iterations": 4}]
    children = [{"generation": 1, "slot": 0, "accepted": False}, {"generation": 1, "slot": 1, "accepted": True}]
    assert generation_log(history, children)[0]["replaced"] == [1]


def _record(seed, log, label="EMOS"):
    return {"task": {"env": {"env_id": "mo-hopper-2d-v4"}, "budget_tag": "steps1000000", "label": label,
                     "seed": seed}, "algo_summary": {"generation_log": log}}


def test_the_section_counts_selections_and_kept_children_per_slot():
    log = [{"selected": [0], "replaced": [2], "scores": [0, 0, 0, 0], "iterations": 3},
           {"selected": [0], "replaced": [3], "scores": [0, 0, 0, 0], "iterations": 3},
           {"selected": [1], "replaced": [2], "scores": [0, 0, 0, 0], "iterations": 2},
           {"selected": [0], "replaced": [], "scores": [0, 0, 0, 0], "iterations": 3}]
    assert slot_counts(log, "selected", 4).tolist() == [3, 1, 0, 0]
    assert slot_counts(log, "replaced", 4).tolist() == [0, 0, 2, 1]
    text = selection_table([_record(11, log), {"task": {}, "algo_summary": {}}])
    row = [line for line in text.splitlines() if line.startswith("| mo-hopper-2d-v4")]
    assert row == ["| mo-hopper-2d-v4 | steps1000000 | EMOS | 11 | 4 | 3 / 1 / 0 / 0 | slot 0: 75% | 0 / 0 / 2 / 1 "
                   "| 2-3 |"]
    assert selection_table([{"task": {}, "algo_summary": {"population": []}}]) == ""


def test_a_run_that_trains_every_slot_each_generation_has_no_most_selected_slot():
    log = [{"selected": [0, 1, 2], "replaced": [], "scores": [0, 0, 0], "iterations": 4}] * 2
    row = [line for line in selection_table([_record(10, log, "MOPPO-indep")]).splitlines()
           if line.startswith("| mo-hopper-2d-v4")]
    assert row == ["| mo-hopper-2d-v4 | steps1000000 | MOPPO-indep | 10 | 2 | 2 / 2 / 2 | every slot: 100% "
                   "| 0 / 0 / 0 | 4 |"]
