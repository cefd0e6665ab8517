"""Report and exports of a ``python -m benchmarks tune`` study: trials table, best trial, figures, variant files."""

from __future__ import annotations

import json
import logging
import math
import re
from dataclasses import fields
from pathlib import Path

from benchmarks.config import CONFIG_DIR, LEARNER_FROM
from benchmarks.space import nest_params
from benchmarks.tune import RESOLVED, done_trials, open_storage, quiet_experimental

logger = logging.getLogger(__name__)
TUNED_FILE = CONFIG_DIR / "tuned.toml"


# ------------------------------------------------------------------------------------------ report
def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def trials_table(study, limit: int | None = None) -> str:
    """Markdown table of the trials (best first when ``limit`` is given, else by number)."""
    trials = study.get_trials(deepcopy=False)
    names = sorted({k for t in trials for k in t.params})
    retried_as = {t.system_attrs["failed_trial"]: t.number for t in trials if "failed_trial" in t.system_attrs}
    if limit is not None:
        done = [t for t in trials if t.value is not None]
        trials = sorted(done, key=lambda t: -t.value)[:limit]
    head = ["trial", "state", "hypervolume", *names, "minutes", "note"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for t in trials:
        last = t.last_step
        note = t.user_attrs.get("error") or ""
        if t.state.name == "PRUNED" and last is not None:
            note = f"pruned at step {last} (HV {t.intermediate_values[last]:.4g})"
        elif "failed_trial" in t.system_attrs:
            note = f"retry of trial {t.system_attrs['failed_trial']}"
        elif t.number in retried_as and not note:
            note = f"left running by a killed process: failed by its heartbeat, retried as trial {retried_as[t.number]}"
        minutes = (t.datetime_complete - t.datetime_start).total_seconds() / 60 \
            if t.datetime_complete and t.datetime_start else None
        cells = [t.number, t.state.name, "" if t.value is None else f"{t.value:.6g}",
                 *[_fmt(t.params[n]) if n in t.params else "" for n in names],
                 "" if minutes is None else f"{minutes:.1f}", str(note).replace("|", "/")[:140]]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines)


def best_text(study) -> str:
    """The best trial's number, value and parameters, and the top trials (the CLI's report)."""
    import optuna

    done = [t for t in study.get_trials(deepcopy=False) if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        return f"study {study.study_name!r}: no complete trial yet ({len(study.trials)} trials)"
    best = study.best_trial
    params = ", ".join(f"{k}={_fmt(v)}" for k, v in best.params.items())
    return (f"study {study.study_name!r}: {done_trials(study)} trials done, {len(done)} complete\n"
            f"best: trial {best.number}, hypervolume {best.value:.6g}: {params}\n\n"
            f"top trials:\n{trials_table(study, limit=5)}")


def write_figures(study, out: Path) -> dict[str, str]:
    """Optuna's optimization history and parameter importances (matplotlib; PED-ANOVA, Optuna's default,
    with fANOVA as fallback): ``{file: caption}`` of the figures drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.importance import FanovaImportanceEvaluator
    from optuna.visualization import matplotlib as ovm

    out.mkdir(parents=True, exist_ok=True)
    written: dict[str, str] = {}
    plots = [("optimization_history.png", "optimization history", lambda: ovm.plot_optimization_history(study)),
             ("param_importances.png", "parameter importances (PED-ANOVA, Optuna's default evaluator)",
              lambda: ovm.plot_param_importances(study)),
             ("param_importances.png", "parameter importances (fANOVA; PED-ANOVA failed)",
              lambda: ovm.plot_param_importances(study, evaluator=FanovaImportanceEvaluator(seed=0)))]
    with quiet_experimental():
        for fname, caption, plot in plots:
            if fname in written:
                continue
            try:
                ax = plot()
            except Exception as err:  # e.g. too few complete trials for importances
                logger.warning("figure %s (%s) not drawn: %s: %s", fname, caption, type(err).__name__, err)
                continue
            ax.figure.set_size_inches(7, 4.5)
            ax.figure.tight_layout()
            ax.figure.savefig(out / fname, dpi=110)
            plt.close(ax.figure)
            written[fname] = caption
    return written


def write_report(study, out: Path) -> Path:
    """``trials.md`` (all trials + best) and the figures into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    figures = write_figures(study, out)
    text = f"# Study {study.study_name}\n\n```\n{best_text(study)}\n```\n\n## All trials\n\n{trials_table(study)}\n"
    text += "".join(f"\n{caption}:\n\n![{caption}]({f})\n" for f, caption in figures.items())
    (out / "trials.md").write_text(text)
    return out / "trials.md"


# -------------------------------------------------------------------------------------- variant file
def _toml_value(value, exact: bool = False) -> str:
    """``value`` as TOML; floats to 6 significant digits (``exact``: as stored)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot write {value!r} to TOML")
        return repr(value if exact else float(f"{value:.6g}"))
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(str(value))


def learner_table(params: dict) -> dict:
    """``params`` with every flat learner field (``steps_per_iteration``, ``update_epochs``, ...) moved into its
    ``learner`` table: a written variant is then a learner, and a spec of it that sets no rollout of its own
    keeps the trial's warm-up and generations in env steps (benchmarks.schedule)."""
    from emos_plugin.learner import LearnerConfig

    names = {f.name for f in fields(LearnerConfig)}
    flat = {k: v for k, v in params.items() if k in names}
    out = {k: v for k, v in params.items() if k not in names}
    if flat or "learner" in params:
        out["learner"] = {**flat, **dict(params.get("learner") or {})}
    return out


def pinned_learner(resolved: dict) -> dict:
    """A resolved learner (LearnerConfig fields) as a ``learner`` table that builds exactly it on every env:
    ``from = "morl-baselines"`` and every field, a field that is None left out (TOML has no null) when
    LearnerConfig's default is None too; ``ValueError`` naming a None field whose default is not."""
    from emos_plugin.learner import LearnerConfig

    defaults = LearnerConfig().to_dict()
    bad = [k for k, v in resolved.items() if v is None and defaults.get(k) is not None]
    if bad:
        raise ValueError(f"cannot write the learner's {', '.join(bad)} = None as TOML (the default is not None)")
    return {LEARNER_FROM: "morl-baselines", **{k: v for k, v in resolved.items() if v is not None}}


def write_variant(study, variant: str, url: str, command: str, path: Path = TUNED_FILE,
                  base: str | list[str] = "emos") -> Path:
    """The best trial's parameters as ``[variants.VARIANT]`` of ``path`` (other variants of the file kept);
    ``base`` is one algorithm or a list (a variant of each). The learner the study recorded (its resolved
    configuration) is written in full, the trial's learner values over it, so the variant trains the trial's
    learner even after the env's ``LEARNER_PRESETS`` entry changes."""
    best = study.best_trial
    settings = study.user_attrs.get("tune", {})
    blocks = read_variant_blocks(path)
    lines = [f"# tuned variant: {variant}",
             f"# study {study.study_name!r} in {url}: trial {best.number}, final hypervolume {best.value:.6g}",
             f"# budget {settings.get('budget')}, preset {settings.get('preset')}, seed {settings.get('seed')}, "
             f"env {settings.get('env')}; use it with the same preset: --algos "
             + " ".join(f"{b}@{variant}" for b in ([base] if isinstance(base, str) else base))
             + (f" --preset {settings['preset']}" if settings.get("preset") else ""),
             f"# command: {command}",
             f"[variants.{variant}]", f"base = {_toml_value(base)}"]
    nested = learner_table(nest_params(best.params))
    resolved = (settings.get(RESOLVED) or {}).get("learner")
    if resolved:  # every field of the learner the trials trained with, under the trial's own values
        nested["learner"] = {**pinned_learner(resolved), **(nested.get("learner") or {})}
        lines.append("# learner: the one the study's trials trained with (its resolved configuration), whatever "
                     "the env's LEARNER_PRESETS entry later holds")
    else:
        lines.append("# learner: not recorded by the study, so the base's learner when the variant runs")
    lines += [f"{k} = {_toml_value(v)}" for k, v in nested.items() if k != "learner"]
    if "learner" in nested:
        lines.append("learner = { " + ", ".join(f"{k} = {_toml_value(v, exact=bool(resolved))}"
                                               for k, v in nested["learner"].items()) + " }")
    blocks[variant] = "\n".join(lines) + "\n"
    header = ("# Runner variants written by `python -m benchmarks tune` (the best trial of a study); loaded with\n"
              "# configs/algorithms.toml's [variants]. Re-running a study's report rewrites its block.\n")
    path.write_text(header + "".join(f"\n{blocks[k]}" for k in sorted(blocks)))
    return path


def write_start_points(study, k: int, path: Path, url: str) -> list[int]:
    """The ``k`` best complete trials' parameters as a start-point file (``tune --enqueue``, exact values), e.g.
    the finalists of a cheap first stage for a longer study; returns their trial numbers."""
    from optuna.trial import TrialState

    done = sorted((t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))),
                  key=lambda t: t.value, reverse=True)[:k]
    if not done:
        raise ValueError(f"study {study.study_name!r} has no complete trial to export")
    shown = {k: v for k, v in study.user_attrs.get("tune", {}).items() if k not in ("space", RESOLVED)}
    lines = [f"# The {len(done)} best complete trials of study {study.study_name!r} in {url}",
             f"# (settings: {json.dumps(shown)})",
             "# as start points of another study: python -m benchmarks tune ... --enqueue THIS_FILE"]
    for t in done:
        lines += ["", f"# trial {t.number}: final hypervolume {t.value:.6g}", "[[trial]]"]
        lines += [f"{json.dumps(name)} = {_toml_value(value, exact=True)}" for name, value in sorted(t.params.items())]
    path.write_text("\n".join(lines) + "\n")
    return [t.number for t in done]


def read_variant_blocks(path: Path) -> dict[str, str]:
    """``{variant: text}`` of a tuned-variants file (empty when it does not exist)."""
    if not path.exists():
        return {}
    parts = re.split(r"(?m)^(?=# tuned variant: )", path.read_text())
    return {re.match(r"# tuned variant: (\S+)", p).group(1): p.rstrip("\n") + "\n"
            for p in parts if p.startswith("# tuned variant: ")}


def load_study_for_report(url: str, name: str):
    """An existing study (``ValueError`` naming the known ones if absent)."""
    import optuna

    storage = open_storage(url)
    names = [s.study_name for s in storage.get_all_studies()]
    if name not in names:
        raise ValueError(f"--storage {url!r} has no study {name!r}; studies: {names}")
    return optuna.load_study(study_name=name, storage=storage)
