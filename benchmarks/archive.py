"""The two archive rules every table reports, the same for every algorithm.

- ``final`` (a): the final policies only: the final population of an archive algorithm (EMOS, the control,
  PGMORL, MORL/D: the trailing candidates of its final evaluation, recorded as the final row's
  ``population``), or the final conditioned policy at the protocol's ``num_conditioned_weights`` (CAPQL,
  GPI-LS: the final row itself).
- ``kept`` (b): every policy the algorithm evaluated and kept during training: an archive algorithm's final
  archive and population (the final row as recorded); for a conditioned-policy algorithm, which keeps no
  archive, the Pareto front of the union of every point of its conditioned policy the benchmark evaluated
  during the run (intermediate and final evaluations, same protocol).

A rule whose front a record does not carry (a final population in records made before it was recorded;
the ``raw-obs`` rows, which are PGMORL's own archive evaluations) is unknown: NaN, with the reason.
"""

from __future__ import annotations

import numpy as np

from benchmarks.protocol import METRICS, front_metrics, pareto_front

RULES = ("kept", "final")  # table order
RULE_NAMES = {"final": "(a) final policies", "kept": "(b) every kept policy"}
CONDITIONED = "conditioned"  # the protocol of weight-conditioned algorithms (CAPQL, GPI-LS)
NO_POPULATION = "raw-obs"  # rows of an algorithm's own archive evaluations: no population among them


def population_entry(points: np.ndarray, count: int | None, ref_point, num_eum_weights: int) -> dict | None:
    """Metrics and front of the last ``count`` evaluated points (the current policies; None: not separable)."""
    if not count:
        return None
    pts = np.asarray(points, dtype=np.float64)[-int(count):]
    return {**front_metrics(pts, ref_point, num_eum_weights), "num_policies": int(count),
            "front": pareto_front(pts).round(4).tolist()}


def _unknown(reason: str) -> dict:
    return {**{m: float("nan") for m in METRICS}, "front": [], "known": False, "note": reason}


def _from_row(row: dict, note: str) -> dict:
    return {**{m: row.get(m) for m in METRICS}, "front": row.get("front") or [], "known": True, "note": note}


def _union(rows: list[dict], final: dict, env: dict) -> dict:
    """The Pareto front of the union of every evaluated front of ``rows``, with its metrics."""
    fronts = [np.asarray(r["front"], dtype=np.float64) for r in rows if r.get("front")]
    note = f"union of {len(rows)} evaluations"
    if not fronts:
        return _from_row(final, note)
    union = pareto_front(np.vstack(fronts))
    own = pareto_front(np.asarray(final["front"], dtype=np.float64)) if final.get("front") else np.zeros((0, 0))
    if own.shape == union.shape and np.allclose(np.sort(own, axis=0), np.sort(union, axis=0)):
        return _from_row(final, note)  # the final front is the union's: same metrics
    if env.get("ref_point") is None or env.get("num_eum_weights") is None:
        return _unknown("the record carries no ref_point / num_eum_weights to score the union")
    return {**front_metrics(union, env["ref_point"], int(env["num_eum_weights"])), "front": union.round(4).tolist(),
            "known": True, "note": note}


def rule_entries(record: dict) -> list[dict]:
    """One row per (protocol, rule) of a finished record: the run's identity, the rule and its metrics."""
    task = record["task"]
    env = task.get("env") or {}
    out = []
    by_protocol: dict[str, list[dict]] = {}
    for e in record.get("evaluations", []):
        by_protocol.setdefault(e["protocol"], []).append(e)
    for protocol, rows in by_protocol.items():
        finals = [r for r in rows if r.get("final")]
        if not finals:
            continue
        final = finals[-1]
        ident = {k: final.get(k) for k in ("run_id", "algo", "variant", "label", "env", "seed", "budget")}
        ident["protocol"] = protocol
        if protocol == CONDITIONED:
            rules = {"final": _from_row(final, f"final conditioned policy at {final.get('num_candidates')} weights"),
                     "kept": _union(rows, final, env)}
        else:
            pop = final.get("population")
            if pop is not None:
                a = {**{m: pop.get(m) for m in METRICS}, "front": pop.get("front") or [], "known": True,
                     "note": f"final population ({pop.get('num_policies')} policies)",
                     "policies": pop.get("num_policies")}
            elif protocol == NO_POPULATION:
                a = _unknown("the algorithm's own archive evaluations: no population among them")
            else:
                a = _unknown("final population not recorded")
            rules = {"final": a, "kept": _from_row(final, f"final archive and population "
                                                          f"({final.get('num_candidates')} policies)")}
        for rule in RULES:
            out.append({**ident, "rule": rule, **rules[rule]})
    return out


def rule_table(records: list[dict]):
    """DataFrame of :func:`rule_entries` of every record (columns: identity, protocol, rule, metrics, front,
    known, note)."""
    import pandas as pd

    rows = [e for r in records for e in rule_entries(r)]
    return pd.DataFrame(rows, columns=["run_id", "algo", "variant", "label", "env", "seed", "budget", "protocol",
                                       "rule", *METRICS, "front", "known", "note", "policies"])
