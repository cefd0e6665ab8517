"""The report builds figures and tables from a small results folder with known numbers."""

import numpy as np
import pandas as pd
import pytest

from benchmarks.report import _colors, build_report
from benchmarks.store import ResultsStore

ENV = "mo-hopper-2d-v4"


def _record(algo, label, seed, protocol, points_by_step, sps):
    from benchmarks.protocol import front_metrics

    rid = f"{ENV}__{algo}__min1__s{seed}__x"
    evals = []
    steps = sorted(points_by_step)
    for k, step in enumerate(steps):
        pts = np.asarray(points_by_step[step], dtype=float)
        evals.append({"run_id": rid, "algo": algo, "variant": "", "label": label, "env": ENV, "seed": seed,
                      "budget": "min1", "protocol": protocol, "global_step": step, "train_seconds": 10.0 * (k + 1),
                      "final": step == steps[-1], "num_candidates": len(pts),
                      **front_metrics(pts, [-100.0, -100.0], 50), "front": pts.tolist()})
    return {"run_id": rid, "status": "finished", "evaluations": evals, "global_step": steps[-1],
            "steps_per_second": sps, "train_seconds": 10.0 * len(steps), "peak_rss_mb": 100.0,
            "task": {"label": label, "seed": seed, "budget_tag": "min1", "env": {"env_id": ENV},
                     "algo": {"algo": algo, "variant": ""}}}


def test_report_from_a_small_results_dir(tmp_path):
    store = ResultsStore(tmp_path / "res")
    for seed, shift in ((0, 0.0), (1, 10.0)):
        store.save(_record("emos", "EMOS", seed, "frozen-obs",
                           {1000: [[0, 0]], 2000: [[100 + shift, 0], [0, 100 + shift]]}, 2000.0))
        store.save(_record("capql", "CAPQL", seed, "conditioned", {500: [[0, 0]], 900: [[40, 0]]}, 100.0))
        size = 105.0 if seed == 0 else 95.0  # HV 31,000 and 29,000: a paired ratio that crosses 1
        store.save(_record("gpi-ls", "GPI-LS", seed, "conditioned", {900: [[size, 0], [0, size]]}, 3.0))
    store.save({"run_id": "broken", "status": "failed", "error": "x", "evaluations": [], "task": {}})
    out = build_report(tmp_path / "res", tmp_path / "rep", thesis_dir=tmp_path / "no-thesis")
    names = {p.name for p in out.iterdir()}
    assert {"report.md", f"curves_{ENV}_min1.png", f"front_{ENV}_min1.png", "evaluations_igd.csv"} <= names
    assert (out / f"curves_{ENV}_min1.png").stat().st_size > 10_000
    md = (out / "report.md").read_text()
    # HV of {(100,0),(0,100)} w.r.t. (-100,-100): 200*100 + 100*200 - 100*100 = 30,000; seed 1 (110):
    # 210*100 + 100*210 - 100*100 = 32,000. Mean 31,000; 95% CI half-width = t(0.975, 1) * std / sqrt(2)
    # = 12.706 * 1414.2 / 1.4142 = 12,706
    row = next(line for line in md.splitlines() if line.startswith(f"| {ENV} | EMOS |"))
    assert "31,000 ± 12,706" in row and "| 2 |" in row and "2,000.0" in row
    capql_hv = 140 * 100  # single point (40, 0)
    assert f"{capql_hv:,}" in next(line for line in md.splitlines() if line.startswith(f"| {ENV} | CAPQL |"))
    # paired (same seed) HV ratio EMOS/CAPQL: CAPQL has no spread, so Fieller's interval is the t interval of
    # EMOS's mean over 14,000: (31,000 -+ 12,706) / 14,000 = [1.31, 3.12]
    paired = [line for line in md.splitlines() if line.startswith(f"| {ENV} | ")]
    hv = next(line for line in paired if "| hypervolume | EMOS | CAPQL |" in line)
    assert "30,000; 32,000 | 14,000; 14,000 | ratio 2.21 | [1.31, 3.12] | EMOS higher |" in hv
    hv_gpi = next(line for line in paired if "| hypervolume | EMOS | GPI-LS |" in line)
    assert "ratio 1.03" in hv_gpi and "not established" in hv_gpi
    eum = next(line for line in paired if "| eum | EMOS | CAPQL |" in line)
    assert "| diff +" in eum and "ratio" not in eum  # EUM is compared by difference, never by ratio
    # IGD to the union {(110,0),(0,110)}: EMOS 10 and 0, CAPQL's (40,0) (70 + sqrt(40^2 + 110^2)) / 2 = 93.52 on
    # both seeds; EMOS - CAPQL = -83.52, -93.52, interval [-152, -25]: lower is better, the verdict names EMOS
    igd = next(line for line in paired if "| igd | EMOS | CAPQL |" in line)
    assert "| diff -88.52 |" in igd and "| EMOS lower (better) |" in igd and "CAPQL higher" not in igd
    assert "IGD reference fronts" in md and "union of the final fronts of all 6 runs at budget min1" in md
    import json

    assert json.loads((out / "igd_reference.json").read_text())[ENV] == [[110.0, 0.0], [0.0, 110.0]]
    ev = pd.read_csv(out / "evaluations_igd.csv")
    # the union front of the finals is EMOS seed 1's; its own IGD is 0
    best = ev[(ev["label"] == "EMOS") & (ev["seed"] == 1) & ev["final"]]
    assert best["igd"].iloc[0] == pytest.approx(0.0)
    assert (ev[ev["label"] == "CAPQL"]["igd"] > 0).all()


def test_report_needs_finished_runs(tmp_path):
    store = ResultsStore(tmp_path / "res")
    store.save({"run_id": "broken", "status": "failed", "error": "x", "evaluations": [], "task": {}})
    with pytest.raises(ValueError, match="no finished runs"):
        build_report(tmp_path / "res")


def test_report_draws_other_step_budgets_over_each_budget(tmp_path):
    from benchmarks.report import _load, _other_step_runs, build_report

    store = ResultsStore(tmp_path / "res")
    for seed in (0, 1):
        rec = _record("capql", "CAPQL", seed, "conditioned", {100: [[10, 0]], 200: [[40, 0]]}, 100.0)
        long = _record("emos", "EMOS", seed, "frozen-obs", {100: [[5, 5]], 200: [[50, 5]], 1000: [[90, 5]]}, 900.0)
        for r, budget in ((rec, "steps200"), (long, "steps1000")):
            r["run_id"] = r["run_id"].replace("min1", budget)
            r["task"]["budget_tag"] = budget
            for e in r["evaluations"]:
                e["budget"], e["run_id"] = budget, r["run_id"]
            store.save(r)
    _, ev, _ = _load(tmp_path / "res")
    over = _other_step_runs(ev, ENV, "steps200")
    assert set(over["label"]) == {"EMOS"} and set(over["budget"]) == {"steps1000"}
    under = _other_step_runs(ev, ENV, "steps1000")  # the 200-step runs drawn whole in the 1000-step figure
    assert set(under["label"]) == {"CAPQL"} and set(under["budget"]) == {"steps200"} and len(under) == 4
    md = (build_report(tmp_path / "res", tmp_path / "rep", thesis_dir=tmp_path / "none") / "report.md").read_text()
    assert "union of the final fronts of all 2 runs at budget steps1000" in md  # the largest budget


def test_report_of_several_folders_takes_a_repeated_run_from_the_last(tmp_path):
    from benchmarks.cli import main

    old, new = ResultsStore(tmp_path / "old"), ResultsStore(tmp_path / "new")
    old.save(_record("emos", "EMOS", 0, "frozen-obs", {1000: [[10, 0]]}, 100.0))  # HV 110 * 100
    old.save(_record("capql", "CAPQL", 0, "conditioned", {1000: [[20, 0]]}, 100.0))
    rerun = _record("emos", "EMOS", 0, "frozen-obs", {1000: [[30, 0]]}, 100.0)  # HV 130 * 100
    rerun["run_id"] += "2"
    for e in rerun["evaluations"]:
        e["run_id"] = rerun["run_id"]
    new.save(rerun)
    assert main(["report", str(tmp_path / "old"), str(tmp_path / "new"), "--out", str(tmp_path / "rep"),
                 "--thesis-curves", str(tmp_path / "none")]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "2 finished runs" in md and "Results folders:" in md
    assert "13000" in md.replace(",", "") and "11000" not in md.replace(",", "")
    assert "CAPQL" in md  # a run only in the first folder is kept


def test_one_label_with_two_configurations_is_refused(tmp_path):
    from benchmarks.report import _load

    a, b = ResultsStore(tmp_path / "a"), ResultsStore(tmp_path / "b")
    first = _record("emos", "EMOS", 0, "frozen-obs", {1000: [[10, 0]]}, 100.0)
    first["algo_summary"] = {"config": {"member_normalizers": True, "pop_size": 4}}
    second = _record("emos", "EMOS", 1, "frozen-obs", {1000: [[20, 0]]}, 100.0)
    second["algo_summary"] = {"config": {"member_normalizers": False, "pop_size": 4, "newer_key": 1}}
    a.save(first)
    b.save(second)
    with pytest.raises(ValueError, match=r"records labelled EMOS on mo-hopper-2d-v4 \(min1\) ran different "
                                         r"configurations: member_normalizers = True in .*s0.*, False in .*s1"):
        _load([tmp_path / "a", tmp_path / "b"])
    second["algo_summary"]["config"]["member_normalizers"] = True  # a key only one has is not a difference
    b.save(second)
    records, _, _ = _load([tmp_path / "a", tmp_path / "b"])
    assert len(records) == 2


@pytest.mark.parametrize("old_summary", [{"config": {"member_normalizers": False}}, None],
                         ids=["config-without-env_stack", "no-config"])
def test_records_of_the_per_env_default_are_not_merged_with_the_vector_default(tmp_path, old_summary):
    # a record of EMOS written before env_stack was recorded (or before any config was) ran the per-env stack
    from benchmarks.report import _load

    a, b = ResultsStore(tmp_path / "a"), ResultsStore(tmp_path / "b")
    old = _record("emos", "EMOS", 0, "frozen-obs", {1000: [[10, 0]]}, 100.0)
    if old_summary is not None:
        old["algo_summary"] = old_summary
    new = _record("emos", "EMOS", 1, "frozen-obs", {1000: [[20, 0]]}, 100.0)
    new["algo_summary"] = {"config": {"member_normalizers": False, "env_stack": "vector"}}
    a.save(old)
    b.save(new)
    with pytest.raises(ValueError, match=r"records labelled EMOS .* ran different configurations: env_stack = "
                                         r"'per-env' in .*s0.*, 'vector' in .*s1"):
        _load([tmp_path / "a", tmp_path / "b"])
    new["algo_summary"]["config"]["env_stack"] = "per-env"  # a per-env run merges with them
    b.save(new)
    assert len(_load([tmp_path / "a", tmp_path / "b"])[0]) == 2


def test_curve_colours_stay_distinct_beyond_the_default_cycle():
    few = _colors(["EMOS", "MOPPO-indep", "PGMORL"])
    many = _colors([f"EMOS[v{i}]" for i in range(15)])
    assert len({str(c) for c in few.values()}) == 3
    assert len({str(c) for c in many.values()}) == 15  # the default cycle has 10: 5 would repeat
    assert _colors(["b", "a", "a"]) == _colors(["a", "b"])  # one colour per label, independent of order


def test_the_report_names_the_library_versions_and_which_runs_ran_on_each(tmp_path):
    from benchmarks.report import versions_note

    def rec(label, seed, mujoco):
        r = _record("emos", label, seed, "frozen-obs", {1000: [[1, 1]]}, 1.0)
        r["versions"] = {"mujoco": mujoco, "numpy": "2.4.6", "wandb": "0.31.0"}
        return r
    same = versions_note([rec("EMOS", 0, "4.1.0"), rec("CAPQL", 0, "4.1.0")])
    assert same == "Library versions of every run: mujoco 4.1.0, numpy 2.4.6.\n"
    mixed = versions_note([rec("EMOS", 1, "4.0.1"), rec("EMOS", 0, "4.0.1"), rec("CAPQL", 0, "4.1.0")])
    assert "different library versions" in mixed
    assert f"- mujoco 4.0.1, numpy 2.4.6: EMOS on {ENV} seeds 0, 1" in mixed
    assert f"- mujoco 4.1.0, numpy 2.4.6: CAPQL on {ENV} seeds 0" in mixed
    store = ResultsStore(tmp_path / "res")
    for r in (rec("EMOS", 0, "4.0.1"), rec("EMOS", 1, "4.1.0")):
        store.save(r)
    md = (build_report(tmp_path / "res", tmp_path / "rep", thesis_dir=tmp_path / "no") / "report.md").read_text()
    assert f"- mujoco 4.1.0, numpy 2.4.6: EMOS on {ENV} seeds 1" in md


def test_figures_keep_each_colour_draw_single_evaluations_say_what_is_drawn_and_tables_flag_unequal_budgets(
        tmp_path, monkeypatch):
    from pathlib import Path

    from matplotlib.colors import to_rgba
    from matplotlib.figure import Figure

    figures = {}
    real = Figure.savefig

    def capture(self, fname, *args, **kwargs):
        figures["front" if "front" in Path(fname).name else "curves"] = self
        return real(self, fname, *args, **kwargs)
    monkeypatch.setattr(Figure, "savefig", capture)
    store = ResultsStore(tmp_path / "res")
    for seed in (0, 1):  # EMOS trained 737 steps, the control 491 (one evaluation each) under one budget label
        for r in (_record("emos", "EMOS", seed, "frozen-obs", {300: [[10, 0]], 737: [[100, 0], [0, 100]]}, 100.0),
                  _record("control", "Control", seed, "frozen-obs", {491: [[50, 0], [0, 50 + seed]]}, 100.0)):
            r["run_id"], r["task"]["budget_tag"] = r["run_id"].replace("min1", "steps800"), "steps800"
            r["train_steps"] = r["global_step"]  # records carry their real training steps
            for e in r["evaluations"]:
                e["budget"], e["run_id"] = "steps800", r["run_id"]
            store.save(r)
    md = (build_report(tmp_path / "res", tmp_path / "rep", thesis_dir=tmp_path / "none") / "report.md").read_text()

    curves, fronts = figures["curves"], figures["front"]
    lines = {ln.get_label().split(" (")[0]: ln for ln in curves.axes[0].get_lines()}
    control = lines["Control"]
    assert control.get_marker() == "o" and list(control.get_markevery()) == [0]  # one point: a dot, not a line
    assert lines["EMOS"].get_markevery() is None  # a real curve stays a line
    front_lines = {ln.get_label().split(" (")[0]: ln for ln in fronts.axes[0].get_lines()}
    for label in ("EMOS", "Control"):  # one colour per algorithm in both figures
        assert to_rgba(front_lines[label].get_color()) == to_rgba(lines[label].get_color())
    assert to_rgba(lines["EMOS"].get_color()) != to_rgba(lines["Control"].get_color())
    title = curves._suptitle.get_text()
    assert "thesis" not in title and "other step budgets" not in title and "single evaluations as dots" in title
    assert "best-EUM run" in fronts.axes[0].get_title()

    row = next(ln for ln in md.splitlines() if ln.startswith(f"| {ENV} | Control |"))
    assert "| 491 ⚠ |" in row
    assert "⚠ unequal budgets under one label" in md and "Control on mo-hopper-2d-v4 (491 of 737)" in md
    emos_row = next(ln for ln in md.splitlines() if ln.startswith(f"| {ENV} | EMOS |"))
    assert "737 |" in emos_row and "⚠" not in emos_row
    paired = next(ln for ln in md.splitlines() if "| hypervolume | EMOS | Control |" in ln)
    assert "⚠ unequal budgets: EMOS 737, Control 491 train steps |" in paired


def test_the_wall_clock_panels_are_flagged_when_their_runs_ran_under_different_loads():
    import pandas as pd

    from benchmarks.report import load_note

    def runs(loads):
        return pd.DataFrame({"env": "e", "budget": "steps1000", "label": ["A", "A", "B"],
                             "load_1min_mean": loads})

    assert load_note(runs([2.0, 2.4, 3.0]), "e", "steps1000") == ""  # 1.0 apart: not more than LOAD_SPREAD
    note = load_note(runs([2.0, 2.4, 3.5]), "e", "steps1000")
    assert "A 2.0-2.4; B 3.5" in note and "different machine loads" in note
    assert load_note(runs([2.0, float("nan"), float("nan")]), "e", "steps1000") == ""  # one recorded load
    assert load_note(runs([2.0, 2.4, 3.5]), "e", "steps2000") == ""  # another budget's runs
