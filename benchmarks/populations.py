"""The final population of every archive algorithm's run as a report section: the spread of rule (a)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from benchmarks.archive import CONDITIONED
from benchmarks.family import budget_key


def population_table(rules) -> str:
    """Markdown section: the final population of every run whose record carries it (rule (a) of an archive
    algorithm): its policies, its non-dominated points (mean discounted returns, by the first objective) and their
    spread (largest minus smallest, per objective); "" when no run carries one."""
    rows = rules[(rules["rule"] == "final") & rules["known"].astype(bool) & (rules["protocol"] != CONDITIONED)]
    if rows.empty:
        return ""
    lines = ["## Final populations", "",
             "Rule (a) of every archive algorithm's run: the final population's non-dominated points (objective 1, "
             "objective 2; sorted by objective 1) and their spread, the largest minus the smallest value per "
             "objective (0 with one point).", "",
             "| env | budget | algorithm | protocol | seed | policies | non-dominated | points | spread |",
             "|---|---|---|---|---|---|---|---|---|"]
    order = rows.assign(_b=[budget_key(b) for b in rows["budget"]]).sort_values(
        ["env", "_b", "label", "protocol", "seed"])
    for _, r in order.iterrows():
        pts = np.asarray(r["front"], dtype=np.float64).reshape(-1, 2) if len(r["front"]) else np.zeros((0, 2))
        pts = pts[np.argsort(pts[:, 0])]
        shown = "; ".join("(" + ", ".join(f"{v:.1f}" for v in p) + ")" for p in pts)
        spread = ", ".join(f"{v:.1f}" for v in (pts.max(axis=0) - pts.min(axis=0))) if len(pts) else ""
        policies = "unknown" if pd.isna(r["policies"]) else int(r["policies"])
        lines.append(f"| {r['env']} | {r['budget']} | {r['label']} | {r['protocol']} | {r['seed']} "
                     f"| {policies} | {len(pts)} | {shown} | {spread} |")
    return "\n".join(lines) + "\n"
