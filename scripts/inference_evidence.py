"""Evidence for per-step policy selection at inference (docs/inference.md).

Deterministic steps (training resumes from its checkpoints when re-run):

    python scripts/inference_evidence.py train --seeds 0 1 2 --steps 600000 --out runs/inference
    python scripts/inference_evidence.py train --seeds 0 1 2 --steps 393216 --out runs/inference-warmup
    python scripts/inference_evidence.py evaluate --seeds 0 1 2 --episodes 10 --docs docs

``train`` trains one EMOS population per seed on mo-hopper-2d-v4 (scaled-down warm-up of 12
iterations = 393,216 steps), with a checkpoint folder per seed; with ``--steps 393216`` it stops
at the end of the warm-up (the same networks as the warm-up of the longer run). ``evaluate``
loads the final archives, the final populations and the warm-up populations and measures, over
episodes with a preference that is fixed or switches mid-episode, the scalarised return of
(a) the best single member for the average preference, (b) ``preference`` selection and
(c) ``critic`` selection; it writes ``results.json`` and ``table.md`` into ``--out`` and the
figures into ``DOCS/figures``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch

logger = logging.getLogger("inference_evidence")

ENV_ID = "mo-hopper-2d-v4"
# short names of the two objectives (for scenario names and plots)
OBJECTIVES = {"mo-hopper-2d-v4": ("speed", "height"), "mo-halfcheetah-v4": ("speed", "energy")}
WARMUP_ITERATIONS = {"mo-hopper-2d-v4": 12, "mo-halfcheetah-v4": 8}
TRAIN = dict(pop_size=4, num_envs=4, steps_per_iteration=2048, evolutionary_iterations=8,
             gamma=0.99)
REF_POINT = [-100.0, -100.0]


def cmd_train(args: argparse.Namespace) -> int:
    from emos_plugin import EMOS

    for seed in args.seeds:
        ckpt_dir = Path(args.out) / f"seed{seed}"
        agent = EMOS(args.env, seed=seed, log=False, progress_bar=False, warmup_iterations=WARMUP_ITERATIONS[args.env],
                     **TRAIN)
        t0 = time.time()
        agent.train(args.steps, ref_point=np.array(REF_POINT), checkpoint_dir=ckpt_dir, resume=True)
        logger.info("seed %d: %d steps, %d generations, %.0f s; front %s", seed, agent.global_step, agent.generation,
                    time.time() - t0, np.round(np.array(agent.archive.evaluations), 1).tolist())
    return 0


def scenarios(switch: int, horizon: int, names: tuple = ("speed", "height")) -> dict:
    """name -> (weights at step t, the time-average preference over the horizon); the first is first->second."""
    from emos_plugin.inference import piecewise_schedule

    first, second, balanced = (0.9, 0.1), (0.1, 0.9), (0.5, 0.5)
    a, b = names
    out = {
        f"{a}->{b}": piecewise_schedule([(0, first), (switch, second)]),
        f"{b}->{a}": piecewise_schedule([(0, second), (switch, first)]),
        "balanced (fixed)": piecewise_schedule([(0, balanced)]),
    }
    return {name: (fn, np.mean([fn(t) for t in range(horizon)], axis=0)) for name, fn in out.items()}


def scalarized(rewards: np.ndarray, schedule) -> float:
    """sum_t w(t) . r_t (undiscounted) of one episode's (T, m) raw rewards."""
    weights = np.stack([schedule(t) for t in range(len(rewards))])
    return float((weights * rewards).sum())


METHODS = {"preference": ("preference", 1), "critic": ("critic", 1), "critic, dwell 25": ("critic", 25)}


SETS = {
    # name -> (run folder, members, re-evaluate the members first)
    "final archive": ("out", "archive", False),
    "final population": ("out", "population", False),
    "warm-up population": ("warmup_out", "population", True),
}


def load_population(folder: str, seed: int, members: str, reevaluate: bool):
    from emos_plugin.inference import Population

    pop = Population.from_checkpoint(Path(folder) / f"seed{seed}" / "latest.pt", members=members)
    return pop.reevaluate(episodes=5, seed=500) if reevaluate else pop


def evaluate_population(pop, episodes: int, switch: int) -> dict:
    import mo_gymnasium as mo_gym

    from emos_plugin.inference import PopulationPolicy, preference_choice, rollout

    env = mo_gym.make(pop.env_id)
    seeds = [1000 + e for e in range(episodes)]
    # each member alone (its rewards do not depend on the preference): reused for every scenario
    singles = [[rollout(PopulationPolicy(pop, lambda o, t, p, k=k: k), env, seed=s).rewards for s in seeds]
               for k in range(len(pop))]
    result = {"members": [m.label for m in pop.members], "evaluations": pop.evaluations.tolist(),
              "single_lengths": [[len(r) for r in rs] for rs in singles], "scenarios": {}}
    for name, (schedule, w_avg) in scenarios(switch, 2 * switch, OBJECTIVES[pop.env_id]).items():
        per_member = np.array([[scalarized(r, schedule) for r in rs] for rs in singles])  # (P, E)
        k_avg = preference_choice(pop.evaluations, w_avg)
        k_oracle = int(np.argmax(per_member.mean(axis=1)))
        lengths_of = result["single_lengths"]
        rows = {"single for average preference": {"returns": per_member[k_avg].tolist(), "member": k_avg,
                                                  "lengths": lengths_of[k_avg]},
                "single, best in hindsight": {"returns": per_member[k_oracle].tolist(), "member": k_oracle,
                                              "lengths": lengths_of[k_oracle]}}
        for method, (strategy, dwell) in METHODS.items():
            rets, lengths, switches, used = [], [], [], set()
            for s in seeds:
                policy = PopulationPolicy(pop, strategy, weights=schedule, min_dwell=dwell)
                r = rollout(policy, env, seed=s)
                rets.append(scalarized(r.rewards, schedule))
                lengths.append(len(r.rewards))
                switches.append(policy.switches)
                used |= set(r.acting.tolist())
            rows[method] = {"returns": rets, "lengths": lengths, "switches": switches, "members_used": sorted(used)}
        for row in rows.values():
            row["mean"] = float(np.mean(row["returns"]))
            row["mean_length"] = float(np.mean(row["lengths"]))
        result["scenarios"][name] = rows
    env.close()
    return result


def reward_rates(pop, episodes: int, switch: int) -> dict:
    """Mean per-step rewards (1000, m) over episodes of preference selection first->second, and of the
    members that preference picks for the first and for the second preference alone (NaN after episodes end)."""
    import mo_gymnasium as mo_gym

    from emos_plugin.inference import PopulationPolicy, rollout

    env = mo_gym.make(pop.env_id)
    a, b = OBJECTIVES[pop.env_id]
    schedule = next(iter(scenarios(switch, 2 * switch, (a, b)).values()))[0]
    runs = {"preference selection, switching": lambda: PopulationPolicy(pop, "preference", weights=schedule),
            f"{a} member alone": lambda: PopulationPolicy(pop, "preference", weights=schedule(0)),
            f"{b} member alone": lambda: PopulationPolicy(pop, "preference", weights=schedule(switch))}
    out = {}
    for name, make in runs.items():
        rows, example, lengths = [], None, []
        for e in range(episodes):
            r = rollout(make(), env, seed=1000 + e)
            example = example or r
            lengths.append(len(r.rewards))
            pad = np.full((1000, 2), np.nan)
            pad[:len(r.rewards)] = r.rewards
            rows.append(pad)
        rows = np.stack(rows)
        before = np.nanmean(rows[:, :switch], axis=(0, 1))
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # steps after every episode ended: NaN
            after = np.nanmean(rows[:, switch:], axis=(0, 1))
            rates = np.nanmean(rows, axis=0)
        out[name] = {"rates": rates, "example": example, "lengths": lengths,
                     "rate_before": before.tolist(), "rate_after": after.tolist()}
    env.close()
    return out


def _smooth(series: np.ndarray, window: int) -> np.ndarray:
    kernel = np.ones(window) / window
    valid = np.isfinite(series)
    out = np.convolve(np.where(valid, series, 0.0), kernel, mode="same") / \
        np.maximum(np.convolve(valid.astype(float), kernel, mode="same"), 1e-9)
    out[~valid] = np.nan
    return out


def cmd_evaluate(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from emos_plugin.inference import plot_rollout

    out, figs = Path(args.out), Path(args.docs) / "figures"
    prefix = "inference" if args.env == ENV_ID else "inference-" + args.env.split("-")[1]
    figs.mkdir(parents=True, exist_ok=True)
    results, lines, rate_rows = {}, [], []
    for set_name in args.sets:
        folder_arg, members, reevaluate = SETS[set_name]
        folder = getattr(args, folder_arg)
        results[set_name], all_rates, sizes = {}, {}, {}
        for seed in args.seeds:
            pop = load_population(folder, seed, members, reevaluate)
            res = evaluate_population(pop, args.episodes, args.switch)
            rates = reward_rates(pop, args.episodes, args.switch)
            res["reward_rates"] = {k: {kk: v[kk] for kk in ("lengths", "rate_before", "rate_after")}
                                   for k, v in rates.items()}
            results[set_name][f"seed{seed}"] = res
            logger.info("%s seed %d: %d members; %s", set_name, seed, len(pop),
                        {n: {k: round(v["mean"], 1) for k, v in rows.items()} for n, rows in res["scenarios"].items()})
            for name, data in rates.items():
                rate_rows.append(f"| {set_name} | {seed} | {name} | {np.mean(data['lengths']):.0f} | "
                                 f"{data['rate_before'][0]:.2f} / {data['rate_before'][1]:.2f} | "
                                 f"{data['rate_after'][0]:.2f} / {data['rate_after'][1]:.2f} |")
            all_rates[seed], sizes[seed] = rates, len(pop)
        # figures: reward rates of every seed (one row each); the example episode of the seed with most members
        tag = set_name.replace(" ", "-")
        fig, axes = plt.subplots(len(args.seeds), 2, figsize=(10, 2.6 * len(args.seeds) + 0.6), squeeze=False)
        for row, seed in enumerate(args.seeds):
            rates = all_rates[seed]
            for name, data in rates.items():
                for j in range(2):
                    axes[row, j].plot(np.arange(1000), _smooth(data["rates"][:, j], args.window), label=name)
            for j, title in enumerate([f"{n} reward per step" for n in OBJECTIVES[args.env]]):
                ax = axes[row, j]
                ax.axvline(args.switch, color="k", ls="--", lw=0.8)
                ax.set_title(f"seed {seed} ({sizes[seed]} members): {title}", fontsize=8)
                ax.set_xlim(0, max(max(d["lengths"]) for d in rates.values()) + 10)
                ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=7)
        for ax in axes[-1]:
            ax.set_xlabel("time step")
        fig.suptitle(f"{args.env}, {set_name}: preference (0.9, 0.1) -> (0.1, 0.9) at step {args.switch} "
                     f"({args.episodes} episodes, {args.window}-step moving mean; NaN once every episode ended)", fontsize=9)
        fig.tight_layout()
        fig.savefig(figs / f"{prefix}-reward-rates-{tag}.png", dpi=110)
        plt.close(fig)
        shown = max(args.seeds, key=lambda s_: sizes[s_])
        plot_rollout(all_rates[shown]["preference selection, switching"]["example"],
                     figs / f"{prefix}-switch-episode-{tag}.png",
                     title=f"{set_name}, seed {shown}: preference (0.9, 0.1) -> (0.1, 0.9) at step {args.switch}",
                     objective_names=list(OBJECTIVES[args.env]))
        # table: mean over episodes per seed; mean over seeds (per-seed values)
        first = next(iter(results[set_name].values()))
        names, methods = list(first["scenarios"]), list(first["scenarios"][next(iter(first["scenarios"]))])
        lines += [f"**{set_name}** (members per seed: "
                  f"{', '.join(str(len(r['members'])) for r in results[set_name].values())})", "",
                  "| scenario | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
        for name in names:
            cells = []
            for method in methods:
                vals = [r["scenarios"][name][method]["mean"] for r in results[set_name].values()]
                lens = [r["scenarios"][name][method]["mean_length"] for r in results[set_name].values()]
                cells.append(f"{np.mean(vals):.1f} ({' / '.join(f'{v:.0f}' for v in vals)}) [{np.mean(lens):.0f}]")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines.append("")
        fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.6))
        for ax, name in zip(np.atleast_1d(axes), names):
            for x, method in enumerate(methods):
                vals = [r["scenarios"][name][method]["mean"] for r in results[set_name].values()]
                ax.bar(x, np.mean(vals), color=f"C{x}", alpha=0.6)
                ax.scatter([x] * len(vals), vals, color="k", s=10, zorder=3)
            ax.set_xticks(range(len(methods)), [m.replace(", ", ",\n") for m in methods], fontsize=7, rotation=30)
            ax.set_title(f"{set_name}: {name}", fontsize=9)
            ax.grid(alpha=0.3, axis="y")
        np.atleast_1d(axes)[0].set_ylabel("sum_t w(t) . r_t (mean of 3 seeds, dots: seeds)", fontsize=8)
        fig.tight_layout()
        fig.savefig(figs / f"{prefix}-comparison-{set_name.replace(' ', '-')}.png", dpi=110)
        plt.close(fig)
    lines += [f"| set | seed | run | mean episode length | reward/step before switch ({' / '.join(OBJECTIVES[args.env])}) | "
              "after switch |", "|---|---|---|---|---|---|", *rate_rows]
    table = "\n".join(lines)
    (out / "table.md").write_text(table + "\n")
    (out / "results.json").write_text(json.dumps({"env": args.env, "episodes": args.episodes, "switch_step": args.switch,
                                                  "train": {**TRAIN, "warmup_iterations": WARMUP_ITERATIONS[args.env]},
                                                  "results": results}, indent=2))
    logger.info("\n%s", table)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("train", help="train one population per seed (resumes from its checkpoint)")
    p.add_argument("--env", default=ENV_ID)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=600_000)
    p.add_argument("--out", default="runs/inference")
    p.set_defaults(func=cmd_train)
    p = sub.add_parser("evaluate", help="compare single members, preference and critic selection; table and figures")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--out", default="runs/inference", help="folder of the full runs (seedS/latest.pt); results go here")
    p.add_argument("--warmup-out", default="runs/inference-warmup", help="folder of the warm-up-only runs")
    p.add_argument("--env", default=ENV_ID, choices=list(OBJECTIVES), help="environment the runs were trained on")
    p.add_argument("--docs", default="docs", help="folder of the figures (DOCS/figures)")
    p.add_argument("--episodes", type=int, default=5, help="episodes per method, scenario and seed")
    p.add_argument("--switch", type=int, default=100, help="step at which the preference changes")
    p.add_argument("--sets", nargs="+", default=list(SETS), choices=list(SETS), help="populations to compare")
    p.add_argument("--window", type=int, default=50, help="moving-mean window of the reward-rate figure")
    p.set_defaults(func=cmd_evaluate)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(1)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
