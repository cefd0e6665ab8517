"""The stated family of primary comparisons of a report, Holm-corrected; every other comparison is exploratory.

Primary (hypervolume, ratio of means, both archive rules of :mod:`benchmarks.archive`):

- EMOS (the default configuration, label ``EMOS``) against its control (``MOPPO-indep``), per env and budget;
- EMOS against each baseline (PGMORL, PGMORL-frozen, CAPQL, GPI-LS, MORL/D and their variants), per env, at
  the headline budget (the report's largest budget EMOS ran at, or the one given).

Each comparison's p-value is the paired t-test on the per-seed differences (:func:`benchmarks.stats.paired_t_p`,
which tests ratio of means = 1); Holm-Bonferroni (:func:`benchmarks.stats.holm`, alpha 0.05) runs over the
comparisons of the family that have paired seeds. A primary verdict is established when Holm rejects and the
Fieller interval excludes 1.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from benchmarks.archive import NO_POPULATION, RULE_NAMES, RULES
from benchmarks.stats import Paired, compare, holm

EMOS_LABEL = "EMOS"
CONTROL_LABEL = "MOPPO-indep"
BASELINE_ALGOS = ("pgmorl", "pgmorl-frozen", "capql", "gpi-ls", "morld")
PRIMARY_METRIC = "hypervolume"
ALPHA = 0.05


def budget_key(budget: str) -> tuple:
    """Order budgets: step budgets after minute budgets, each by size (the largest budget sorts last)."""
    m = re.fullmatch(r"(steps|min)([0-9.]+)", budget)
    return (m.group(1) == "steps", float(m.group(2))) if m else (False, 0.0)


def headline_budget(rules, given: str | None = None, emos: str = EMOS_LABEL) -> str | None:
    """``given``, else the largest budget (:func:`budget_key`) at which EMOS has runs; None without EMOS."""
    if given:
        return given
    budgets = rules[rules["label"] == emos]["budget"].unique()
    return max(budgets, key=budget_key) if len(budgets) else None


def seed_values(rules, rule: str, budget: str, env: str, label: str, metric: str) -> dict[int, float]:
    """Per seed, ``metric`` of ``label``'s runs under ``rule`` (known values only; raw-obs rows excluded)."""
    g = rules[(rules["rule"] == rule) & (rules["budget"] == budget) & (rules["env"] == env)
              & (rules["label"] == label) & (rules["protocol"] != NO_POPULATION) & rules["known"]]
    return {int(s): float(v) for s, v in zip(g["seed"], g[metric]) if v is not None and np.isfinite(float(v))}


def paired_on_seeds(a: dict[int, float], b: dict[int, float], metric: str) -> tuple[list[int], Paired | None]:
    """The seeds both have and :func:`benchmarks.stats.compare` on them (None without a shared seed)."""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        return seeds, None
    return seeds, compare(metric, [a[s] for s in seeds], [b[s] for s in seeds])


@dataclass
class Family:
    """The primary comparisons: key (rule, budget, env, A, B) -> paired result, raw and Holm-adjusted p."""

    headline: str | None
    entries: dict[tuple, dict] = field(default_factory=dict)
    emos: str = EMOS_LABEL
    control: str = CONTROL_LABEL

    def get(self, rule: str, budget: str, env: str, a: str, b: str) -> dict | None:
        """The entry of a primary comparison, None for an exploratory one."""
        return self.entries.get((rule, budget, env, a, b))

    def verdict(self, entry: dict) -> str:
        """"A higher" / "B higher" when Holm rejects and the interval agrees, else "not established"."""
        p = entry["paired"]
        if p is None or not entry["rejected"]:
            return "not established"
        return p.verdict


def primary_pairs(rules, headline: str | None, emos: str = EMOS_LABEL, control: str = CONTROL_LABEL) -> list[tuple]:
    """Keys (rule, budget, env, A, B) of the family present in ``rules`` (``emos``: the label of the default EMOS
    configuration of these runs, ``control``: its control's)."""
    keys = []
    shown = rules[rules["protocol"] != NO_POPULATION]
    for (budget, env), g in shown.groupby(["budget", "env"]):
        labels = set(g["label"])
        if emos not in labels:
            continue
        others = [control] if control in labels else []
        if budget == headline:
            others += sorted(set(g[g["algo"].isin(BASELINE_ALGOS)]["label"]))
        keys += [(rule, budget, env, emos, b) for rule in RULES for b in others]
    return keys


def build_family(rules, headline: str | None = None, emos: str | None = None, control: str | None = None) -> Family:
    """The report's family (:func:`primary_pairs`) with p-values and Holm's correction over it."""
    emos, control = emos or EMOS_LABEL, control or CONTROL_LABEL
    fam = Family(headline_budget(rules, headline, emos), emos=emos, control=control)
    keys = primary_pairs(rules, fam.headline, emos, control)
    results = []
    for rule, budget, env, a, b in keys:
        va, vb = (seed_values(rules, rule, budget, env, lab, PRIMARY_METRIC) for lab in (a, b))
        seeds, p = paired_on_seeds(va, vb, PRIMARY_METRIC)
        results.append((seeds, p))
    adjusted, rejected = holm([p.p if p is not None else float("nan") for _, p in results], ALPHA)
    for key, (seeds, p), adj, rej in zip(keys, results, adjusted, rejected):
        fam.entries[key] = {"seeds": seeds, "paired": p, "adjusted": adj, "rejected": rej}
    return fam


def _p(x: float) -> str:
    return "n/a" if not np.isfinite(x) else ("<0.0001" if x < 1e-4 else f"{x:.4f}")


def family_section(fam: Family) -> str:
    """Markdown: the stated family, each comparison with its p, Holm-adjusted p and verdict."""
    tested = sum(1 for e in fam.entries.values() if e["paired"] is not None and np.isfinite(e["paired"].p))
    lines = ["## Primary comparisons (Holm-corrected family)", "",
             f"The family: hypervolume of EMOS (the default configuration of these runs: {fam.emos}) against its "
             f"control ({fam.control}) per env and budget, and "
             f"against each baseline per env at the headline budget `{fam.headline}`, under both archive rules "
             f"(a) final policies and (b) every kept policy. {tested} of its {len(fam.entries)} comparisons have "
             "paired seeds and form the family of Holm's correction (alpha 0.05); p: paired t-test on the per-seed "
             "HV differences (it tests ratio of means = 1, and rejects at 0.05 exactly where Fieller's 95% interval, "
             "when bounded, excludes 1). A verdict is established when Holm rejects and the interval agrees; "
             "'weak': the interval bound nearest 1 lies within 2% of 1. **Every other comparison in this report "
             "is exploratory** (no correction for multiple comparisons).", "",
             "| archive rule | budget | env | A | B | seeds | HV A/B (ratio; diff where B is near 0) | 95% interval | p | Holm p | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for (rule, budget, env, a, b), e in sorted(fam.entries.items(), key=lambda kv: (RULES.index(kv[0][0]),
                                                                                     budget_key(kv[0][1]), kv[0][2:])):
        p = e["paired"]
        if p is None:
            lines.append(f"| {RULE_NAMES[rule]} | {budget} | {env} | {a} | {b} | none | unknown | unknown | n/a | "
                         "n/a | not tested (no paired seeds with this rule's front recorded) |")
            continue
        v = fam.verdict(e).replace("A", a, 1).replace("B", b, 1) + (" (weak)" if p.weak and e["rejected"] else "")
        interval = f"[{p.low:.2f}, {p.high:.2f}]".replace("inf", "∞") if p.n >= 2 else "n/a (1 seed)"
        est = f"{p.estimate:.2f}" if p.kind == "ratio" else f"diff {p.estimate:+,.0f}"
        lines.append(f"| {RULE_NAMES[rule]} | {budget} | {env} | {a} | {b} | {','.join(map(str, e['seeds']))} | "
                     f"{est} | {interval} | {_p(p.p)} | {_p(e['adjusted'])} | {v} |")
    return "\n".join(lines) + "\n"
