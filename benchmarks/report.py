"""``python -m benchmarks report DIR``: curves with 95% CI bands, best fronts and markdown tables."""

from __future__ import annotations

import json
import logging
import re
from collections import defaultdict
from pathlib import Path

import numpy as np

from benchmarks.archive import rule_table
from benchmarks.config import load_toml
from benchmarks.crossbudget import check_pairs, cross_budget_section
from benchmarks.family import budget_key as _budget_key
from benchmarks.family import build_family, family_section
from benchmarks.generations import selection_table
from benchmarks.populations import population_table
from benchmarks.protocol import igd_to, pareto_front
from benchmarks.provenance import stack_versions
from benchmarks.store import ResultsStore, atomic_write_text
from benchmarks.tables import candidates_note, curve_label, paired_table, runs_table, summary_table, t_critical
from benchmarks.truncation import truncation_table

logger = logging.getLogger(__name__)
THESIS_DIR = Path(__file__).resolve().parents[2] / "shared" / "reference" / "thesis-curves"
CURVE_METRICS = {"hypervolume": ("HV", "hypervolume"), "eum": ("EUM", "EUM"), "sparsity": ("sparsity", "sparsity")}
THESIS_ALGOS = {"EMOS": "emos", "PGMORL": "pgmorl", "CAPQL": "capql"}
EMOS_ALGOS = ("emos", "moppo-indep")  # the algorithms whose records store EMOS's configuration
THESIS_COLUMN = {"hypervolume": "eval/hypervolume", "eum": "eval/eum", "sparsity": "eval/sparsity"}


def band(curves: list[tuple[np.ndarray, np.ndarray]], num: int = 60) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and 95% CI half-width over seeds on a common x grid.

    Each seed's curve is interpolated linearly inside its own x range; a grid point gets a value
    where at least min(2, seeds) seeds cover it (NaN elsewhere), so runs that log at different
    steps still overlap.
    """
    lo = min(x.min() for x, _ in curves)
    hi = max(x.max() for x, _ in curves)
    grid = np.unique(np.concatenate([np.linspace(lo, hi, num), *[x for x, _ in curves]]))
    ys = np.array([np.where((grid >= x.min()) & (grid <= x.max()), np.interp(grid, x, y), np.nan) for x, y in curves])
    count = np.isfinite(ys).sum(axis=0)
    enough = count >= min(2, len(curves))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(enough, np.nanmean(np.where(np.isfinite(ys), ys, np.nan), axis=0), np.nan)
        std = np.array([np.std(c[np.isfinite(c)], ddof=1) if np.isfinite(c).sum() > 1 else np.nan for c in ys.T])
        half = np.array([t_critical(int(n)) for n in count]) * std / np.sqrt(np.maximum(count, 1))
    half = np.where(enough, half, np.nan)
    return grid, mean, half


def load_thesis(folder: Path, algo: str, metric: str, env_key: str) -> tuple[np.ndarray, np.ndarray] | None:
    """The thesis's mean-over-seeds curve (steps, values), or None when not published."""
    name = {"hypervolume": "HV", "eum": "EUM", "sparsity": "sparsity"}[metric]
    path = folder / f"{algo}-{name}-{env_key}.csv"
    if not path.exists():
        return None
    import pandas as pd

    df = pd.read_csv(path)
    col = [c for c in df.columns if re.search(re.escape(THESIS_COLUMN[metric]) + r"$", c)]
    if not col:
        return None
    df = df[["global_step", col[0]]].dropna()
    return df["global_step"].to_numpy(float), df[col[0]].to_numpy(float)


def _run_row(r: dict) -> dict:
    return {"run_id": r["run_id"], "label": r["task"]["label"], "env": r["task"]["env"]["env_id"],
            "seed": r["task"]["seed"], "budget": r["task"]["budget_tag"],
            "steps_per_second": r.get("steps_per_second"), "global_step": r.get("global_step"),
            "train_steps": r.get("train_steps"),
            "eval_steps": r.get("eval_steps", (r.get("algo_summary") or {}).get("eval_steps")),
            "train_seconds": r.get("train_seconds"), "peak_rss_mb": r.get("peak_rss_mb"),
            "load_1min_mean": r.get("load_1min_mean", float("nan")),
            "commit": (r.get("code") or {}).get("commit"), "dirty": (r.get("code") or {}).get("dirty"),
            "ended_before_budget": bool(r.get("ended_before_budget", False))}


def _load(dirs: Path | str | list):
    """Finished records, evaluation rows and run table of one or several results folders.

    A (configuration, env, seed, budget) found in more than one folder is taken from the last folder
    that has it (logged), so a later folder can replace or complete an earlier one.
    """
    import pandas as pd

    dirs = [dirs] if isinstance(dirs, (str, Path)) else list(dirs)
    chosen: dict[tuple, dict] = {}
    for d in dirs:
        if not (Path(d) / "runs").is_dir():  # checked before ResultsStore, which would create it
            raise ValueError(f"DIR {d} is not a results folder (no runs/ inside)")
        records = [r for r in ResultsStore(Path(d)).records() if r.get("status") == "finished"]
        if not records:
            raise ValueError(f"no finished runs in {d}/runs")
        for r in records:
            key = (r["task"]["label"], r["task"]["env"]["env_id"], int(r["task"]["seed"]), r["task"]["budget_tag"])
            if key in chosen:
                logger.warning("%s seed %d on %s (%s): using %s (also in an earlier folder)", key[0], key[2], key[1],
                               key[3], d)
            chosen[key] = r
    records = list(chosen.values())
    check_same_configuration(records)
    ev = pd.DataFrame([e for r in records for e in r["evaluations"]])
    return records, ev, pd.DataFrame([_run_row(r) for r in records])


def check_same_configuration(records: list[dict]) -> None:
    """Refuse records that one label would merge although they ran different resolved configurations.

    Compares ``algo_summary["config"]`` (EMOS's resolved :class:`~emos_plugin.EMOSConfig`, in records since
    it was recorded) of the records of each (label, env, budget), on the keys both have: e.g. the same
    label before and after a default changed. A field an EMOS record predates (or every field, for a record
    of EMOS or its control without a stored config) counts as what that code ran
    (:func:`emos_plugin.config.recorded_config`: env_stack "per-env"), so records of the per-env default are
    not merged with those of the vector one. Raises ``ValueError`` naming the label, the key and the values.
    """
    from emos_plugin.config import recorded_config

    seen: dict[tuple, tuple[dict, str]] = {}
    for r in records:
        config = (r.get("algo_summary") or {}).get("config")
        if not config and (r["task"].get("algo") or {}).get("algo") not in EMOS_ALGOS:
            continue
        config = recorded_config(config or {})
        t = r["task"]
        key, rid = (t["label"], t["env"]["env_id"], t["budget_tag"]), r.get("run_id", t.get("run_id", "?"))
        if key not in seen:
            seen[key] = (config, rid)
            continue
        first, first_id = seen[key]
        diff = sorted(k for k in set(first) & set(config) if first[k] != config[k])
        if diff:
            k = diff[0]
            raise ValueError(f"records labelled {key[0]} on {key[1]} ({key[2]}) ran different configurations: {k} = "
                             f"{first[k]!r} in {first_id}, {config[k]!r} in {rid} (differing: "
                             f"{', '.join(diff)}); report them from separate folders, or run one as a named variant")


def missing_note(records: list[dict]) -> str:
    """Which records lack which fields (a migrated record's ``missing`` list, :mod:`benchmarks.migrate`): the
    tables show those values as unknown."""
    by_field: dict[str, int] = defaultdict(int)
    for r in records:
        for key in r.get("missing") or []:
            by_field[key] += 1
    if not by_field:
        return ""
    return ("Fields some records do not carry (shown as unknown, never estimated): "
            + "; ".join(f"`{k}` in {n} of {len(records)} records" for k, n in sorted(by_field.items())) + ".\n")


def versions_note(records: list[dict]) -> str:
    """The library versions (:data:`benchmarks.provenance.STACK`) the runs ran on; when there are several,
    which label, env and seeds ran on each (a run's numbers, and a shared warm-up, hold for one version only)."""
    by_stack: dict[str, dict[tuple, list[int]]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        t = r["task"]
        by_stack[stack_versions(r.get("versions") or {})][(t["label"], t["env"]["env_id"])].append(int(t["seed"]))
    if len(by_stack) == 1:
        return f"Library versions of every run: {next(iter(by_stack))}.\n"
    lines = ["**The runs are on different library versions**; a paired comparison across versions does not "
             "share its warm-up:", ""]
    for stack, groups in sorted(by_stack.items()):
        runs = "; ".join(f"{label} on {env} seeds {', '.join(map(str, sorted(seeds)))}"
                         for (label, env), seeds in sorted(groups.items()))
        lines.append(f"- {stack}: {runs}")
    return "\n".join(lines) + "\n"


def igd_references(ev, given: dict | None = None) -> dict:
    """Per env: the fixed IGD reference front and where it comes from.

    ``given`` (``--igd-reference FILE``: ``{env: [[...], ...]}``) wins; otherwise the non-dominated
    union of the final fronts of every run of every algorithm at the env's largest budget (step
    budgets before minute budgets) in this results folder.
    """
    out = {}
    for env, g in ev.groupby("env"):
        if given and env in given:
            out[env] = {"front": pareto_front(np.asarray(given[env], dtype=float)), "source": "--igd-reference file"}
            continue
        budget = max(g["budget"].unique(), key=_budget_key)
        finals = [np.asarray(f, dtype=float) for f in g[g["final"] & (g["budget"] == budget)]["front"] if len(f)]
        front = pareto_front(np.vstack(finals)) if finals else np.zeros((0, 0))
        n = g[g["final"] & (g["budget"] == budget)]["run_id"].nunique()
        out[env] = {"front": front, "source": f"union of the final fronts of all {n} runs at budget {budget}"}
    return out


def add_igd(ev, references: dict | None = None):
    """IGD of every evaluated front to its env's reference front (:func:`igd_references` by default)."""
    references = references or igd_references(ev)
    ev = ev.copy()
    ev["igd"] = np.nan
    for env, g in ev.groupby("env"):
        union = references[env]["front"]
        ev.loc[g.index, "igd"] = [igd_to(union, np.asarray(f, dtype=float)) for f in g["front"]]
    return ev


def _colors(labels: list[str]) -> dict:
    """One colour per label: matplotlib's default cycle up to its 10 colours, else the 20 of ``tab20``
    (so no two of up to 20 labels share a colour)."""
    import matplotlib.pyplot as plt

    labels = sorted(set(labels))
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    if len(labels) > len(cycle):
        cycle = [plt.get_cmap("tab20")(i) for i in range(20)]
    return {lab: cycle[i % len(cycle)] for i, lab in enumerate(labels)}


def report_colors(ev) -> dict:
    """One colour per algorithm label for every figure of a report (its labels and the thesis's algorithms)."""
    return _colors(sorted(set(ev["label"]) | set(THESIS_ALGOS)))


def _isolated(values: np.ndarray) -> np.ndarray:
    """Indices of the finite values without a finite neighbour: a line through them draws nothing."""
    v = np.isfinite(np.asarray(values, dtype=float))
    left = np.concatenate([[False], v[:-1]])
    right = np.concatenate([v[1:], [False]])
    return np.flatnonzero(v & ~left & ~right)


def _line(ax, x, y, style: str, **kw) -> bool:
    """``ax.plot`` with a marker on every isolated point (a single evaluation is a dot, not an invisible line);
    returns whether any point was drawn as a marker."""
    iso = _isolated(y)
    if len(iso):
        kw.setdefault("marker", "o")
        kw.update(markevery=[int(i) for i in iso], ms=kw.get("ms", 6))
    ax.plot(x, y, style, **kw)
    return bool(len(iso))


def curves_title(env: str, budget: str, thesis: bool, other: bool, dots: bool) -> str:
    """Title of a curves figure naming only what it draws."""
    parts = [f"{env}, budget {budget}: mean over seeds, 95% CI band where 2+ seeds"]
    if thesis:
        parts.append("thesis curves dashed (labelled 'thesis')")
    if other:
        parts.append("runs of other step budgets dash-dotted")
    if dots:
        parts.append("single evaluations as dots")
    return "; ".join(parts)


#: 1-minute load means further apart than this (runnable processes) make training minutes incomparable
LOAD_SPREAD = 1.0


def load_note(runs, env: str, budget: str) -> str:
    """A warning under a curves figure whose runs ran under machine loads more than :data:`LOAD_SPREAD` apart:
    its wall-clock panels then show the machine as much as the algorithms ("" when the loads agree or are not
    recorded)."""
    g = runs[(runs["env"] == env) & (runs["budget"] == budget)]
    load = g["load_1min_mean"].astype(float)
    if load.notna().sum() < 2 or load.max() - load.min() <= LOAD_SPREAD:
        return ""
    parts = [f"{lab} {rows.min():.1f}" + (f"-{rows.max():.1f}" if rows.max() > rows.min() else "")
             for lab, rows in load.groupby(g["label"]) if rows.notna().any()]
    return (f"⚠ The wall-clock panels (bottom row) mix runs under different machine loads (1-minute load means: "
            f"{'; '.join(parts)}): minutes compare only between runs at similar loads; the step panels (top row) "
            "do not depend on the load.\n")


def plot_curves(ev, env: str, budget: str, path: Path, thesis_dir: Path | None, thesis_key: str | None,
                colors: dict | None = None) -> Path:
    """HV / EUM / sparsity versus steps (top) and training minutes (bottom), mean and 95% CI over seeds.

    ``colors`` (label -> colour; default :func:`report_colors` of ``ev``) keeps an algorithm's colour
    across figures."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = ev[(ev["env"] == env) & (ev["budget"] == budget)]
    keys = sorted({(lab, proto) for lab, proto in zip(g["label"], g["protocol"])})
    other = _other_step_runs(ev, env, budget)
    colors = colors if colors is not None else report_colors(ev)
    drew = {"thesis": False, "other": False, "dots": False}
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    for col, metric in enumerate(CURVE_METRICS):
        for row, (xcol, xlabel, scale) in enumerate((("global_step", "environment steps", 1.0),
                                                     ("train_seconds", "training wall-clock (minutes)", 1 / 60))):
            ax = axes[row, col]
            xmax, shown = 0.0, []
            for lab, proto in keys:
                runs = g[(g["label"] == lab) & (g["protocol"] == proto)]
                curves = []
                for _, r in runs.groupby("run_id"):
                    r = r.sort_values(xcol)
                    curves.append((r[xcol].to_numpy(float) * scale, r[metric].to_numpy(float)))
                if not curves:
                    continue
                x, mean, half = band(curves)
                name = curve_label(lab, proto)
                ls = ":" if proto == "raw-obs" else "-"
                drew["dots"] |= _line(ax, x, mean, ls, color=colors[lab], label=f"{name} (n={len(curves)})", lw=2)
                if np.isfinite(half).any():
                    ax.fill_between(x, mean - half, mean + half, color=colors[lab], alpha=0.15)
                shown.extend(mean)
                xmax = max(xmax, max(c[0].max() for c in curves))
            if row == 0 and len(other):  # runs of other step budgets, over this budget's steps
                for (lab, b), runs in other.groupby(["label", "budget"]):
                    curves = [(r["global_step"].to_numpy(float), r[metric].to_numpy(float))
                              for _, r in runs[runs["global_step"] <= max(xmax, 1.0) * 1.05].sort_values(
                                  "global_step").groupby("run_id") if len(r) > 1]
                    if curves:
                        x, mean, _ = band(curves)
                        drew["dots"] |= _line(ax, x, mean, "-.", color=colors[lab], lw=1.5,
                                              label=f"{lab} ({b} runs, n={len(curves)})")
                        drew["other"] = True
                        shown.extend(mean)
            if row == 0 and thesis_dir is not None and thesis_key:
                for lab, algo in THESIS_ALGOS.items():
                    tc = load_thesis(thesis_dir, algo, metric, thesis_key)
                    if tc is None:
                        continue
                    keep = tc[0] <= max(xmax, 1.0) * 1.05
                    if keep.any():
                        ax.plot(tc[0][keep], tc[1][keep], "--", marker="x", ms=5, color=colors[lab],
                                label=f"thesis {lab}")
                        drew["thesis"] = True
                        shown.extend(tc[1][keep])
            if shown:  # axes follow the means; wide 2-seed CI bands are cut at the frame
                lo, hi = float(np.nanmin(shown)), float(np.nanmax(shown))
                pad = 0.25 * (hi - lo) if hi > lo else max(1.0, abs(hi) * 0.25)
                ax.set_ylim(lo - pad, hi + pad)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(CURVE_METRICS[metric][1])
            ax.grid(alpha=0.3)
            if row == 0 and col == 0:
                ax.legend(fontsize=7)
    fig.suptitle(curves_title(env, budget, drew["thesis"], drew["other"], drew["dots"]))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _other_step_runs(ev, env: str, budget: str):
    """Evaluation rows of ``env`` at step budgets other than ``budget`` (a step budget), raw-obs excluded: drawn
    over this budget's steps (a larger budget's runs up to this budget, a smaller one's whole curves)."""
    unit, size = _budget_key(budget)
    if not unit:
        return ev.iloc[0:0]
    other = [b for b in ev[ev["env"] == env]["budget"].unique() if _budget_key(b)[0] and _budget_key(b)[1] != size]
    return ev[(ev["env"] == env) & ev["budget"].isin(other) & (ev["protocol"] != "raw-obs")]


def plot_best_fronts(ev, env: str, budget: str, path: Path, colors: dict | None = None) -> Path:
    """Final front of the best-EUM run of every algorithm (and protocol) on ``env``, each in its report colour."""
    from emos_plugin.plotting import plot_fronts

    colors = colors if colors is not None else report_colors(ev)
    g = ev[(ev["env"] == env) & (ev["budget"] == budget) & ev["final"]]
    fronts, front_colors = {}, {}
    for (lab, proto), rows in g.groupby(["label", "protocol"]):
        best = rows.loc[rows["eum"].idxmax()]
        key = f"{curve_label(lab, proto)} (seed {best['seed']}, EUM {best['eum']:.1f})"
        fronts[key], front_colors[key] = np.asarray(best["front"]), colors[lab]
    return plot_fronts(fronts, path, title=f"{env}, {budget}: final front of each algorithm's best-EUM run",
                       colors=front_colors)


def build_report(dirs: str | Path | list, out: str | Path | None = None, thesis_dir: str | Path | None = None,
                 igd_reference: str | Path | None = None, headline: str | None = None,
                 experiment: str | None = None, emos: str | None = None, control: str | None = None,
                 cross_budget: tuple | list = (), focus: tuple[str, ...] = ("emos",)) -> Path:
    """Write ``report.md``, ``curves_*.png``, ``front_*.png``, ``evaluations_igd.csv`` and the IGD reference
    fronts ``igd_reference.json`` of one or several results folders (see :func:`_load`) into ``out``.

    Every table reports both archive rules (:mod:`benchmarks.archive`); the primary comparisons
    (:mod:`benchmarks.family`, headline budget ``headline`` or the largest EMOS ran at) are Holm-corrected.
    ``experiment``: the manifest name the folders came from (named in the report); ``emos`` / ``control``: the
    labels of the default EMOS configuration of these runs and of its control (default ``EMOS`` / ``MOPPO-indep``);
    ``cross_budget``: pairs (A, A budget, B, B budget) compared per seed across budgets (:mod:`benchmarks.crossbudget`;
    ``ValueError`` before anything is written when a side has no runs); ``focus``: the algorithms (``--algos``
    names) whose labels are side A of the paired table (:func:`benchmarks.tables.paired_table`)."""
    dirs = [Path(d) for d in ([dirs] if isinstance(dirs, (str, Path)) else dirs)]
    for d in dirs:
        if not (d / "runs").is_dir():
            raise ValueError(f"DIR {d} is not a results folder (no runs/ inside)")
    dir_ = dirs[0] if len(dirs) == 1 else None
    records, ev, runs = _load(dirs)
    rules = rule_table(records)
    check_pairs(rules, cross_budget)
    out = Path(out) if out is not None else dirs[-1] / "report"
    out.mkdir(parents=True, exist_ok=True)
    thesis = Path(thesis_dir) if thesis_dir is not None else THESIS_DIR
    thesis = thesis if thesis.is_dir() else None
    env_cfg = load_toml("envs").get("envs", {})
    given = json.loads(Path(igd_reference).read_text()) if igd_reference is not None else None
    refs = igd_references(ev, given)
    ev = add_igd(ev, refs)
    colors = report_colors(ev)
    rules = add_igd(rules, refs)
    family = build_family(rules, headline, emos, control)
    parts = ["# Benchmark report", "", (f"Experiment `{experiment}` (benchmarks/experiments.toml). " if experiment else "")
             + (f"Results folder: `{dir_}`" if dir_ is not None else "Results folders: " + ", ".join(f"`{d}`" for d in dirs)
             + " (a run in several: the last one's)") + f"; {len(records)} finished runs.", "",
             missing_note(records),
             "IGD reference fronts (fixed for this report, written to `igd_reference.json`): "
             + "; ".join(f"{env}: {r['source']} ({len(r['front'])} points)" for env, r in sorted(refs.items())) + ".", "",
             versions_note(records)]
    for budget in sorted(ev["budget"].unique()):
        for env in sorted(ev[ev["budget"] == budget]["env"].unique()):
            tag = f"{env}_{budget}"
            c = plot_curves(ev, env, budget, out / f"curves_{tag}.png", thesis, env_cfg.get(env, {}).get("thesis_curves"),
                            colors)
            f = plot_best_fronts(ev, env, budget, out / f"front_{tag}.png", colors)
            note = load_note(runs, env, budget)
            parts += [f"### {env}, {budget}", "", f"![curves]({c.name})", ""] + ([note] if note else []) \
                + [f"![fronts]({f.name})", ""]
        parts += [candidates_note(ev, budget), summary_table(rules, runs, budget),
                  paired_table(rules, budget, tuple(focus), family=family, runs=runs),
                  runs_table(ev, runs, budget, rules)]
    populations = population_table(rules)  # "" when no record carries a final population
    parts += [populations] if populations else []
    selection = selection_table(records)  # "" for records written before the generation log existed
    parts += [selection] if selection else []
    truncation = truncation_table(records)  # "" for records written before the field existed
    parts += [truncation] if truncation else []
    parts.insert(parts.index(versions_note(records)) + 1, family_section(family))
    if cross_budget:
        parts.insert(parts.index(versions_note(records)) + 2, cross_budget_section(rules, records, cross_budget))
    csv = ev.assign(front=[json.dumps(f) for f in ev["front"]],
                    **({"population": [json.dumps(p) if isinstance(p, dict) else "" for p in ev["population"]]}
                       if "population" in ev else {})).to_csv(index=False)
    atomic_write_text(out / "evaluations_igd.csv", csv)
    atomic_write_text(out / "igd_reference.json", json.dumps({env: r["front"].tolist() for env, r in refs.items()}))
    atomic_write_text(out / "report.md", "\n".join(parts))
    return out
