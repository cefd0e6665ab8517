"""Command line: ``python -m benchmarks run ...``, ``report EXPERIMENT|DIR``, ``ablation EXPERIMENT|DIR``,
``migrate DIR``, ``tune ...`` and ``drain OUT``."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from benchmarks.config import (parse_overrides, parse_protocol, resolve_algo, resolve_env, resolved_config,
                               validate_spec)
from benchmarks.registry import algorithm_names

logger = logging.getLogger("benchmarks")
DEFAULT_EVAL_POINTS = 5


def _positive(kind):
    def parse(text: str):
        value = kind(text)
        if value <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0; got {text}")
        return value
    return parse


def add_run_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a grid of algorithms x envs x seeds under one budget and protocol")
    p.add_argument("--algos", nargs="+", required=True, metavar="ALGO",
                   help=f"any of {algorithm_names()}; a named variant as BASE@NAME (configs/algorithms.toml)")
    p.add_argument("--envs", nargs="+", required=True, metavar="ENV_ID", help="continuous-action MO-Gymnasium env ids")
    p.add_argument("--seeds", nargs="+", type=int, default=[0], metavar="SEED")
    budget = p.add_mutually_exclusive_group(required=True)
    budget.add_argument("--steps", type=_positive(int), help="budget: environment steps per run")
    budget.add_argument("--minutes", type=_positive(float), help="budget: training wall-clock minutes per run "
                        "(evaluation time excluded)")
    p.add_argument("--out", required=True, help="results folder (re-running skips finished runs of the same code)")
    p.add_argument("--run-timeout", type=_positive(float), default=None, metavar="MINUTES",
                   help="kill a run after this many minutes and record it as 'timeout' (local backend; "
                        "default: none for --steps, 2 x budget + 10 for --minutes)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray instance)")
    p.add_argument("--workers", type=_positive(int), default=None, help="parallel runs (default: CPU count)")
    p.add_argument("--preset", default=None, help="hyperparameter preset of configs/algorithms.toml (e.g. laptop)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="ALGO.KEY=VALUE",
                   help="override a hyperparameter, e.g. emos.novelty_k=5 (repeatable)")
    p.add_argument("--ref-point", nargs="+", type=float, default=None,
                   help="hypervolume reference point for every env (default: the env preset, else -100 each)")
    p.add_argument("--protocol", dest="protocol", action="append", default=[], metavar="KEY=VALUE",
                   help="override a protocol setting of configs/envs.toml for every env, e.g. "
                        "num_conditioned_weights=20 (repeatable)")
    p.add_argument("--eval-every-steps", type=_positive(int), default=None)
    p.add_argument("--eval-every-seconds", type=_positive(float), default=None,
                   help=f"default: budget / {DEFAULT_EVAL_POINTS} in the budget's unit")
    p.add_argument("--wandb-mode", choices=["offline", "online", "disabled"], default=None,
                   help="default: $WANDB_MODE, else offline")
    p.add_argument("--wandb-project", default="emos-benchmark")
    p.add_argument("--wandb-entity", default=None)
    p.add_argument("--tag", dest="tags", action="append", default=[], help="extra wandb tag (repeatable)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_run)


def add_report_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="figures and markdown tables of an experiment or of results folders")
    p.add_argument("dir", nargs="+", metavar="EXPERIMENT|DIR",
                   help="an experiment of benchmarks/experiments.toml, or results folder(s) of `run`; a run in "
                        "several: the last folder's")
    p.add_argument("--out", default=None, help="report folder (default: the experiment's report, else the last "
                                               "DIR/report)")
    p.add_argument("--headline", default=None, metavar="BUDGET",
                   help="headline budget of the primary comparisons, e.g. steps1000000 (default: the experiment's, "
                        "else the largest budget EMOS ran at)")
    p.add_argument("--thesis-curves", default=None, help="folder of the thesis's curves (default: shared reference)")
    p.add_argument("--igd-reference", default=None, metavar="JSON",
                   help="fixed IGD reference fronts {env: [[...], ...]} (e.g. another report's igd_reference.json); "
                        "default: the union of the final fronts of every run at each env's largest budget")
    p.set_defaults(func=cmd_report)


def build_tasks(args: argparse.Namespace, command: str = "") -> list:
    """Validate the arguments and expand the grid into :class:`RunTask` s (errors name the parameter)."""
    import os

    from benchmarks.provenance import code_version
    from benchmarks.runner import RunTask

    overrides = parse_overrides(args.overrides)
    bad = sorted(set(overrides) - set(algorithm_names()) - set(a for a in args.algos))
    if bad:
        raise ValueError(f"--set names unknown algorithm(s) {bad}; known: {algorithm_names()}")
    specs = [resolve_algo(a, args.preset, overrides) for a in dict.fromkeys(args.algos)]
    for spec in specs:  # every key of the grid, before the first run
        validate_spec(spec, overrides)
    envs = [resolve_env(e, args.ref_point, protocol=parse_protocol(args.protocol)) for e in dict.fromkeys(args.envs)]
    if args.eval_every_steps is None and args.eval_every_seconds is None:
        if args.steps is not None:
            args.eval_every_steps = max(1, args.steps // DEFAULT_EVAL_POINTS)
        else:
            args.eval_every_seconds = args.minutes * 60 / DEFAULT_EVAL_POINTS
    timeout = args.run_timeout
    if timeout is None and args.minutes is not None:
        timeout = 2 * args.minutes + 10
    mode = args.wandb_mode or os.environ.get("WANDB_MODE") or "offline"
    wandb_dir = str(Path(args.out).resolve())
    return [RunTask(algo=s, env=e, seed=seed, steps=args.steps, minutes=args.minutes,
                    eval_every_steps=args.eval_every_steps, eval_every_seconds=args.eval_every_seconds,
                    wandb_mode=mode, wandb_project=args.wandb_project, wandb_entity=args.wandb_entity,
                    wandb_dir=wandb_dir, extra_tags=tuple(args.tags), code=code_version(), command=command,
                    timeout_minutes=timeout)
            for e in envs for s in specs for seed in dict.fromkeys(args.seeds)]


def cmd_run(args: argparse.Namespace) -> int:
    from benchmarks.store import grid_lock

    if args.address and args.backend != "ray":
        raise ValueError("--address needs --backend ray")
    from emos_plugin.preflight import check_output_dir

    tasks = build_tasks(args, args.command_line)  # env ids and every setting of the grid are checked first
    check_output_dir(args.out, "--out")
    if tasks and tasks[0].wandb_mode != "disabled":
        check_output_dir(Path(args.out) / "wandb", "--out (its wandb folder)")
    if tasks and tasks[0].code["dirty"]:
        logger.warning("the work tree has uncommitted changes: run ids carry %s", tasks[0].code["tag"])
    with grid_lock(args.out):  # one grid per results folder at a time
        return _run_grid(args, tasks)


def _run_grid(args: argparse.Namespace, tasks: list) -> int:
    from benchmarks.backends import GridInterrupted, run_local, run_ray
    from benchmarks.store import ResultsStore

    store = ResultsStore(args.out)
    if store.drain_requested():  # left by a grid that ended before it saw the request
        logger.warning("removing a stale drain request (%s)", store.drain_file)
        store.drain_file.unlink()
    todo = [t for t in tasks if not store.is_finished(t.run_id)]
    logger.info("%d runs in the grid, %d already finished, %d to run", len(tasks), len(tasks) - len(todo), len(todo))
    try:
        if args.backend == "ray":
            records = run_ray(todo, store, args.address, args.workers, not args.no_progress)
        else:
            records = run_local(todo, store, args.workers, not args.no_progress)
    except GridInterrupted as err:
        store.write_tables()
        logger.error("grid stopped by %s; in-flight runs recorded as interrupted; re-run the same command to "
                     "resume", err)
        return 128 + err.signum
    finally:
        store.drain_file.unlink(missing_ok=True)
    store.write_tables()
    failed = [r for r in records if r["status"] != "finished"]
    for r in failed:
        logger.error("failed: %s: %s", r["run_id"], r.get("error"))
    left = len(todo) - len(records)
    logger.info("%d finished, %d failed%s; results in %s", len(records) - len(failed), len(failed),
                f", {left} not started (drained)" if left else "", args.out)
    return 1 if failed else 0


def add_drain_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("drain", help="let the grid running on a results folder finish its in-flight runs and "
                                     "start no new one (re-run its command to resume the rest)")
    p.add_argument("out", metavar="OUT", help="the --out folder of the running grid")
    p.set_defaults(func=cmd_drain)


def cmd_drain(args: argparse.Namespace) -> int:
    from benchmarks.store import request_drain

    path = request_drain(args.out)
    logger.info("drain requested (%s): the grid starts no new run and ends once its in-flight runs are recorded",
                path)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from benchmarks.experiments import default_out, resolve
    from benchmarks.report import build_report

    dirs, exp = resolve(args.dir)
    out = build_report(dirs, args.out or default_out(exp, "report"), args.thesis_curves, args.igd_reference,
                       args.headline or (exp.headline if exp else None), exp.name if exp else None,
                       exp.emos if exp else None, exp.control if exp else None,
                       exp.cross_budget if exp else (), exp.focus if exp else ("emos",))
    logger.info("report written to %s", out)
    return 0


def add_ablation_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ablation", help="per-seed ablation tables against the independent-MOPPO control")
    p.add_argument("dir", nargs="+", metavar="EXPERIMENT|DIR",
                   help="an experiment of benchmarks/experiments.toml, or results folder(s) of `run` (a run found "
                        "in several: the last folder's)")
    p.add_argument("--out", default=None, help="markdown file to write (e.g. docs/ablation-results.md; default: "
                                               "the experiment's ablation file)")
    p.add_argument("--figures", default=None, help="folder of the curve figures (default: the experiment's, else "
                                                   "OUT's folder/figures)")
    p.add_argument("--thesis-curves", default=None, help="folder of the thesis's curves (default: shared reference)")
    p.set_defaults(func=cmd_ablation)


def cmd_ablation(args: argparse.Namespace) -> int:
    from benchmarks.ablation import build_ablation
    from benchmarks.experiments import default_out, resolve

    dirs, exp = resolve(args.dir)
    out = args.out or default_out(exp, "ablation")
    if out is None:
        raise ValueError("ablation needs --out FILE (the experiment names no ablation file)" if exp else
                         "ablation of results folders needs --out FILE")
    out = build_ablation(dirs, out, args.figures or default_out(exp, "figures"), args.thesis_curves,
                         emos=exp.emos if exp else None, control=exp.control if exp else None)
    logger.info("ablation tables written to %s", out)
    return 0


def add_migrate_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("migrate", help="mark the fields older records lack as unknown (null, listed in the "
                                       "record's \"missing\"), in place; nothing is estimated")
    p.add_argument("dir", nargs="+", metavar="DIR", help="results folder(s) of `run`")
    p.set_defaults(func=cmd_migrate)


def cmd_migrate(args: argparse.Namespace) -> int:
    from benchmarks.migrate import migrate_folder

    for d in args.dir:
        logger.info("%s: %d records migrated", d, migrate_folder(d))
    return 0


def add_tune_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune", help="Optuna study over EMOS's parameters (thesis 6.1.2); resumable from its storage",
                       description="Each trial is one benchmark run (the protocol of `run`) with parameters drawn "
                                   "from the search space; its value is the final hypervolume, its intermediate "
                                   "hypervolumes feed a median pruner. Re-running the same command continues the "
                                   "study (trials a killed run left running are failed and retried). At the end the "
                                   "best parameters are printed and written as the runner variant "
                                   "emos@tuned-ENV (configs/tuned.toml).")
    p.add_argument("--algo", default="emos", choices=["emos", "moppo-indep"],
                   help="algorithm to tune: EMOS, or its control moppo-indep (the learner: its variant serves both)")
    p.add_argument("--env", required=True, metavar="ENV_ID", help="continuous-action MO-Gymnasium env id")
    p.add_argument("--trials", type=_positive(int), default=None,
                   help="(required unless --report) trials to have done (complete, pruned or failed), counting those already in the study; with several workers up to workers - 1 more")
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--steps", type=_positive(int), help="budget of every trial: environment steps")
    budget.add_argument("--minutes", type=_positive(float), help="budget of every trial: training minutes")
    p.add_argument("--storage", required=True, metavar="URL", help="Optuna storage, e.g. sqlite:///benchmarks/tuning/emos-hopper.db")
    p.add_argument("--study-name", default=None, help="default: ALGO-ENV-BUDGET[-PRESET]")
    p.add_argument("--sampler", choices=["tpe", "grid"], default="tpe",
                   help="tpe (Bayesian optimisation) or grid (the space file's grid values)")
    p.add_argument("--space", default=None, metavar="FILE",
                   help="search-space TOML (default: configs/tune_space.toml; for moppo-indep configs/tune_space_learner.toml)")
    p.add_argument("--preset", default=None, help="hyperparameter preset of configs/algorithms.toml (e.g. laptop)")
    p.add_argument("--seed", type=int, default=0, help="seed of every trial's run and of the sampler")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="ALGO.KEY=VALUE",
                   help="fix a hyperparameter of every trial's base, e.g. moppo-indep.budget_counts_evaluations=true "
                        "(repeatable; part of the study's settings: a resumed study must give the same)")
    p.add_argument("--workers", type=_positive(int), default=1,
                   help="processes running trials at once on the same storage (default 1)")
    p.add_argument("--enqueue", default=None, metavar="FILE",
                   help="TOML of [[trial]] tables, full points of the space (e.g. a known good learner), run "
                        "first, each once per study (e.g. benchmarks/configs/tune_start_hopper.toml)")
    p.add_argument("--startup-trials", type=_positive(int), default=None,
                   help="random trials before TPE and the pruner act (default: trials // 3, 2 to 10)")
    p.add_argument("--ref-point", nargs="+", type=float, default=None, help="hypervolume reference point")
    p.add_argument("--protocol", dest="protocol", action="append", default=[], metavar="KEY=VALUE",
                   help="override a protocol setting of configs/envs.toml (repeatable)")
    p.add_argument("--eval-points", type=_positive(int), default=DEFAULT_EVAL_POINTS,
                   help=f"intermediate evaluations per trial, the pruner's steps (default {DEFAULT_EVAL_POINTS})")
    p.add_argument("--report", action="store_true", help="run no trial: report the study and write its variant")
    p.add_argument("--report-dir", default=None, help="also write trials.md and Optuna's figures there")
    p.add_argument("--export-top", nargs=2, default=None, metavar=("K", "FILE"),
                   help="write the K best complete trials as a start-point file (--enqueue of a longer study)")
    p.add_argument("--variant", default=None, help="name of the written runner variant (default: tuned-ENV)")
    p.add_argument("--variant-file", default=None, help="variants file (default: configs/tuned.toml)")
    p.set_defaults(func=cmd_tune)


def cmd_tune(args: argparse.Namespace) -> int:
    """Validate everything, then run (or only report) the study; print the best trial."""
    import optuna

    from benchmarks import tune, tune_report
    from benchmarks.provenance import code_version
    from benchmarks.space import LEARNER_SPACE, grid_space, load_space, load_start_points

    optuna.logging.disable_default_handler()  # Optuna's trial lines go through this CLI's logging, once
    optuna.logging.enable_propagation()

    if args.steps is None and args.minutes is None:
        raise ValueError("tune needs a budget: --steps S or --minutes M")
    if args.trials is None and not args.report:
        raise ValueError("tune needs --trials N (or --report)")
    space = load_space(args.space or (LEARNER_SPACE if args.algo == "moppo-indep" else None), args.algo)
    if args.sampler == "grid":
        grid_space(space)
    start_points = load_start_points(args.enqueue, space) if args.enqueue else []
    top = None
    if args.export_top:
        k, top_file = args.export_top
        if not k.isdigit() or int(k) < 1:
            raise ValueError(f"--export-top K FILE: K must be an integer >= 1; got {k!r}")
        if not Path(top_file).parent.is_dir():
            raise ValueError(f"--export-top K FILE: the folder of {top_file!r} does not exist")
        top = (int(k), Path(top_file))
    overrides = parse_overrides(args.overrides)
    if set(overrides) - {args.algo}:
        raise ValueError(f"--set of tune fixes the tuned algorithm's base: only {args.algo}.KEY=VALUE; got "
                         f"{sorted(set(overrides) - {args.algo})}")
    base = resolve_algo(args.algo, args.preset, overrides)
    validate_spec(base, overrides)
    env = resolve_env(args.env, args.ref_point, protocol=parse_protocol(args.protocol))
    budget_tag = f"steps{args.steps}" if args.steps is not None else f"min{args.minutes:g}"
    name = args.study_name or "-".join([args.algo, args.env, budget_tag] + ([args.preset] if args.preset else []))
    settings = tune.study_settings(args.algo, args.env, budget_tag, args.preset, args.seed, space, args.sampler,
                                   overrides.get(args.algo),
                                   {**resolved_config(base, args.env), tune.PROTOCOL: tune.protocol_settings(env)})
    tune.check_storage(args.storage)
    if args.report:
        study = tune_report.load_study_for_report(args.storage, name)
    else:
        every_steps = max(1, args.steps // args.eval_points) if args.steps else None
        every_s = args.minutes * 60 / args.eval_points if args.minutes else None
        objective = tune.Objective(base=base, env=env, space=tuple(space), seed=args.seed, steps=args.steps,
                                   minutes=args.minutes, eval_every_steps=every_steps, eval_every_seconds=every_s,
                                   command=args.command_line, code=code_version())
        study = tune.run_study(args.storage, name, objective, settings, args.trials, args.workers, args.startup_trials,
                               start_points=tuple(start_points))
    print(tune_report.best_text(study))
    if any(t.state.name == "COMPLETE" for t in study.trials):
        # the control's tuned learner is a variant of EMOS too (tuning the control favours no operator)
        learner = args.algo == "moppo-indep"
        variant = args.variant or (f"learner-{args.env}" if learner else f"tuned-{args.env}")
        bases = ["moppo-indep", "emos"] if learner else args.algo
        path = tune_report.write_variant(study, variant, args.storage, args.command_line,
                                         Path(args.variant_file) if args.variant_file else tune_report.TUNED_FILE,
                                         bases)
        names = " ".join(f"{b}@{variant}" for b in ([bases] if isinstance(bases, str) else bases))
        print(f"\nbest parameters written as --algos {names} to {path}")
    if top is not None:
        numbers = tune_report.write_start_points(study, top[0], top[1], args.storage)
        print(f"trials {numbers} written as start points to {top[1]}")
    if args.report_dir:
        print(f"report: {tune_report.write_report(study, Path(args.report_dir))}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    add_run_parser(sub)
    add_report_parser(sub)
    add_ablation_parser(sub)
    add_migrate_parser(sub)
    add_tune_parser(sub)
    add_drain_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from benchmarks.provenance import command_line

    parser = build_parser()
    args = parser.parse_args(argv)
    args.command_line = command_line(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except ValueError as err:
        parser.exit(2, f"{parser.prog}: error: {err}\n")


if __name__ == "__main__":
    sys.exit(main())
