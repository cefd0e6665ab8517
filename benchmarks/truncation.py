"""Truncation error of an evaluation horizon, measured on every run's final evaluation at no extra env steps.

The protocol's final evaluation runs every episode to its end (:func:`benchmarks.protocol.rollout`); the
discounted return of an episode's first H rewards is what an evaluation stopped after H steps gives for the same
deterministic policy and reset seed (``emos_plugin.evaluation.evaluate_networks(..., horizon=H)``). The run record
keeps, per protocol and horizon, how far the per-policy mean truncated returns lie from the full-length ones.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from benchmarks.config import TRUNCATION_HORIZONS
from benchmarks.protocol import check_horizons

# Denominator floor of the relative error (return units): a mean full-length return of exactly 0 gives
# |error| / 1e-9 instead of a division by zero (the absolute error is recorded beside it).
REL_FLOOR = 1e-9
HEADER = ("| env | budget | algorithm | protocol | horizon | runs | policies per run | episodes | max rel error "
          "| median rel error | max abs error |")


def horizons_for(eval_horizon: int | None, fixed: Sequence[int] = TRUNCATION_HORIZONS) -> tuple[int, ...]:
    """The horizons (environment steps) a run records: ``fixed`` plus the run's own ``eval_horizon`` (None: none)."""
    return check_horizons([*fixed, *([] if eval_horizon is None else [eval_horizon])])


def truncation_errors(full: np.ndarray, truncated: dict[int, np.ndarray]) -> dict[str, dict]:
    """Per horizon (a string key, for JSON): errors of the mean truncated returns against the mean full ones.

    ``full`` and every ``truncated[H]``: discounted returns, shape (P policies, E episodes, m objectives). Per
    policy and objective the episodes' means are compared; ``max_rel_error`` and ``median_rel_error`` are the
    largest and median |mean truncated - mean full| / |mean full| (fractions, :data:`REL_FLOOR` below the
    denominator), ``max_abs_error`` the largest |mean truncated - mean full| (return units).
    """
    full = np.asarray(full, dtype=np.float64)
    mean_full = full.mean(axis=1)
    out = {}
    for h, cut in sorted(truncated.items()):
        diff = np.abs(np.asarray(cut, dtype=np.float64).mean(axis=1) - mean_full)
        rel = diff / np.maximum(np.abs(mean_full), REL_FLOOR)
        out[str(int(h))] = {"max_rel_error": float(rel.max()), "median_rel_error": float(np.median(rel)),
                            "max_abs_error": float(diff.max()), "policies": int(full.shape[0]),
                            "episodes": int(full.shape[1])}
    return out


def truncation_field(gamma: float, eval_horizon: int | None, by_protocol: dict[str, dict]) -> dict:
    """The run record's ``truncation`` entry: gamma, the run's own horizon and :func:`truncation_errors` per protocol."""
    return {"gamma": float(gamma), "eval_horizon": None if eval_horizon is None else int(eval_horizon),
            "protocols": by_protocol}


def _rows(records: list[dict]) -> list[dict]:
    """One row per record, protocol and horizon of the records that carry a ``truncation`` entry."""
    out = []
    for r in records:
        field = r.get("truncation")
        if not field:
            continue
        task = r["task"]
        for protocol, by_h in field.get("protocols", {}).items():
            for h, e in by_h.items():
                out.append({"env": task["env"]["env_id"], "budget": task["budget_tag"], "label": task["label"],
                            "protocol": protocol, "horizon": int(h), "own": field.get("eval_horizon") == int(h), **e})
    return out


def truncation_table(records: list[dict]) -> str:
    """Markdown section: per env, budget, algorithm, protocol and horizon, over the runs that recorded it, the
    largest and the median of the runs' median relative errors, and the largest absolute error; "" when no
    record carries the field (records written before it was recorded)."""
    rows = _rows(records)
    if not rows:
        return ""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["env"], row["budget"], row["label"], row["protocol"], row["horizon"]), []).append(row)
    lines = ["## Truncation error of the evaluation horizon", "",
             "Final evaluations, discounted returns of each episode's first H rewards against the full episode's "
             "(same policies and seeds, no extra env steps), per policy and objective over its episodes; max rel "
             "error: the largest over the runs; median rel error: the median of the runs' medians; "
             "(eval_horizon): the run's own evaluation horizon.", "", HEADER, "|" + "---|" * (HEADER.count("|") - 1)]
    for (env, budget, label, protocol, h), g in sorted(groups.items()):
        pols, eps = [x["policies"] for x in g], sorted({x["episodes"] for x in g})
        pol = str(min(pols)) if min(pols) == max(pols) else f"{min(pols)}-{max(pols)}"
        own = " (eval_horizon)" if all(x["own"] for x in g) else ""
        lines.append(f"| {env} | {budget} | {label} | {protocol} | {h}{own} | {len(g)} | {pol} | {'/'.join(map(str, eps))} "
                     f"| {max(x['max_rel_error'] for x in g):.3%} "
                     f"| {float(np.median([x['median_rel_error'] for x in g])):.3%} "
                     f"| {max(x['max_abs_error'] for x in g):.4f} |")
    return "\n".join(lines) + "\n"
