"""Markdown tables of the report: final metrics per algorithm, paired per-seed comparisons, every run."""

from __future__ import annotations

import numpy as np

from benchmarks.archive import NO_POPULATION, RULE_NAMES, RULES
from benchmarks.family import PRIMARY_METRIC, Family, build_family, paired_on_seeds, seed_values

TABLE_METRICS = ("hypervolume", "eum", "sparsity", "cardinality", "igd")
PAIRED_METRICS = ("hypervolume", "eum", "cardinality", "sparsity", "igd")
DIGITS = {"hypervolume": 0, "eum": 1, "sparsity": 1, "cardinality": 1, "igd": 2}
LOWER_IS_BETTER = ("sparsity", "igd")  # their verdicts name the better algorithm, not the higher value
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


def _known_mean(values) -> str:
    """Mean of the known values as an integer; "unknown" when none is known, "(k of n known)" when some are not."""
    vals = [None if v is None or (isinstance(v, float) and not np.isfinite(v)) else v for v in values]
    known = [float(v) for v in vals if v is not None]
    if not known:
        return "unknown"
    text = f"{int(np.mean(known)):,}"
    return text if len(known) == len(vals) else f"{text} ({len(known)} of {len(vals)} known)"


def _finals(ev, budget: str):
    return ev[(ev["budget"] == budget) & ev["final"]]


def _rules_at(rules, budget: str):
    return rules[rules["budget"] == budget]


def summary_table(rules, runs, budget: str) -> str:
    """Metrics under each archive rule (:mod:`benchmarks.archive`; mean ± 95% CI over seeds) with training and
    evaluation steps and steps/s."""
    g = _rules_at(rules, budget)
    lines = [f"#### Budget `{budget}` (each run's front under archive rule (a) final policies and (b) every kept "
             "policy; mean ± 95% t interval over seeds)", "",
             "| env | algorithm | archive rule | seeds | train steps | own eval steps | train min | steps/s | "
             + " | ".join(TABLE_METRICS) + " |", "|---|---|---|---|---|---|---|---|" + "---|" * len(TABLE_METRICS)]
    notes: dict[str, set] = {}
    most = {env: max((mean_train_steps(runs, rows["run_id"]) for _, rows in ge.groupby(["label", "protocol"])),
                     default=float("nan")) for env, ge in g.groupby("env")}
    flagged = []
    order = {r: i for i, r in enumerate(RULES)}
    for (env, lab, proto, rule), rows in sorted(g.groupby(["env", "label", "protocol", "rule"]),
                                                key=lambda kv: (*kv[0][:3], order[kv[0][3]])):
        r = runs[runs["run_id"].isin(rows["run_id"])]
        sps, sps_h, _ = mean_ci(r["steps_per_second"])
        known = rows[rows["known"]]
        if len(known):
            cells = [_fmt(*mean_ci(known[m])[:2], DIGITS[m]) for m in TABLE_METRICS]
            if len(known) < len(rows):
                cells[0] += f" ({len(known)} of {len(rows)} known)"
        else:
            cells = ["unknown"] * len(TABLE_METRICS)
        for note in rows[~rows["known"]]["note"]:
            notes.setdefault(note, set()).add(curve_label(lab, proto))
        steps = mean_train_steps(runs, rows["run_id"])
        flag = f" {UNEQUAL}" if unequal_steps(steps, most[env], budget) else ""
        if flag and rule == RULES[0]:
            flagged.append(f"{curve_label(lab, proto)} on {env} ({_int(steps)} of {_int(most[env])})")
        lines.append(f"| {env} | {curve_label(lab, proto)} | {RULE_NAMES[rule]} | {len(rows)} | "
                     f"{_known_mean(r['train_steps'])}{flag} | {_known_mean(r['eval_steps'])} | "
                     f"{mean_ci(r['train_seconds'] / 60.0)[0]:.1f} | {_fmt(sps, sps_h, 1)} | " + " | ".join(cells) + " |")
    lines += ["", "(a) final policies: the final population (EMOS, the control, PGMORL, MORL/D) or the final conditioned "
              "policy at the protocol's weights (CAPQL, GPI-LS); (b) every kept policy: the final archive and "
              "population, or, for CAPQL and GPI-LS (no archive), the front of the union of every point of their "
              "conditioned policy the benchmark evaluated during the run. train steps: real steps of the training "
              "envs; own eval steps: env steps of the algorithm's own evaluations during training (not in the "
              "budget; the benchmark's evaluations are not counted for anyone); unknown: not in the record."]
    lines += [f"unknown under a rule for {', '.join(sorted(labs))}: {note}." for note, labs in sorted(notes.items())]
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


def _p(x: float) -> str:
    return "n/a" if not np.isfinite(x) else ("<0.0001" if x < 1e-4 else f"{x:.4f}")


def paired_table(rules, budget: str, focus_algos: tuple = ("emos",), family: Family | None = None,
                 runs=None) -> str:
    """Per-seed paired comparisons (same env, same seed) of every focus algorithm (label of an ``algo`` in
    ``focus_algos``) against every other algorithm, each pair of labels once (A: the earlier focus algorithm, among
    one algorithm's labels the family's EMOS label, then its control's, then by name) on the benchmark's protocol
    (raw-obs rows excluded), under both archive rules; rows of ``family`` (the primary comparisons) carry their
    Holm-corrected verdict, every other row is exploratory. With ``runs`` (the run table) a pair whose mean training
    steps differ by more than :data:`EQUAL_BUDGET_TOLERANCE` has its verdict flagged as an unequal-budget
    comparison."""
    g = _rules_at(rules, budget)
    g = g[g["protocol"] != NO_POPULATION]
    family = family if family is not None else build_family(rules)
    lines = [f"#### Budget `{budget}`: paired comparisons (same env and seed)", "",
             "HV: ratio of means A/B with Fieller's 95% interval; EUM, cardinality, sparsity, IGD: mean "
             "per-seed difference A - B with its 95% t interval (never a ratio: these can be near or below 0). "
             "'not established' where the interval contains 1 (ratio) or 0 (difference); '(weak)' where the "
             "interval bound nearest no effect is within 2% of it (of 1, or of B's mean). p: paired t-test on the "
             "per-seed differences. Higher is better for HV, EUM, cardinality; lower for sparsity and IGD. "
             "family: 'primary' rows belong to the Holm-corrected family (section 'Primary comparisons'), with "
             "their verdict after the correction; 'exploratory' rows are uncorrected.", "",
             "| env | archive rule | metric | A | B | seeds | A per seed | B per seed | A vs B | 95% interval | verdict | "
             "p | family |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for env, ge in g.groupby("env"):
        labels = sorted(ge["label"].unique())
        algos = ge.groupby("label")["algo"].agg(set)
        # the label's place in focus_algos (len(focus_algos): not a focus label)
        rank = {lab: next((i for i, x in enumerate(focus_algos) if x in algos[lab]), len(focus_algos))
                for lab in labels}
        # each pair once, side A the earlier label of this order
        order = sorted(labels, key=lambda lab: (rank[lab], lab != family.emos, lab != family.control, lab))
        focus = [lab for lab in order if rank[lab] < len(focus_algos)]
        for rule in RULES:
            for a in focus:
                for b in order[order.index(a) + 1:]:
                    flag = ""
                    if runs is not None:
                        sa, sb = (mean_train_steps(runs, ge[ge["label"] == lab]["run_id"]) for lab in (a, b))
                        if unequal_steps(sa, sb, budget):
                            flag = f" {UNEQUAL} unequal budgets: {a} {_int(sa)}, {b} {_int(sb)} train steps"
                    for m in PAIRED_METRICS:
                        va, vb = (seed_values(ge, rule, budget, env, lab, m) for lab in (a, b))
                        seeds, p = paired_on_seeds(va, vb, m)
                        if p is None:
                            if m == PAIRED_METRICS[0] and (set(ge[ge["label"] == a]["seed"])
                                                           & set(ge[ge["label"] == b]["seed"])):
                                lines.append(f"| {env} | {RULE_NAMES[rule]} | {m} | {a} | {b} | none | unknown | "
                                             "unknown | n/a | n/a | not tested (this rule's front not recorded) | "
                                             "n/a | " + ("primary" if family.get(rule, budget, env, a, b) else
                                                         "exploratory") + " |")
                            continue
                        lines.append(_paired_line(env, rule, m, a, b, seeds, va, vb, p,
                                                  family.get(rule, budget, env, a, b) if m == PRIMARY_METRIC
                                                  else None, family, flag))
    return "\n".join(lines) + "\n"


def _named_verdict(verdict: str, a: str, b: str, metric: str) -> str:
    """"A higher" / "B higher" with the labels; for a lower-is-better metric, the better one: "B lower (better)"."""
    if metric in LOWER_IS_BETTER and verdict in ("A higher", "B higher"):
        return f"{b if verdict == 'A higher' else a} lower (better)"
    return verdict.replace("A", a, 1).replace("B", b, 1)


def _paired_line(env, rule, m, a, b, seeds, va, vb, p, entry, family, flag: str = "") -> str:
    est, ci = _fmt_paired(p, DIGITS[m])
    d = DIGITS[m]
    verdict = _named_verdict(p.verdict, a, b, m) + (" (weak)" if p.weak else "") + flag
    if entry is None:
        fam = "exploratory"
    else:
        after = family.verdict(entry).replace("A", a, 1).replace("B", b, 1)
        fam = f"primary: Holm p {_p(entry['adjusted'])}, {after}" + (" (weak)" if p.weak and entry["rejected"] else "")
    return (f"| {env} | {RULE_NAMES[rule]} | {m} | {a} | {b} | {','.join(map(str, seeds))} | "
            f"{'; '.join(f'{va[s]:,.{d}f}' for s in seeds)} | {'; '.join(f'{vb[s]:,.{d}f}' for s in seeds)} | "
            f"{est} | {ci} | {verdict} | {_p(p.p)} | {fam} |")


def _rule_cell(rules, run_id: str, protocol: str, rule: str, metric: str, digits: int) -> str:
    if rules is None:
        return "n/a"
    g = rules[(rules["run_id"] == run_id) & (rules["protocol"] == protocol) & (rules["rule"] == rule)]
    if not len(g) or not bool(g["known"].iloc[0]):
        return "unknown"
    return f"{float(g[metric].iloc[0]):,.{digits}f}"


def runs_table(ev, runs, budget: str, rules=None) -> str:
    """One row per run (final evaluation), so per-seed differences and the machine's load stay visible; HV and
    EUM under both archive rules (``rules``: :func:`benchmarks.archive.rule_table`)."""
    cols = ["run_id", "steps_per_second", "train_seconds", "peak_rss_mb", "load_1min_mean", "train_steps", "eval_steps",
            "commit", "dirty", "ended_before_budget"]
    finals = _finals(ev, budget).drop(columns=["train_steps", "eval_steps", "train_seconds"], errors="ignore")
    g = finals.merge(runs[cols], on="run_id")
    lines = [f"#### Budget `{budget}`: every run", "",
             "| env | algorithm | seed | train steps | own eval steps | train min | steps/s | load (1 min) | "
             "peak RSS MB | HV (a) final | HV (b) kept | EUM (a) final | EUM (b) kept | cardinality | commit |",
             "|---" * 15 + "|"]
    for _, r in g.sort_values(["env", "label", "protocol", "seed"]).iterrows():
        commit = (r["commit"][:10] if isinstance(r["commit"], str) and r["commit"] else "unknown") \
            + ("+dirty" if r["dirty"] is True else "")
        short = " (step total)" if bool(r["ended_before_budget"]) else ""
        steps = [_int(r[k]) if r[k] is not None and np.isfinite(float(r[k])) else "unknown"
                 for k in ("train_steps", "eval_steps")]
        cells = [_rule_cell(rules, r["run_id"], r["protocol"], rule, m, d)
                 for m, d in (("hypervolume", 0), ("eum", 1)) for rule in ("final", "kept")]
        lines.append(f"| {r['env']} | {curve_label(r['label'], r['protocol'])} | {r['seed']} | {steps[0]} | "
                     f"{steps[1]} | {r['train_seconds'] / 60:.1f}{short} | {r['steps_per_second']:.1f} | "
                     f"{r['load_1min_mean']:.1f} | {r['peak_rss_mb']:.0f} | " + " | ".join(cells) + " | "
                     f"{r['cardinality']} | {commit} |")
    lines += ["", "cardinality: of the final evaluation as recorded; unknown: not in the record."]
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
