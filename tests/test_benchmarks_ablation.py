"""The ablation report's paired comparisons: what is paired and how it is compared."""

import pytest

from benchmarks.ablation import paired
from benchmarks.stats import compare


def test_hypervolume_is_a_ratio_on_the_shared_seeds():
    out = paired({0: 120.0, 1: 140.0, 2: 130.0, 7: 1.0}, {0: 100.0, 1: 100.0, 2: 110.0}, "hypervolume")
    p = compare("hypervolume", [120.0, 140.0, 130.0], [100.0, 100.0, 110.0])
    assert p.kind == "ratio" and out.startswith(f"{p.estimate:.2f} [{p.low:.2f}, {p.high:.2f}]")
    assert "n=3" in out and "s7" not in out and "s2: 130.0 / 110.0" in out


def test_eum_is_a_difference_and_crossing_zero_is_not_established():
    out = paired({0: 5.0, 1: -3.0, 2: 1.0}, {0: 1.0, 1: 2.0, 2: 0.0}, "eum")
    assert out.startswith("0.00 [") and "not established" in out and "s1: -3.0 - 2.0" in out
    assert paired({3: 1.0}, {4: 1.0}, "eum") == "no paired seeds"


def test_clear_gain_is_reported_higher():
    out = paired({0: 130.0, 1: 131.0, 2: 129.0}, {0: 100.0, 1: 100.5, 2: 99.5}, "hypervolume")
    assert " higher " in out and out.startswith("1.30")


def _record(label, summary):
    final = {"hypervolume": 1.0, "eum": 1.0, "cardinality": 1}
    return {"task": {"label": label, "env": {"env_id": "e"}, "seed": 0}, "final": {"frozen-obs": final},
            "algo_summary": summary}


def test_children_kept_share_per_run():
    from benchmarks.ablation import _run_rows

    rows = _run_rows([_record("EMOS[hv-acceptance]", {"children": 4, "children_accepted_share": 0.25}),
                      _record("EMOS", {"children": 4}),  # a record from before child_acceptance: every child kept
                      _record("MOPPO-indep", {"children": 0})])
    assert [r["kept"] for r in rows] == [0.25, 1.0, None]


def _run(label, seed, hv, eum=1.0):
    return {"label": label, "env": "e", "seed": seed, "hv": hv, "eum": eum, "card": 1, "range": None,
            "dominated": None, "kept": None, "train_steps": 1, "eval_steps": 1, "sps": 1.0, "versions": {}}


def test_the_thesis_configuration_is_paired_with_the_control_trained_as_it_trains():
    from benchmarks.ablation import env_section

    rows = [_run(lab, s, hv) for lab, hvs in {"EMOS": (100.0, 110.0, 90.0), "EMOS[thesis]": (120.0, 130.0, 125.0),
                                               "EMOS[keep-front]": (90.0, 95.0, 80.0),
                                               "MOPPO-indep": (100.0, 100.0, 100.0),
                                               "MOPPO-indep[thesis-training]": (60.0, 65.0, 50.0)}.items()
            for s, hv in enumerate(hvs)]
    md = env_section(rows, "e", ["EMOS", "EMOS[thesis]", "MOPPO-indep"])
    same = md.split("Paired with the control trained the same way")[1]
    expected = paired({0: 120.0, 1: 130.0, 2: 125.0}, {0: 60.0, 1: 65.0, 2: 50.0}, "hypervolume")
    assert f"| EMOS[thesis] / MOPPO-indep[thesis-training] | {expected} |" in same
    # the control's variant is a control: paired with MOPPO-indep, not with the EMOS configurations
    with_default = md.split("Paired with EMOS on the same seeds")[1].split("Paired with")[0]
    with_control = md.split("Paired with MOPPO-indep on the same seeds")[1].split("Paired with")[0]
    assert "| MOPPO-indep[thesis-training] |" in with_control and "| EMOS[keep-front] |" in with_default
    assert "MOPPO-indep" not in with_default.split("|---|---|---|")[1]


def test_population_hypervolume_and_candidates_per_run():
    from benchmarks.ablation import _run_rows, env_section

    rec = _record("EMOS", {"population": [[0.0, 0.0], [-50.0, 50.0], [-60.0, -10.0]]})  # the last is dominated
    rec["task"]["env"]["ref_point"] = [-100.0, -100.0]
    rec["evaluations"] = [{"final": False, "protocol": "frozen-obs", "num_candidates": 3},
                          {"final": True, "protocol": "frozen-obs", "num_candidates": 7}]
    (row,) = _run_rows([rec])
    # by hand: boxes 100 x 100 (0, 0) and 50 x 150 (-50, 50), overlapping in 50 x 100
    assert row["pop_hv"] == pytest.approx(10000 + 7500 - 5000)
    assert row["candidates"] == 7
    rows = [dict(_run(lab, s, 1.0), pop_hv=v) for lab, vals in {"EMOS": (100.0, 200.0), "MOPPO-indep": (50.0, 50.0)}.items()
            for s, v in enumerate(vals)]
    md = env_section(rows, "e", ["EMOS", "MOPPO-indep"])
    assert f"| EMOS | {paired({0: 1.0, 1: 1.0}, {0: 1.0, 1: 1.0}, 'hypervolume')} |" in md
    assert paired({0: 100.0, 1: 200.0}, {0: 50.0, 1: 50.0}, "hypervolume") in md  # population HV ratio 3.00


def test_equal_total_steps_reads_both_runs_at_the_smaller_total():
    from benchmarks.ablation import _run_rows, env_section, hv_at_total

    rec = _record("EMOS", {})
    rec["evaluations"] = [  # out of order, and one row of another protocol that must be ignored
        {"protocol": "frozen-obs", "train_steps": 200, "eval_steps": 100, "hypervolume": 30.0},
        {"protocol": "frozen-obs", "train_steps": 90, "eval_steps": 10, "hypervolume": 10.0},
        {"protocol": "raw-obs", "train_steps": 150, "eval_steps": 0, "hypervolume": 99.0}]
    (row,) = _run_rows([rec])
    assert row["total_curve"] == ([100.0, 300.0], [10.0, 30.0])
    # by hand: 200 total steps lie halfway between 100 (HV 10) and 300 (HV 30)
    assert hv_at_total(row["total_curve"], 200.0) == pytest.approx(20.0)
    assert hv_at_total(row["total_curve"], 99.0) is None and hv_at_total(row["total_curve"], 301.0) is None
    # EMOS took 300 steps per seed (HV 10 at 100, 30 at 300), the control 200 (HV 5 at 50, then 40 or 44):
    # both are read at 200, EMOS at 20 on its curve, the control at its end
    rows = [dict(_run("EMOS", s, 30.0), total_curve=([100.0, 300.0], [10.0, 30.0])) for s in (0, 1)]
    rows += [dict(_run("MOPPO-indep", s, hv), total_curve=([50.0, 200.0], [5.0, hv])) for s, hv in ((0, 40.0), (1, 44.0))]
    md = env_section(rows, "e", ["EMOS", "MOPPO-indep"])
    expected = paired({0: 20.0, 1: 20.0}, {0: 40.0, 1: 44.0}, "hypervolume")
    assert expected.startswith("0.48") and f" | {expected} |" in md


def test_a_pairing_across_library_versions_is_marked():
    from benchmarks.ablation import env_section

    old, new = {"mujoco": "4.0.1", "torch": "2.13.0", "wandb": "0.29"}, {"mujoco": "4.1.0", "torch": "2.13.0", "wandb": "0.31"}
    rows = [dict(_run("EMOS", s, 100.0 + s), versions=new) for s in (0, 1)]
    rows += [dict(_run("MOPPO-indep", s, 90.0), versions=old if s == 1 else new) for s in (0, 1)]
    rows += [dict(_run("EMOS[thesis]", s, 80.0), versions=new) for s in (0, 1)]
    md = env_section(rows, "e", ["EMOS", "MOPPO-indep"])
    with_control = md.split("Paired with MOPPO-indep on the same seeds")[1].split("Paired with")[0]
    assert "| EMOS (versions differ: mujoco 4.1.0 / 4.0.1) |" in with_control  # seed 1's control: older simulator
    assert "| EMOS | " in md.split("Paired with EMOS[thesis] on the same seeds")[1]  # same versions: no mark
    assert "torch" not in md and "wandb" not in md  # equal, or not a package that changes the numbers


def test_the_primary_family_pairs_only_runs_on_the_same_library_versions():
    from benchmarks.ablation import primary_section

    old, new = {"mujoco": "4.0.1"}, {"mujoco": "4.1.0"}
    rows = [dict(_run("EMOS", s, hv), versions=new) for s, hv in enumerate((120.0, 130.0, 125.0))]
    rows += [dict(_run("MOPPO-indep", s, hv), versions=old if s == 2 else new) for s, hv in enumerate((100.0, 101.0, 99.0))]
    md = primary_section(rows)
    line = next(line for line in md.splitlines() if line.startswith("| e |"))
    # seed 2's control ran on another MuJoCo: the ratio is (120 + 130) / (100 + 101) = 1.24 on seeds 0, 1 only
    assert line.startswith("| e | 0, 1 | 1.24 |")
    assert "Not in the family, the runs of a pair being on different library versions: e seed 2 (mujoco 4.1.0 / 4.0.1)" in md
    only_mixed = [dict(r, versions=old) if r["label"] == "MOPPO-indep" else r for r in rows]
    assert primary_section(only_mixed).startswith("No primary comparison on this page")


def test_the_page_states_its_primary_family_with_holm_and_marks_weak_verdicts():
    from benchmarks.ablation import primary_section
    from benchmarks.stats import holm

    rows = ([_run("EMOS", s, hv) for s, hv in enumerate((101.5, 103.4, 99.6))]
            + [_run("MOPPO-indep", s, hv) for s, hv in enumerate((100.0, 102.0, 98.0))]
            + [_run("EMOS[thesis]", s, 200.0) for s in range(3)])
    other = [dict(r, env="f", hv=r["hv"] * (1.0 if r["label"] != "EMOS" else 1.3 + 0.1 * r["seed"])) for r in rows]
    md = primary_section(rows + other)
    p_e = compare("hypervolume", [101.5, 103.4, 99.6], [100.0, 102.0, 98.0])
    p_f = compare("hypervolume", [131.95, 144.76, 149.4], [100.0, 102.0, 98.0])
    adjusted, rejected = holm([p_e.p, p_f.p])
    line_e = next(line for line in md.splitlines() if line.startswith("| e |"))
    assert f"| {p_e.p:.4f} | {adjusted[0]:.4f} |" in line_e
    assert line_e.endswith("EMOS higher (weak) |") == (rejected[0] and p_e.weak)
    assert p_e.weak and rejected[0]  # lower bound 1.012, Holm p about 0.003
    assert "Holm-corrected over these 2" in md and "**Every other pairing on this page is exploratory**" in md
    assert "EMOS[thesis]" not in md  # only the default against the control
    assert "(weak)" in paired({0: 101.5, 1: 103.4, 2: 99.6}, {0: 100.0, 1: 102.0, 2: 98.0}, "hypervolume")
