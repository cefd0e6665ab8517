"""Which members each generation trained and which slots its children took, as a report section (from the
records' ``algo_summary["generation_log"]``, Algorithms 2 and 3)."""

from __future__ import annotations

import numpy as np

from benchmarks.family import budget_key

HEADER = ("| env | budget | algorithm | seed | generations | selected per slot | most selected | children kept "
          "per slot | iterations per selection |")


def slot_counts(rows: list[dict], field: str, pop_size: int) -> np.ndarray:
    """How often each slot 0..pop_size-1 appears in ``field`` ("selected" or "replaced") over the rows."""
    counts = np.zeros(pop_size, dtype=int)
    for row in rows:
        for slot in row[field]:
            counts[int(slot)] += 1
    return counts


def selection_table(records: list[dict]) -> str:
    """Markdown section: per run whose record carries a generation log, how often each population slot was
    selected for the policy-gradient update, the most selected slot's share of the generations, how often a child
    kept each slot, and the iterations a selected member trained per generation; "" when no record carries one
    (records written before it was recorded)."""
    runs = [r for r in records if (r.get("algo_summary") or {}).get("generation_log")]
    if not runs:
        return ""
    lines = ["## Selection and replacement", "",
             "Per run, over its generations (warm-up excluded): how often each population slot (0, 1, ...) was "
             "selected for the policy-gradient update (Algorithm 2: the lowest scores S), the most selected slot "
             "and its share of the generations (every slot: each was selected in every generation, as in the "
             "control), how often a child took each slot and kept it (Algorithm 3; none "
             "in the control), and the MOPPO iterations each selected member trained per generation.", "",
             HEADER, "|" + "---|" * (HEADER.count("|") - 1)]
    order = sorted(runs, key=lambda r: (r["task"]["env"]["env_id"], budget_key(r["task"]["budget_tag"]),
                                        r["task"]["label"], int(r["task"]["seed"])))
    for r in order:
        log, t = r["algo_summary"]["generation_log"], r["task"]
        pop = len(log[0]["scores"])
        sel, kept = slot_counts(log, "selected", pop), slot_counts(log, "replaced", pop)
        top = int(np.argmax(sel))
        most = "every slot: 100%" if sel.min() == len(log) else f"slot {top}: {sel[top] / len(log):.0%}"
        iters = sorted({int(g["iterations"]) for g in log})
        span = str(iters[0]) if len(iters) == 1 else f"{iters[0]}-{iters[-1]}"
        lines.append(f"| {t['env']['env_id']} | {t['budget_tag']} | {t['label']} | {t['seed']} | {len(log)} "
                     f"| {' / '.join(map(str, sel))} | {most} "
                     f"| {' / '.join(map(str, kept))} | {span} |")
    return "\n".join(lines) + "\n"
