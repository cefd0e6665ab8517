"""EMOS's own hyperparameters in one place, validated before anything is built (thesis Table 6.1)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Optional

UPDATE_STRATEGIES = ("worst", "best")
REGRET_REFERENCES = ("ref_point", "ideal")
UNCERTAINTY_MODES = ("objectives", "episodes")
NOVELTY_NEIGHBOURS = ("population", "archive", "both")
WEIGHT_STRATEGIES = ("random", "keep", "gap")
SELECTION_SCALES = ("raw", "range")
CROSSOVER_MODES = ("any", "related")
CHILD_WEIGHTS = ("slot", "gap")
FITNESS_MODES = ("thesis", "hv-contribution")
DEFAULT_GAMMA = 0.99  # discount factor of EMOS() and `emos train` (the benchmark protocol's)
CHILD_ACCEPTANCES = ("always", "hypervolume")
REPLACEMENTS = ("weakest", "dominated")
ENV_STACKS = ("per-env", "vector")  # emos_plugin.vecenv.ENV_STACKS
DEFAULT_ENV_STACK = "vector"  # EMOSConfig's, the workers' and the learner envs' default training stack
# What a run ran for a field its stored configuration (checkpoint, benchmark record) lacks because it was written
# before the field existed: the only stack, full-length evaluations and fine-tunes that move the statistics of
# that code. Not the current defaults.
UNRECORDED_VALUES: dict[str, Any] = {"env_stack": "per-env", "eval_horizon": None, "finetune_updates_statistics": True}


def _check_rate(name: str, value: float, *, low_open: bool = False) -> None:
    low = "(0" if low_open else "[0"
    ok = (0.0 < value <= 1.0) if low_open else (0.0 <= value <= 1.0)
    if not ok:
        raise ValueError(f"{name} must lie in {low}, 1]; got {value!r}")


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {list(allowed)}; got {value!r}")


def _check_int(name: str, value: int, low: int, high: int | None = None) -> None:
    if isinstance(value, bool) or int(value) != value or value < low or (high is not None and value > high):
        bound = f"[{low}, {high}]" if high is not None else f">= {low}"
        raise ValueError(f"{name} must be an integer {bound}; got {value!r}")


def check_moppo_batch(num_envs: int, steps_per_iteration: int, num_minibatches: int, norm_adv: bool = True) -> None:
    """Refuse MOPPO settings whose minibatches would be empty or, with ``norm_adv``, of one step (``ValueError``).

    MOPPO splits its batch of ``num_envs * steps_per_iteration`` steps into minibatches of
    ``batch // num_minibatches`` steps; more minibatches than steps gives minibatches of 0 steps,
    on which MOPPO's update loop fails (``range() arg 3 must not be zero``). With ``norm_adv`` MOPPO
    standardizes each minibatch's advantages by their std, undefined for one step: NaN losses and
    parameters, so it needs minibatches of at least 2 steps.
    """
    batch = int(num_envs) * int(steps_per_iteration)
    if int(num_minibatches) > batch:
        raise ValueError(f"num_minibatches must be <= num_envs x steps_per_iteration = {num_envs} x "
                         f"{steps_per_iteration} = {batch} (MOPPO's minibatch size is the batch // num_minibatches, "
                         f"which would be 0); got {num_minibatches}")
    if norm_adv and batch // int(num_minibatches) < 2:
        raise ValueError(f"num_minibatches must be <= num_envs x steps_per_iteration // 2 = {batch // 2} with "
                         f"norm_adv (a minibatch of one step has no advantage std: NaN updates); got {num_minibatches} "
                         f"for {num_envs} x {steps_per_iteration} steps")


def warmup_steps(warmup_iterations: int, pop_size: int, num_envs: int, steps_per_iteration: int) -> int:
    """Upper bound of the warm-up's environment steps: warmup_iterations x pop_size x num_envs x steps_per_iteration
    (every member trains ``warmup_iterations`` MOPPO iterations of num_envs x steps_per_iteration vector steps)."""
    return int(warmup_iterations) * int(pop_size) * int(num_envs) * int(steps_per_iteration)


WARMUP_RANGE = (1, 80)  # derived warm-up iterations per member (PGMORL's 80 at most)
EVOLUTIONARY_RANGE = (1, 20)  # derived iterations per generation (PGMORL's 20 at most)


def budget_schedule(total_timesteps: int, pop_size: int, batch: int, warmup: int | None = None,
                    evolutionary: int | None = None) -> tuple[int, int]:
    """(warm-up iterations per member, MOPPO iterations per generation) for a budget of env steps.

    Given values are kept. Otherwise the warm-up is a third of the budget, at most PGMORL's 80 and at
    least 1 iteration per member: ``clip(total_timesteps // (3 * pop_size * batch), 1, 80)`` (the
    benchmark's 1M-step protocol: 10); a generation's iterations are a quarter of the warm-up's,
    ``clip(warmup // 4, 1, 20)`` (PGMORL's 80 / 20, the protocol's 10 / 2). ``batch``: env steps per iteration.
    """
    if warmup is None:
        warmup = min(max(int(total_timesteps) // (3 * pop_size * batch), WARMUP_RANGE[0]), WARMUP_RANGE[1])
    if evolutionary is None:
        evolutionary = min(max(int(warmup) // 4, EVOLUTIONARY_RANGE[0]), EVOLUTIONARY_RANGE[1])
    return int(warmup), int(evolutionary)


@dataclass(frozen=True)
class EMOSConfig:
    """EMOS hyperparameters. The thesis's values (Table 6.1) where the thesis sets them; the
    components the thesis does not have are on by default (see ``PRESETS["thesis"]`` for the
    thesis's behaviour, and the README's defaults table for the ablation behind each default).

    Attributes:
        pop_size: number of MOPPO policies in the population (>= num_parents + num_offspring; >= 1 without evolution).
        num_parents: parents of crossover, also the elites kept unchanged (>= 2).
        num_offspring: children created per generation, each replacing one of the weakest
            non-elite members (Algorithm 3 creates 1).
        recombination_rate: probability in [0, 1] of two-point crossover; otherwise a parent is cloned.
        base_mutation_rate: Gaussian noise scale in (0, 1]; the upper limit of the adaptive rate (4.3).
        adaptive_mutation: rate = base / (1 + max(fitness, 0)) if True, else the base rate (4.3).
        novelty_weight: static novelty weight omega in [0, 1] used when ``adaptive_novelty`` is False.
        adaptive_novelty: omega = novelty_scale * exp(-step / total) if True (4.3).
        novelty_scale: factor of the adaptive novelty weight, in [0, 1] (thesis: 0.8).
        novelty_k: number of nearest neighbours of the novelty (>= 1; clipped to those available).
        novelty_neighbours: neighbours from "population", "archive" or "both".
        exploration_scale: factor of the exploration weight alpha, in [0, 1] (thesis: 0.8, 4.2).
        update_strategy: "worst" updates the lowest selection score S, "best" the highest.
        num_updates: policies updated by MOPPO per generation, in [1, pop_size].
        base_iterations: MOPPO iterations (each num_envs x steps_per_iteration env steps, counted in
            the budget) of every member at the start of each generation, on its own weight, >= 0; the
            selected members' ``evolutionary_iterations`` come on top. 0 trains only the selected
            members (Algorithm 1; default); 1 gives every member the control's schedule and lets
            selection decide the extra iterations.
        protect_updated: the members just updated by MOPPO are not replaced by the generation's
            child (when enough other non-elite members remain), so the update is not thrown away.
        regret_reference: "ref_point" (the hypervolume reference point, thesis formula and code) or
            "ideal" (the ideal point of the current archive and population; default).
        selection_scale: "range" puts every objective on [0, 1] by its range over the archive and
            the population before regret and uncertainty are taken (default); "raw" uses the raw
            returns (thesis).
        fitness_scale: "raw" takes the fitness's sum of returns and novelty on raw returns (thesis);
            "range" on the selection's common scale, so novelty is not drowned by the returns' units.
        fitness_mode: "thesis" ranks members by 4.3's fitness (sum of returns and novelty) for the
            elites and the replacement; "hv-contribution" by each member's exclusive hypervolume
            contribution to the population's front (reference point of ``train``), ties (dominated
            members and clones, which contribute 0) broken by 4.3's fitness. The adaptive mutation
            rate uses 4.3's fitness in both modes.
        uncertainty_mode: "objectives" (variance across objectives, thesis) or "episodes"
            (variance across evaluation episodes, averaged over objectives).
        weight_strategy: weight of each MOPPO update: "random" draws a candidate of
            ``generate_weights(delta_weight / 2)`` (thesis code), "keep" keeps the member's own weight
            (default), "gap" points it at the largest gap of the current front
            (:func:`emos_plugin.weights.gap_weight`).
        member_normalizers: False (default) shares one set of observation and reward normalizer
            moments over the population (PGMORL and the thesis), every member re-evaluated after each
            update; True: each member owns its moments, swapped into MOPPO's training env for its
            updates and used (frozen) to evaluate it (needed by parallel members; docs/ablation.md
            measures False higher at 1M steps).
        fresh_starts: every MOPPO iteration resets its envs from a new seed derived from (seed,
            iteration count) (default); False resets from the run's seed every iteration (MOPPO's own).
        crossover_mode: "any" crosses the two parents whatever their origin (thesis); "related"
            crosses them only when they descend from the same warm-up member and clones otherwise
            (default): two-point crossover of unrelated networks mixes unrelated hidden units.
        child_weight: "slot" keeps the weight of the member the child replaces (thesis code);
            "gap" gives the child the weight of the front's largest gap and clones the parent nearest
            to that gap (default).
        child_acceptance: "always" keeps every child in the slot it replaced (thesis, Algorithm 3);
            "hypervolume" keeps it only if the population's front hypervolume (reference point of
            ``train``), measured on the child's evaluation after its fine-tune, is not lower than with
            the member it replaced, and otherwise restores that member (parameters, optimizer,
            weight, normalizer moments, evaluation; with shared normalizers the restored member is
            re-evaluated, as the fine-tune moved the statistics, unless ``finetune_updates_statistics``
            is False; it is judged on its last evaluation).
            A rejected child stays in the archive if it is non-dominated there; its fine-tune steps stay
            counted in the budget.
        replacement: which members a child may replace: "weakest" the least fit non-elite members
            (Algorithm 3; default); "dominated" only those among them whose point is dominated by (or
            repeats) another member's, so no point of the population's front is given up; a generation
            with none creates no child.
        child_finetune_iterations: MOPPO iterations (each num_envs x steps_per_iteration env steps,
            counted in the budget) of each child on its weight before it is evaluated, >= 0.
        finetune_updates_statistics: False (default) freezes the shared observation and reward
            normalizer moments during the children's fine-tune (``update_running_mean`` off, the moments
            as before it), so the other members' evaluations stay valid and only the children are
            re-evaluated (fewer evaluation env steps); True lets the fine-tune update them, so every
            member is re-evaluated after it (preset "thesis"). No effect with ``member_normalizers=True``
            (each child's fine-tune moves only its own moments) nor without a fine-tune.
        evolution: run the evolutionary step (default); False trains and evaluates only (the
            independent-MOPPO control, ``PRESETS["independent"]``).
        num_eval_episodes: evaluation episodes per policy and evaluation (>= 1; default 3, preset
            "thesis" 5).
        budget_counts_evaluations: False (default, as PGMORL and the thesis) charges only training
            env steps to ``total_timesteps``; True charges the evaluation env steps too: the schedules
            (exploration and novelty weights) and the stop use training + evaluation steps, so a run
            ends with fewer training steps (its last evaluation may pass the total).
        deterministic_eval: evaluate with the mean action (True) or a sampled action (False; member i's
            actions come from a generator of (evaluation seed, i), so its returns do not depend on the
            other members evaluated with it nor on how they are split over workers).
        eval_horizon: env steps after which each of EMOS's own evaluation episodes ends (>= 1; default
            700), or None to run them to their end (preset "thesis"). The discounted return then misses
            at most gamma^H r_max / (1 - gamma) per objective, r_max the largest reward magnitude
            (``emos_plugin.evaluation.truncation_horizon``; 0.09% at gamma 0.99 and H = 700); on trained
            populations the measured error at 700 is at most 0.201% (docs/throughput.md). Final
            benchmark evaluations stay full length.
        env_stack: the members' training env stack: "vector" (default; ``emos_plugin.vecenv.make_vector_env``:
            one vector-level normalization updated on the whole batch, moments pooled over sub-envs) or
            "per-env" (MOPPO's wrappers on every sub-env, moments per sub-env, as PGMORL; preset "thesis",
            and every run stored without the field: :func:`recorded_config`).
    """

    pop_size: int = 4
    num_parents: int = 2
    num_offspring: int = 1
    recombination_rate: float = 0.8
    base_mutation_rate: float = 0.05
    adaptive_mutation: bool = True
    novelty_weight: float = 0.8
    adaptive_novelty: bool = True
    novelty_scale: float = 0.8
    novelty_k: int = 3
    novelty_neighbours: str = "population"
    exploration_scale: float = 0.8
    update_strategy: str = "worst"
    num_updates: int = 1
    base_iterations: int = 0
    protect_updated: bool = True
    regret_reference: str = "ideal"
    selection_scale: str = "range"
    fitness_scale: str = "raw"
    fitness_mode: str = "thesis"
    uncertainty_mode: str = "objectives"
    weight_strategy: str = "keep"
    member_normalizers: bool = False
    fresh_starts: bool = True
    crossover_mode: str = "related"
    child_weight: str = "gap"
    child_finetune_iterations: int = 1
    finetune_updates_statistics: bool = False
    child_acceptance: str = "always"
    replacement: str = "weakest"
    evolution: bool = True
    num_eval_episodes: int = 3
    budget_counts_evaluations: bool = False
    deterministic_eval: bool = True
    eval_horizon: Optional[int] = 700
    env_stack: str = DEFAULT_ENV_STACK

    def __post_init__(self) -> None:
        _check_int("num_parents", self.num_parents, 2)
        _check_int("num_offspring", self.num_offspring, 1)
        # evolution needs its parents and a child in the population; without it (the control) one member is enough
        _check_int("pop_size", self.pop_size, self.num_parents + self.num_offspring if self.evolution is True else 1)
        _check_rate("recombination_rate", self.recombination_rate)
        _check_rate("base_mutation_rate", self.base_mutation_rate, low_open=True)
        _check_rate("novelty_weight", self.novelty_weight)
        _check_rate("novelty_scale", self.novelty_scale)
        _check_rate("exploration_scale", self.exploration_scale)
        _check_int("novelty_k", self.novelty_k, 1)
        _check_int("num_updates", self.num_updates, 1, self.pop_size)
        _check_int("num_eval_episodes", self.num_eval_episodes, 1)
        _check_int("base_iterations", self.base_iterations, 0)
        _check_choice("update_strategy", self.update_strategy, UPDATE_STRATEGIES)
        _check_choice("regret_reference", self.regret_reference, REGRET_REFERENCES)
        _check_choice("uncertainty_mode", self.uncertainty_mode, UNCERTAINTY_MODES)
        _check_choice("novelty_neighbours", self.novelty_neighbours, NOVELTY_NEIGHBOURS)
        _check_choice("weight_strategy", self.weight_strategy, WEIGHT_STRATEGIES)
        _check_choice("selection_scale", self.selection_scale, SELECTION_SCALES)
        _check_choice("fitness_scale", self.fitness_scale, SELECTION_SCALES)
        _check_choice("fitness_mode", self.fitness_mode, FITNESS_MODES)
        _check_choice("crossover_mode", self.crossover_mode, CROSSOVER_MODES)
        _check_choice("child_weight", self.child_weight, CHILD_WEIGHTS)
        _check_choice("child_acceptance", self.child_acceptance, CHILD_ACCEPTANCES)
        _check_choice("replacement", self.replacement, REPLACEMENTS)
        _check_int("child_finetune_iterations", self.child_finetune_iterations, 0)
        _check_choice("env_stack", self.env_stack, ENV_STACKS)
        if self.eval_horizon is not None:
            _check_int("eval_horizon", self.eval_horizon, 1)
        for name in ("adaptive_mutation", "adaptive_novelty", "protect_updated", "member_normalizers",
                     "fresh_starts", "evolution", "deterministic_eval", "budget_counts_evaluations",
                     "finetune_updates_statistics"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False; got {getattr(self, name)!r}")
        if self.uncertainty_mode == "episodes" and self.num_eval_episodes < 2:
            raise ValueError("num_eval_episodes must be >= 2 when uncertainty_mode='episodes'")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the configuration (for wandb and checkpoints)."""
        return asdict(self)


def recorded_config(stored: dict[str, Any]) -> dict[str, Any]:
    """A stored configuration (a checkpoint's ``emos_config``, a record's resolved config) with the fields it
    lacks, because it was written before they existed, set to what that run ran (``UNRECORDED_VALUES``;
    e.g. ``env_stack`` "per-env", not today's default). A new dict; the stored values win."""
    return {**UNRECORDED_VALUES, **stored}


# Named configurations. "default" is EMOSConfig's defaults. "thesis" is the thesis's operators and
# Table 6.1 (shared normalizers, MOPPO's fixed reset seed, raw regret from the reference point,
# random update weights, crossover of any parents, children on the replaced member's weight, no
# fine-tune, the child replaces the argmin of the fitness over P outside the parents as Algorithm 3
# writes it, even a member just updated), with the thesis code's bugs fixed (offspring are inserted,
# evaluation uses the training statistics), on MOPPO's per-env stack as PGMORL builds it, each member
# evaluated on 5 full-length episodes after every update. "independent" is the scientific control: the
# default's training (shared normalizers, fresh starts, own weights, the default's env stack) and
# evaluations of every member in turn, without selection or evolution.
PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "thesis": {"regret_reference": "ref_point", "selection_scale": "raw", "weight_strategy": "random",
               "member_normalizers": False, "fresh_starts": False, "crossover_mode": "any",
               "child_weight": "slot", "child_finetune_iterations": 0, "protect_updated": False,
               "env_stack": "per-env", "num_eval_episodes": 5, "eval_horizon": None,
               "finetune_updates_statistics": True},
    "independent": {"evolution": False, "weight_strategy": "keep", "child_finetune_iterations": 0,
                    "num_updates": "pop_size"},
}


# The learner each preset trains with when the user gives none (or a dict of some fields): a learner name of
# :func:`emos_plugin.learner.learner_for` ("morl-baselines": morl-baselines' MOPPO values, the learner the
# thesis trained with, whatever the env's tuned entry), or absent: the env's ``LEARNER_PRESETS`` entry.
PRESET_LEARNERS: dict[str, str] = {"thesis": "morl-baselines"}


def preset_learner(preset: Optional[str]) -> Optional[str]:
    """The learner name preset ``preset`` trains with (:data:`PRESET_LEARNERS`), or None (the env's entry;
    also for ``preset`` None). ``ValueError`` on an unknown preset."""
    if preset is None:
        return None
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {list(PRESETS)}; got {preset!r}")
    return PRESET_LEARNERS.get(preset)


def preset_config(preset: str, pop_size: int, **overrides: Any) -> EMOSConfig:
    """The :class:`EMOSConfig` of a named preset (``PRESETS``), with ``overrides`` applied on top."""
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {list(PRESETS)}; got {preset!r}")
    values = {k: (pop_size if v == "pop_size" else v) for k, v in PRESETS[preset].items()}
    values.update(overrides)
    return EMOSConfig(pop_size=pop_size, **values)
