"""Paired comparisons across budgets: runs of one algorithm at one budget against another's at another budget.

An experiment's ``cross_budget`` (:mod:`benchmarks.experiments`) names pairs ``(A, A budget, B, B budget)``,
e.g. MORL/D at 200k steps against EMOS at 1M steps. Per env and archive rule (:mod:`benchmarks.archive`) the
hypervolume of A's and B's runs of the same seed are paired, as the report's paired tables pair one budget
(:func:`benchmarks.family.paired_on_seeds`: ratio of means with Fieller's interval, :mod:`benchmarks.stats`),
but only where both runs ran on the same library versions (:func:`benchmarks.provenance.version_differences`,
the rule of the primary comparisons of :func:`benchmarks.ablation.primary_section`): the simulator itself may
differ between releases. Every such comparison is exploratory, outside the Holm-corrected family.
"""

from __future__ import annotations

from benchmarks.archive import NO_POPULATION, RULE_NAMES, RULES
from benchmarks.experiments import CrossPair
from benchmarks.family import PRIMARY_METRIC, paired_on_seeds, seed_values
from benchmarks.provenance import version_differences
from benchmarks.tables import _paired_line


def run_versions(records: list[dict]) -> dict[tuple, dict]:
    """(label, env, budget, seed) -> the record's ``versions`` (empty when not recorded)."""
    out = {}
    for r in records:
        t = r["task"]
        out[(t["label"], t["env"]["env_id"], t["budget_tag"], int(t["seed"]))] = r.get("versions") or {}
    return out


def check_pairs(rules, pairs: tuple[CrossPair, ...] | list) -> None:
    """``ValueError`` naming ``cross_budget`` and the side when a pair's label has no runs at its budget (a
    misspelled label or budget would otherwise give an empty table)."""
    shown = rules[rules["protocol"] != NO_POPULATION]
    have = set(zip(shown["label"], shown["budget"]))
    for a, ba, b, bb in pairs:
        for label, budget in ((a, ba), (b, bb)):
            if (label, budget) not in have:
                known = ", ".join(f"{lab}@{bud}" for lab, bud in sorted(have))
                raise ValueError(f"cross_budget pair [{a!r}, {ba!r}, {b!r}, {bb!r}]: no runs of {label} at budget "
                                 f"{budget} in these records (runs: {known})")


def split_seeds(a: dict[int, float], b: dict[int, float], versions: dict[tuple, dict], side_a: tuple,
                side_b: tuple) -> tuple[list[int], list[str]]:
    """The seeds both sides have on the same library versions, and why each other seed of either side is left
    out. ``side_a`` / ``side_b``: (label, env, budget) of the two sides' runs."""
    kept, left = [], []
    for s in sorted(set(a) | set(b)):
        if s not in a or s not in b:
            lacking = side_b if s in a else side_a
            left.append(f"seed {s} (no run of {lacking[0]}@{lacking[2]} with this rule's front)")
            continue
        diff = version_differences(versions.get((*side_a, s), {}), versions.get((*side_b, s), {}))
        if diff:
            left.append(f"seed {s} (library versions differ: {', '.join(diff)})")
        else:
            kept.append(s)
    return kept, left


def _row(env: str, rule: str, a: str, b: str, va: dict, vb: dict, seeds: list[int]) -> str:
    """One table row: the paired comparison on ``seeds`` (tables.py's row), or why none was tested."""
    if not seeds:
        lacking = [name for name, v in ((a, va), (b, vb)) if not v]
        why = (f"this rule's front not recorded for {' and '.join(lacking)}" if lacking
               else "no seed of both on the same library versions")
        return (f"| {env} | {RULE_NAMES[rule]} | {PRIMARY_METRIC} | {a} | {b} | none | unknown | unknown | n/a | "
                f"n/a | not tested ({why}) | n/a | exploratory |")
    kept_a, kept_b = ({s: v[s] for s in seeds} for v in (va, vb))
    _, p = paired_on_seeds(kept_a, kept_b, PRIMARY_METRIC)
    return _paired_line(env, rule, PRIMARY_METRIC, a, b, seeds, kept_a, kept_b, p, None, None)


def cross_budget_rows(rules, records: list[dict], pairs) -> tuple[list[str], list[str]]:
    """Table rows of every pair, env and archive rule, and the notes naming the seeds left out."""
    versions = run_versions(records)
    shown = rules[rules["protocol"] != NO_POPULATION]
    rows, notes = [], []
    for a, ba, b, bb in pairs:
        envs = sorted(set(shown[(shown["label"] == a) & (shown["budget"] == ba)]["env"])
                      & set(shown[(shown["label"] == b) & (shown["budget"] == bb)]["env"]))
        name_a, name_b = f"{a}@{ba}", f"{b}@{bb}"
        for env in envs:
            for rule in RULES:
                va = seed_values(rules, rule, ba, env, a, PRIMARY_METRIC)
                vb = seed_values(rules, rule, bb, env, b, PRIMARY_METRIC)
                seeds, left = split_seeds(va, vb, versions, (a, env, ba), (b, env, bb))
                rows.append(_row(env, rule, name_a, name_b, va, vb, seeds))
                if left and va and vb:
                    notes.append(f"- {name_a} / {name_b} on {env}, {RULE_NAMES[rule]}: left out {'; '.join(left)}")
    return rows, notes


def cross_budget_section(rules, records: list[dict], pairs) -> str:
    """Markdown section "Paired across budgets" (empty without ``pairs``)."""
    if not pairs:
        return ""
    rows, notes = cross_budget_rows(rules, records, pairs)
    lines = ["## Paired across budgets (exploratory)", "",
             "Runs of A at one budget against runs of B at another (the experiment's `cross_budget`), hypervolume "
             "paired by seed under both archive rules: ratio of means A/B with Fieller's 95% interval, as the "
             "paired tables of one budget ('not established' where the interval contains 1; '(weak)' where the "
             "bound nearest 1 is within 2% of 1; p: paired t-test on the per-seed differences). A seed is paired "
             "only where both runs ran on the same library versions (the simulator may differ between releases); "
             "the seeds left out are named below the table. **These comparisons are exploratory: not in the "
             "Holm-corrected family** (no correction for multiple comparisons), and the two sides trained "
             "different numbers of env steps by design.", "",
             "| env | archive rule | metric | A | B | seeds | A per seed | B per seed | A vs B | 95% interval | verdict | "
             "p | family |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|", *rows]
    if notes:
        lines += ["", "Seeds left out:", "", *notes]
    return "\n".join(lines) + "\n"
