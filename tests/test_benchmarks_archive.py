"""Archive rules (a) final policies and (b) every kept policy, and the Holm-corrected family of primary comparisons."""

import numpy as np
import pytest

from benchmarks.archive import rule_entries, rule_table
from benchmarks.family import build_family, family_section, primary_pairs
from benchmarks.protocol import front_metrics

ENV = "mo-hopper-2d-v4"
REF = [-100.0, -100.0]


def _row(algo, label, seed, budget, protocol, step, points, final, population=None):
    pts = np.asarray(points, dtype=float)
    row = {"run_id": f"{ENV}__{algo}__{budget}__s{seed}", "algo": algo, "variant": "", "label": label, "env": ENV,
           "seed": seed, "budget": budget, "protocol": protocol, "global_step": step, "train_seconds": float(step),
           "final": final, "num_candidates": len(pts), **front_metrics(pts, REF, 10), "front": pts.tolist()}
    if population is not None:
        pop = np.asarray(population, dtype=float)
        row["population"] = {**front_metrics(pop, REF, 10), "num_policies": len(pop), "front": pop.tolist()}
    return row


def _record(algo, label, seed, rows, budget="steps1000"):
    return {"run_id": rows[0]["run_id"], "status": "finished", "evaluations": rows, "global_step": 1000,
            "train_steps": 1000, "eval_steps": 0, "steps_per_second": 10.0, "train_seconds": 100.0,
            "peak_rss_mb": 1.0, "task": {"label": label, "seed": seed, "budget_tag": budget,
                                         "env": {"env_id": ENV, "ref_point": REF, "num_eum_weights": 10},
                                         "algo": {"algo": algo, "variant": ""}}}


def _hv(points):
    return front_metrics(np.asarray(points, dtype=float), REF, 10)["hypervolume"]


def test_conditioned_policy_kept_rule_is_the_union_of_its_evaluated_points():
    # CAPQL's best point came at an intermediate evaluation (as on hopper seed 0 at 10 minutes): (b) keeps it
    rows = [_row("capql", "CAPQL", 0, "steps1000", "conditioned", 500, [[80, 0], [0, 10]], False),
            _row("capql", "CAPQL", 0, "steps1000", "conditioned", 1000, [[40, 20]], True)]
    by_rule = {e["rule"]: e for e in rule_entries(_record("capql", "CAPQL", 0, rows))}
    assert by_rule["final"]["hypervolume"] == pytest.approx(140 * 120)  # the final conditioned policy only
    # union front {(80, 0), (40, 20)} ((0, 10) is dominated by (40, 20)): boxes to (-100, -100):
    # 180 x 100 (y up to 0) + 140 x 20 (y from 0 to 20, x up to 40) = 20,800
    assert by_rule["kept"]["hypervolume"] == pytest.approx(20_800) == pytest.approx(_hv([[80, 0], [40, 20]]))
    assert by_rule["kept"]["known"] and by_rule["kept"]["note"] == "union of 2 evaluations"
    assert sorted(map(tuple, by_rule["kept"]["front"])) == [(40, 20), (80, 0)]


def test_archive_algorithm_final_rule_is_its_final_population():
    rows = [_row("emos", "EMOS", 0, "steps1000", "frozen-obs", 500, [[90, 0]], False),
            _row("emos", "EMOS", 0, "steps1000", "frozen-obs", 1000, [[90, 0], [0, 90], [30, 30]], True,
                 population=[[30, 30], [0, 90]])]
    by_rule = {e["rule"]: e for e in rule_entries(_record("emos", "EMOS", 0, rows))}
    assert by_rule["kept"]["hypervolume"] == pytest.approx(_hv([[90, 0], [0, 90], [30, 30]]))
    assert by_rule["final"]["hypervolume"] == pytest.approx(_hv([[30, 30], [0, 90]]))
    # an intermediate point is not credited to an archive algorithm beyond what it kept
    old = [dict(r) for r in rows]
    del old[1]["population"]
    unknown = {e["rule"]: e for e in rule_entries(_record("emos", "EMOS", 0, old))}
    assert not unknown["final"]["known"] and np.isnan(unknown["final"]["hypervolume"])
    assert unknown["final"]["note"] == "final population not recorded"
    raw = [_row("pgmorl", "PGMORL", 0, "steps1000", "raw-obs", 1000, [[10, 10]], True)]
    assert not {e["rule"]: e for e in rule_entries(_record("pgmorl", "PGMORL", 0, raw))}["final"]["known"]


def _grid(emos_hv, other_hv, other=("MOPPO-indep", "moppo-indep"), budget="steps1000"):
    """Records whose fronts are single points (x, 0): HV = (x + 100) * 100 under both rules."""
    recs = []
    for (label, algo), values in (((("EMOS", "emos")), emos_hv), (other, other_hv)):
        proto = "conditioned" if algo == "capql" else "frozen-obs"
        for seed, hv in enumerate(values):
            x = hv / 100 - 100
            pop = None if proto == "conditioned" else [[x, 0]]
            recs.append(_record(algo, label, seed, [_row(algo, label, seed, budget, proto, 1000, [[x, 0]], True,
                                                         population=pop)], budget))
    return recs


def test_the_family_holds_emos_against_its_control_per_budget_and_baselines_at_the_headline_only():
    recs = (_grid([13000, 13100, 12900], [10000, 10100, 9900], budget="steps1000")
            + _grid([13000, 13100, 12900], [10000, 10100, 9900], budget="steps500")
            + _grid([13000, 13100, 12900], [12000, 12100, 11900], ("CAPQL", "capql"), budget="steps1000")
            + _grid([13000, 13100, 12900], [12000, 12100, 11900], ("CAPQL", "capql"), budget="steps500"))
    rules = rule_table(recs)
    keys = primary_pairs(rules, "steps1000")
    assert ("kept", "steps1000", ENV, "EMOS", "CAPQL") in keys and ("final", "steps1000", ENV, "EMOS", "CAPQL") in keys
    assert ("kept", "steps500", ENV, "EMOS", "MOPPO-indep") in keys
    assert not [k for k in keys if k[1] == "steps500" and k[4] == "CAPQL"]  # not the headline: exploratory
    assert len(keys) == 2 * 3
    fam = build_family(rules)
    assert fam.headline == "steps1000"  # the largest budget EMOS ran at
    # Holm over the 6: each adjusted p is a multiple of its raw p by the rank's factor, monotone
    ps = sorted((e["paired"].p, e["adjusted"]) for e in fam.entries.values())
    m = len(ps)
    running = 0.0
    for i, (p, adj) in enumerate(ps):
        running = max(running, min(1.0, (m - i) * p))
        assert adj == pytest.approx(running)
    md = family_section(fam)
    assert "6 of its 6 comparisons" in md and "**Every other comparison in this report is exploratory**" in md


def test_a_primary_verdict_stands_only_after_holm_and_weak_bounds_are_marked():
    # EMOS 1.5% above the control on every seed: interval excludes 1 (lower bound 1.012: weak)
    recs = _grid([101.5 * 100, 103.4 * 100, 99.6 * 100], [10000, 10200, 9800])
    fam = build_family(rule_table(recs))
    e = fam.get("kept", "steps1000", ENV, "EMOS", "MOPPO-indep")
    assert e["paired"].verdict == "A higher" and e["paired"].weak
    # two comparisons (both rules), raw p 0.0015 each: Holm 0.003 and 0.003, both rejected
    assert e["adjusted"] == pytest.approx(2 * e["paired"].p) and e["rejected"]
    assert "EMOS higher (weak)" in family_section(fam)
    # a raw p of about 0.03 is below 0.05 but not after doubling (two rules): not established after Holm
    noisy = _grid([10500, 10900, 10300], [10000, 10200, 9900])
    fam = build_family(rule_table(noisy))
    e = fam.get("kept", "steps1000", ENV, "EMOS", "MOPPO-indep")
    assert e["paired"].p < 0.05 and e["paired"].verdict == "A higher"
    assert e["adjusted"] >= 0.05 and fam.verdict(e) == "not established"


def test_the_report_states_both_rules_and_the_family(tmp_path):
    from benchmarks.report import build_report
    from benchmarks.store import ResultsStore

    store = ResultsStore(tmp_path / "res")
    for r in _grid([13000, 13100, 12900], [12000, 12100, 11900], ("CAPQL", "capql")):
        store.save(r)
    # CAPQL seed 0 was better at an intermediate evaluation: (b) credits it, (a) does not
    rec = store.load(f"{ENV}__capql__steps1000__s0")
    rec["evaluations"].insert(0, _row("capql", "CAPQL", 0, "steps1000", "conditioned", 500, [[60, 0]], False))
    store.save(rec)
    md = (build_report(tmp_path / "res", tmp_path / "rep", thesis_dir=tmp_path / "none") / "report.md").read_text()
    lines = md.splitlines()
    capql = [line for line in lines if line.startswith(f"| {ENV} | CAPQL | ")]
    kept = next(line for line in capql if "(b) every kept policy" in line)
    final = next(line for line in capql if "(a) final policies" in line)
    assert "12,000 ± " in final and f"{(16000 + 12100 + 11900) / 3:,.0f} ± " in kept
    paired = [line for line in lines if "| hypervolume | EMOS | CAPQL |" in line]
    assert len(paired) == 2 and all("primary: Holm p" in line for line in paired)
    assert "16,000; 12,100; 11,900" in next(line for line in paired if "(b) every kept policy" in line)
    eum = next(line for line in lines if "| eum | EMOS | CAPQL |" in line)
    assert eum.endswith("| exploratory |")
    assert "## Primary comparisons (Holm-corrected family)" in md


def test_the_default_and_its_control_can_be_named_per_experiment():
    recs = _grid([13000, 13100, 12900], [10000, 10100, 9900], ("MOPPO-indep[shared-training]", "moppo-indep"))
    for r in recs:  # the default of these runs is a named variant
        if r["task"]["label"] == "EMOS":
            r["task"]["label"] = "EMOS[shared-norm]"
            for e in r["evaluations"]:
                e["label"] = "EMOS[shared-norm]"
    rules = rule_table(recs)
    assert build_family(rules).entries == {}  # no EMOS / MOPPO-indep rows: an empty family
    fam = build_family(rules, emos="EMOS[shared-norm]", control="MOPPO-indep[shared-training]")
    assert set(fam.entries) == {(rule, "steps1000", ENV, "EMOS[shared-norm]", "MOPPO-indep[shared-training]")
                                for rule in ("kept", "final")}
    assert "default configuration of these runs: EMOS[shared-norm]" in family_section(fam)


def test_final_populations_section_lists_each_runs_points_and_spread_and_skips_the_others():
    from benchmarks.populations import population_table

    emos = [_row("emos", "EMOS", 3, "steps1000", "frozen-obs", 1000, [[90, 0], [0, 90], [30, 30]], True,
                 population=[[30, 30], [0, 90], [10, 40]])]
    capql = [_row("capql", "CAPQL", 3, "steps1000", "conditioned", 1000, [[40, 20]], True)]
    old = [_row("pgmorl", "PGMORL", 3, "steps1000", "frozen-obs", 1000, [[10, 10]], True)]  # no population
    section = population_table(rule_table([_record("emos", "EMOS", 3, emos), _record("capql", "CAPQL", 3, capql),
                                           _record("pgmorl", "PGMORL", 3, old)]))
    lines = [ln for ln in section.splitlines() if ln.startswith(f"| {ENV} ")]
    # the population's front is recorded as given (the runner stores its Pareto front); sorted by objective 1,
    # spread 30 - 0 = 30 and 90 - 30 = 60
    assert lines == [f"| {ENV} | steps1000 | EMOS | frozen-obs | 3 | 3 | 3 | (0.0, 90.0); (10.0, 40.0); (30.0, 30.0) "
                     f"| 30.0, 60.0 |"]
    assert population_table(rule_table([_record("capql", "CAPQL", 3, capql)])) == ""
