"""What an EMOS run reports: its wandb configuration and run, and one history row (and wandb row) per
warm-up end and generation (front, evaluations, the generation's selection and evolution figures).

:class:`RunLogging` is a mixin of :class:`~emos_plugin.emos.EMOS`, ahead of PGMORL's own logging;
the metrics are morl-baselines' (``log_all_multi_policy_metrics``, ``sparsity``).
"""

from __future__ import annotations

import time
from typing import Optional

import numpy as np
from morl_baselines.common.evaluation import log_all_multi_policy_metrics
from morl_baselines.common.performance_indicators import sparsity


class RunLogging:
    """wandb configuration, run setup and per-generation rows of an EMOS run (a mixin)."""

    def get_config(self) -> dict:
        """PGMORL's configuration plus EMOS's own (logged to wandb)."""
        conf = super().get_config()
        conf["gamma"] = self._eval_gamma
        conf.update({f"emos_{k}": v for k, v in self.config.to_dict().items()})
        conf.update({f"learner_{k}": v for k, v in self.learner.to_dict().items()})
        conf["learner_training_gamma"] = self.learner.training_gamma(self._eval_gamma)
        conf.update({"emos_workers": self.workers, "emos_backend": self.backend})
        return conf

    def setup_wandb(self, project_name: str, experiment_name: str, entity: Optional[str] = None,
                    group: Optional[str] = None, mode: Optional[str] = None) -> None:
        """wandb run in ``wandb_mode`` (offline by default: no login, no network)."""
        import wandb

        self.experiment_name = experiment_name
        self.full_experiment_name = f"{self.env_id}__{experiment_name}__{self.seed}__{int(time.time())}"
        wandb.init(project=project_name, entity=entity, config=self.get_config(), name=self.full_experiment_name,
                   group=group, mode=mode or self._wandb_mode, dir=self._wandb_dir, tags=self._wandb_tags,
                   reinit="finish_previous")
        wandb.define_metric("*", step_metric="global_step")

    def _log_metrics(self, ref_point: np.ndarray, known_pareto_front, extra: dict) -> None:
        front = list(self.archive.evaluations)
        record = {"global_step": self.global_step, "eval_steps": self.eval_steps, "generation": self.generation,
                  "front": np.array(front).tolist(), "evaluations": self.evaluations.tolist(), **extra}
        self.history.append(record)
        if not self.log:
            return
        import wandb

        log_all_multi_policy_metrics(front, ref_point, self.reward_dim, self.global_step,
                                     self.num_eval_weights_for_eval, known_pareto_front)
        wandb.log({"eval/sparsity": sparsity(front), "eval/steps": self.eval_steps, "global_step": self.global_step,
                   **{f"emos/{k}": v for k, v in extra.items() if np.isscalar(v)}})
