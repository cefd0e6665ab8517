"""Fingerprint of a short fixed-seed run: sha256 of every member's network parameters and of the evaluations."""

import hashlib

import numpy as np
import torch

from emos_plugin import EMOS

# The fixed run: 2 warm-up iterations and 2 generations of 3 members on 2 x 64-step iterations (mo-hopper-2d-v4),
# morl-baselines' MOPPO values otherwise (learner="morl-baselines"): the env's LEARNER_PRESETS entry does not apply,
# so the hashes pin the training code, not the env's tuned values.
RUN = dict(pop_size=3, num_envs=2, steps_per_iteration=64, num_minibatches=4, update_epochs=2,
           warmup_iterations=2, evolutionary_iterations=1, num_eval_episodes=2, seed=3, log=False,
           progress_bar=False, learner="morl-baselines")
ENV = "mo-hopper-2d-v4"


def run_fingerprint(preset: str = "default", **overrides) -> dict:
    """{"parameters": sha256, "evaluations": sha256} of the fixed run's final members and evaluations.

    Runs with one torch thread (as the workers do): the float sums of a forward pass depend on the thread count.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        agent = EMOS(ENV, preset=preset, **{**RUN, **overrides})
        batch = agent.num_envs * agent.steps_per_iteration
        agent.train(agent.warmup_steps_needed() + 2 * batch * 2, ref_point=np.array([-100.0, -100.0]))
    finally:
        torch.set_num_threads(threads)
    params = hashlib.sha256()
    for a in agent.agents:
        for name, t in a.networks.state_dict().items():
            params.update(name.encode())
            params.update(t.detach().cpu().numpy().astype(np.float32).tobytes())
    evals = hashlib.sha256()
    evals.update(np.asarray(agent.evaluations, dtype=np.float64).tobytes())
    for e in agent.archive.evaluations:
        evals.update(np.asarray(e, dtype=np.float64).tobytes())
    return {"parameters": params.hexdigest(), "evaluations": evals.hexdigest()}


FULL_EVALUATIONS = {"finetune_updates_statistics": True, "eval_horizon": None}
FINGERPRINT_RUNS = {"default": ("default", {}), "independent": ("independent", {}),
                    "default-process-2workers": ("default", {"member_normalizers": True, "workers": 2,
                                                             "backend": "process"}),
                    # the default of before the lean evaluations (fine-tunes that move the shared statistics, every
                    # member re-evaluated after them, full-length episodes): the default's numbers before that switch
                    "default-full-evaluations": ("default", FULL_EVALUATIONS),
                    # the default of before the vector stack: the same numbers as the default's before that switch
                    "default-per-env": ("default", {"env_stack": "per-env", **FULL_EVALUATIONS})}

if __name__ == "__main__":  # `python tests/fingerprint_helpers.py > tests/fingerprints.json` retakes them
    import json

    print(json.dumps({k: run_fingerprint(p, **kw) for k, (p, kw) in FINGERPRINT_RUNS.items()}, indent=1))
