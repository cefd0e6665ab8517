"""Markdown tables of the report: final metrics per algorithm, paired per-seed comparisons, every run."""

from __future__ import annotations

import numpy as np

from benchmarks.stats import compare

TABLE_METRICS = ("hypervolume", "eum", "sparsity", "cardinality", "igd")
PAIRED_METRICS = ("hypervolume", "eum", "cardinality", "sparsity", "igd")
DIGITS = {"hypervolume": 0, "eum": 1, "sparsity": 1, "cardinality": 1, "igd": 2}
EQUAL_BUDGET_TOLERANCE = 0.05  # mean training steps within 5% of each other count as one budget
UNEQUAL = "⚠"


def unequal_steps(a: float, b: float, budget: str, tolerance: float = EQUAL_BUDGET_TOLERANCE) -> bool:
    """True when, under a step budget (``steps...``), two mean training-step counts differ by more than
    ``tolerance`` of the larger (a wall-clock budget's runs train different step counts by design)."""
    if not budget.startswith("steps") or not (np.isfinite(a) and np.isfinite(b)) or max(a, b) <= 0:
        return False
    return abs(a - b) > tolerance * max(a, b)


def mean_train_steps(runs, run_ids) -> float:
    """Mean training steps of the runs ``run_ids`` (NaN without any)."""
    return mean_ci(runs[runs["run_id"].isin(list(run_ids))]["train_steps"])[0]


def curve_label(label: str, protocol: str) -> str:
    """Legend name: the algorithm, marked when evaluated as morl-baselines does (raw observations)."""
    return f"{label} (raw obs, morl-baselines eval)" if protocol == "raw-obs" else label


def t_critical(n: int) -> float:
    """Two-sided 95% Student-t quantile for n samples (n-1 degrees of freedom)."""
    if n < 2:
        return float("nan")
    from scipy import stats

    return float(stats.t.ppf(0.975, n - 1))


def mean_ci(values) -> tuple[float, float, int]:
    """Mean, half-width of the 95% confidence interval (Student t), and count of the finite values."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if v.size == 0:
        return float("nan"), float("nan"), 0
    if v.size == 1:
        return float(v[0]), float("nan"), 1
    return float(v.mean()), float(t_critical(v.size) * v.std(ddof=1) / np.sqrt(v.size)), int(v.size)


def _fmt(mean: float, half: float, digits: int) -> str:
    if not np.isfinite(mean):
        return "n/a"
    if not np.isfinite(half):
        return f"{mean:,.{digits}f}"
    return f"{mean:,.{digits}f} ± {half:,.{digits}f}"


def _int(x) -> str:
    return "n/a" if x is None or not np.isfinite(float(x)) else f"{int(x):,}"


def _finals(ev, budget: str):
    return ev[(ev["budget"] == budget) & ev["final"]]


def summary_table(ev, runs, budget: str) -> str:
    """Final metrics (mean ± 95% CI over seeds) with training and evaluation steps and steps/s."""
    g = _finals(ev, budget)
    lines = [f"#### Budget `{budget}` (final evaluation of each run; mean ± 95% t interval over seeds)", "",
             "| env | algorithm | seeds | train steps | own eval steps | train min | steps/s | "
             + " | ".join(TABLE_METRICS) + " |", "|---|---|---|---|---|---|---|" + "---|" * len(TABLE_METRICS)]
    most = {env: max((mean_train_steps(runs, rows["run_id"]) for _, rows in ge.groupby(["label", "protocol"])),
                     default=float("nan")) for env, ge in g.groupby("env")}
    flagged = []
    for (env, lab, proto), rows in g.groupby(["env", "label", "protocol"]):
        r = runs[runs["run_id"].isin(rows["run_id"])]
        steps, _, n = mean_ci(r["train_steps"])
        evals = mean_ci(r["eval_steps"])[0]
        sps, sps_h, _ = mean_ci(r["steps_per_second"])
        cells = [_fmt(*mean_ci(rows[m])[:2], DIGITS[m]) for m in TABLE_METRICS]
        flag = f" {UNEQUAL}" if unequal_steps(steps, most[env], budget) else ""
        if flag:
            flagged.append(f"{curve_label(lab, proto)} on {env} ({_int(steps)} of {_int(most[env])})")
        lines.append(f"| {env} | {curve_label(lab, proto)} | {n} | {_int(steps)}{flag} | {_int(evals)} | "
                     f"{mean_ci(r['train_seconds'] / 60.0)[0]:.1f} | {_fmt(sps, sps_h, 1)} | " + " | ".join(cells) + " |")
    lines += ["", "train steps: real steps of the training envs; own eval steps: env steps of the algorithm's own "
              "evaluations during training (not in the budget; the benchmark's evaluations are not counted for "
              "anyone)."]
    if flagged:
        lines += ["", f"{UNEQUAL} unequal budgets under one label: trained more than "
                  f"{EQUAL_BUDGET_TOLERANCE:.0%} fewer steps than the env's most-trained algorithm, so its row is "
                  f"not an equal-budget comparison: " + "; ".join(flagged) + "."]
    return "\n".join(lines) + "\n"


def _fmt_paired(p, digits: int) -> tuple[str, str]:
    if p.kind == "ratio":
        est, ci = f"ratio {p.estimate:.2f}", f"[{p.low:.2f}, {p.high:.2f}]"
    else:
        est, ci = f"diff {p.estimate:+,.{digits}f}", f"[{p.low:+,.{digits}f}, {p.high:+,.{digits}f}]"
    return est, ("n/a (1 seed)" if p.n < 2 else ci.replace("inf", "∞"))


def paired_table(ev, budget: str, focus_algos: tuple = ("emos",), runs=None) -> str:
    """Per-seed paired comparisons (same env, same seed) of every focus algorithm (label of an ``algo`` in
    ``focus_algos``) against every other algorithm on the benchmark's protocol (raw-obs rows excluded).

    With ``runs`` (the run table) a pair whose mean training steps differ by more than
    :data:`EQUAL_BUDGET_TOLERANCE` has its verdict flagged as an unequal-budget comparison."""
    g = _finals(ev, budget)
    g = g[g["protocol"] != "raw-obs"]
    lines = [f"#### Budget `{budget}`: paired comparisons (same env and seed)", "",
             "HV: ratio of means A/B with Fieller's 95% interval; EUM, cardinality, sparsity, IGD: mean "
             "per-seed difference A - B with its 95% t interval (never a ratio: these can be near or below 0). "
             "'not established' where the interval contains 1 (ratio) or 0 (difference). Higher is better "
             "for HV, EUM, cardinality; lower for sparsity and IGD.", "",
             "| env | metric | A | B | seeds | A per seed | B per seed | A vs B | 95% interval | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for env, ge in g.groupby("env"):
        labels = sorted(ge["label"].unique())
        focus = [lab for lab in labels if set(ge[ge["label"] == lab]["algo"]) & set(focus_algos)]
        for a in focus:
            for b in [lab for lab in labels if lab != a]:
                pa = ge[ge["label"] == a].set_index("seed")
                pb = ge[ge["label"] == b].set_index("seed")
                seeds = sorted(set(pa.index) & set(pb.index))
                if not seeds:
                    continue
                flag = ""
                if runs is not None:
                    sa, sb = mean_train_steps(runs, pa.loc[seeds, "run_id"]), mean_train_steps(runs, pb.loc[seeds, "run_id"])
                    if unequal_steps(sa, sb, budget):
                        flag = f" {UNEQUAL} unequal budgets: {a} {_int(sa)}, {b} {_int(sb)} train steps"
                for m in PAIRED_METRICS:
                    va, vb = pa.loc[seeds, m].to_numpy(float), pb.loc[seeds, m].to_numpy(float)
                    p = compare(m, va, vb)
                    est, ci = _fmt_paired(p, DIGITS[m])
                    d = DIGITS[m]
                    lines.append(f"| {env} | {m} | {a} | {b} | {','.join(map(str, seeds))} | "
                                 f"{'; '.join(f'{x:,.{d}f}' for x in va)} | {'; '.join(f'{x:,.{d}f}' for x in vb)} | "
                                 f"{est} | {ci} | {p.verdict.replace('A', a, 1).replace('B', b, 1)}{flag} |")
    return "\n".join(lines) + "\n"


def runs_table(ev, runs, budget: str) -> str:
    """One row per run (final evaluation), so per-seed differences and the machine's load stay visible."""
    cols = ["run_id", "steps_per_second", "train_seconds", "peak_rss_mb", "load_1min_mean", "train_steps", "eval_steps",
            "commit", "dirty", "ended_before_budget"]
    finals = _finals(ev, budget).drop(columns=["train_steps", "eval_steps", "train_seconds"], errors="ignore")
    g = finals.merge(runs[cols], on="run_id")
    lines = [f"#### Budget `{budget}`: every run", "",
             "| env | algorithm | seed | train steps | own eval steps | train min | steps/s | load (1 min) | "
             "peak RSS MB | hypervolume | eum | cardinality | commit |", "|---" * 13 + "|"]
    for _, r in g.sort_values(["env", "label", "protocol", "seed"]).iterrows():
        commit = (str(r["commit"])[:10] if r["commit"] else "?") + ("+dirty" if r["dirty"] is True else "")
        short = " (step total)" if bool(r["ended_before_budget"]) else ""
        lines.append(f"| {r['env']} | {curve_label(r['label'], r['protocol'])} | {r['seed']} | {_int(r['train_steps'])} | "
                     f"{_int(r['eval_steps'])} | {r['train_seconds'] / 60:.1f}{short} | {r['steps_per_second']:.1f} | "
                     f"{r['load_1min_mean']:.1f} | {r['peak_rss_mb']:.0f} | {r['hypervolume']:,.0f} | {r['eum']:.1f} | "
                     f"{r['cardinality']} | {commit} |")
    if g["ended_before_budget"].astype(bool).any():
        lines += ["", "(step total): a wall-clock run whose training ended before its minutes, at the step total "
                  "its adapter estimated (minutes x 60 x nominal_steps_per_second); it did not use its whole budget."]
    return "\n".join(lines) + "\n"


def candidates_note(ev, budget: str) -> str:
    """How many policies / conditioned weights each algorithm's final and intermediate fronts came from."""
    g = ev[ev["budget"] == budget]
    parts = []
    for (lab, proto), rows in g.groupby(["label", "protocol"]):
        fin = sorted(set(rows[rows["final"]]["num_candidates"]))
        mid = sorted(set(rows[~rows["final"]]["num_candidates"]))
        what = "conditioned weights" if proto == "conditioned" else "candidate policies"
        parts.append(f"{curve_label(lab, proto)}: final fronts from {'/'.join(map(str, fin))} {what}"
                     + (f", intermediate points from {'/'.join(map(str, mid))}" if mid else ""))
    return "Fronts: " + "; ".join(parts) + ".\n"
