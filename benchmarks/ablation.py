"""Ablation report of EMOS configurations against the independent-MOPPO control, paired per seed.

``python -m benchmarks ablation DIR --out docs/ablation.md`` reads the finished runs of a results
folder of ``python -m benchmarks run`` (one budget), and writes per env: a table of every
configuration (final hypervolume, EUM, cardinality, the number of candidate policies the final front was
taken from, the hypervolume of the final population alone, the final population's range per objective,
the share of children dominated by a parent and of children kept, train and evaluation steps,
steps/s; mean with a 95% Student-t interval and the per-seed values), paired comparisons with the control on the same
seeds (ratio of mean hypervolumes with Fieller's interval, EUM difference with a t interval; "not
established" where the interval includes 1 or 0; the hypervolume ratio also at equal total env steps, training
plus the algorithm's own evaluations), and curves over steps with the thesis's curves.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.config import load_toml
from benchmarks.protocol import front_metrics
from benchmarks.provenance import version_differences
from benchmarks.report import THESIS_DIR, _load, plot_curves, versions_note
from benchmarks.stats import compare
from benchmarks.store import atomic_write_text
from benchmarks.tables import mean_ci

CONTROL = "MOPPO-indep"
THESIS = "EMOS[thesis]"
DEFAULT = "EMOS"  # the default configuration; its variants (EMOS[NAME]) are also paired with it
# EMOS configurations paired also with the control trained as they train (same normalizers and start states)
SAME_TRAINING = {THESIS: "MOPPO-indep[thesis-training]", "EMOS[shared-norm]": "MOPPO-indep[shared-training]",
                 "EMOS[member-norm]": "MOPPO-indep[member-training]",
                 "EMOS[eval-budget]": "MOPPO-indep[eval-budget-training]",
                 "EMOS[eval-budget-2ep]": "MOPPO-indep[eval-budget-2ep-training]",
                 "EMOS[eval-budget-member]": "MOPPO-indep[eval-budget-member-training]",
                 "EMOS[lean-eval-charged]": "MOPPO-indep[eval-budget-training]",
                 "EMOS[lean-eval-3ep-charged]": "MOPPO-indep[lean-eval-3ep-charged]"}
PROTOCOL = "frozen-obs"


def _run_rows(records: list[dict]) -> list[dict]:
    rows = []
    for r in records:
        final = r.get("final", {}).get(PROTOCOL)
        if final is None:
            continue
        s = r.get("algo_summary", {})
        rows.append({"label": r["task"]["label"], "env": r["task"]["env"]["env_id"], "seed": int(r["task"]["seed"]),
                     "hv": final["hypervolume"], "eum": final["eum"], "card": final["cardinality"],
                     "candidates": _final_candidates(r), "pop_hv": _population_hv(r),
                     "range": s.get("population_range"), "dominated": s.get("children_dominated_share"),
                     # records before child_acceptance existed kept every child
                     "kept": s.get("children_accepted_share", 1.0 if s.get("children") else None),
                     "children": s.get("children"), "train_steps": r.get("train_steps"),
                     "eval_steps": r.get("eval_steps", s.get("eval_steps")), "sps": r.get("steps_per_second"),
                     "train_seconds": r.get("train_seconds"), "code": (r.get("code") or {}).get("tag"),
                     "total_curve": _total_curve(r), "versions": r.get("versions") or {}})
    return rows


def _total_curve(r: dict) -> tuple[list[float], list[float]]:
    """(training + the algorithm's own evaluation env steps, hypervolume) at each recorded evaluation of the
    protocol, in step order: the run's hypervolume against every env step it took."""
    rows = sorted((e for e in r.get("evaluations", []) if e.get("protocol") == PROTOCOL
                   and e.get("train_steps") is not None and e.get("eval_steps") is not None),
                  key=lambda e: e["train_steps"])
    return [float(e["train_steps"] + e["eval_steps"]) for e in rows], [float(e["hypervolume"]) for e in rows]


def hv_at_total(curve: tuple[list[float], list[float]], x: float) -> float | None:
    """Hypervolume at ``x`` total env steps, linearly interpolated between the two recorded evaluations around
    it; None outside the recorded range."""
    steps, hv = curve
    if not steps or x < steps[0] or x > steps[-1]:
        return None
    return float(np.interp(x, steps, hv))


def at_equal_total(a: dict[int, dict], b: dict[int, dict]) -> tuple[dict[int, float], dict[int, float]]:
    """Per shared seed, both runs' hypervolume at the smaller of their two final totals (training + evaluation
    env steps): the run that took fewer env steps is read at its end, the other one earlier on its curve."""
    va, vb = {}, {}
    for s in sorted(set(a) & set(b)):
        ca, cb = a[s].get("total_curve") or ([], []), b[s].get("total_curve") or ([], [])
        if not ca[0] or not cb[0]:
            continue
        x = min(ca[0][-1], cb[0][-1])
        ha, hb = hv_at_total(ca, x), hv_at_total(cb, x)
        if ha is not None and hb is not None:
            va[s], vb[s] = ha, hb
    return va, vb


def _final_candidates(r: dict) -> int | None:
    """Number of candidate policies the recorded final front was taken from (archive and population)."""
    rows = [e for e in r.get("evaluations", []) if e.get("final") and e.get("protocol") == PROTOCOL]
    return int(rows[-1]["num_candidates"]) if rows and rows[-1].get("num_candidates") is not None else None


def _population_hv(r: dict) -> float | None:
    """Hypervolume (the env's reference point) of the final population alone, on the algorithm's own last
    evaluation of each member (``algo_summary["population"]``): what training left, without the archive."""
    pop = (r.get("algo_summary") or {}).get("population")
    ref = r["task"]["env"].get("ref_point")
    if not pop or ref is None:
        return None
    return front_metrics(np.asarray(pop, dtype=float), ref, 2)["hypervolume"]


def _cell(values: list, digits: int) -> str:
    vals = [v for v in values if v is not None and np.isfinite(v)]
    if not vals:
        return "n/a"
    mean, half, n = mean_ci(vals)
    seeds = ", ".join(f"{v:.{digits}f}" for v in values if v is not None)
    ci = f" ± {half:.{digits}f}" if np.isfinite(half) else ""
    return f"{mean:.{digits}f}{ci} ({seeds})"


def paired(values: dict[int, float], control: dict[int, float], metric: str) -> str:
    """Paired comparison on the seeds both have (:func:`benchmarks.stats.compare`: Fieller ratio of means
    for the hypervolume, mean difference with a t interval otherwise), with the per-seed values."""
    seeds = sorted(set(values) & set(control))
    if not seeds:
        return "no paired seeds"
    p = compare(metric, [values[s] for s in seeds], [control[s] for s in seeds])
    op = "/" if p.kind == "ratio" else "-"
    per = ", ".join(f"s{s}: {values[s]:.1f} {op} {control[s]:.1f}" for s in seeds)
    verdict = {"A higher": "higher", "B higher": "lower"}.get(p.verdict, p.verdict) + (" (weak)" if p.weak else "")
    interval = f" [{p.low:.2f}, {p.high:.2f}]" if np.isfinite(p.low) and np.isfinite(p.high) else " [unbounded]"
    return f"{p.estimate:.2f}{interval} {verdict} (n={p.n}; {per})"


def env_section(rows: list[dict], env: str, order: list[str]) -> str:
    """Markdown tables of one env: per configuration, then paired against the control."""
    g = [r for r in rows if r["env"] == env]
    labels = [lab for lab in order if any(r["label"] == lab for r in g)]
    labels += sorted({r["label"] for r in g} - set(labels))
    out = [f"### {env}", "",
           "| configuration | seeds | HV | EUM | cardinality | candidates | population HV | population range obj 1 | "
           "population range obj 2 | children dominated by a parent | children kept | train steps | eval steps | "
           "steps/s |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for lab in labels:
        rs = sorted((r for r in g if r["label"] == lab), key=lambda r: r["seed"])
        rng = [r["range"] or [np.nan, np.nan] for r in rs]
        out.append(" | ".join([
            f"| {lab}", ", ".join(str(r["seed"]) for r in rs), _cell([r["hv"] for r in rs], 0),
            _cell([r["eum"] for r in rs], 1), _cell([r["card"] for r in rs], 1),
            _cell([r.get("candidates") for r in rs], 1), _cell([r.get("pop_hv") for r in rs], 0),
            _cell([x[0] for x in rng], 1), _cell([x[1] for x in rng], 1),
            _cell([r["dominated"] for r in rs], 2), _cell([r["kept"] for r in rs], 2), _cell([r["train_steps"] for r in rs], 0),
            _cell([r["eval_steps"] for r in rs], 0), _cell([r["sps"] for r in rs], 0)]) + " |")
    for ref in (CONTROL, THESIS, DEFAULT):
        base = {r["seed"]: r for r in g if r["label"] == ref}
        if not base or (ref == DEFAULT and not [lab for lab in labels if lab.startswith("EMOS[") and lab != THESIS]):
            continue
        out += ["", f"Paired with {ref} on the same seeds: ratio of mean hypervolumes with Fieller's 95% interval, "
                    "mean EUM difference with a 95% t interval; \"not established\" where the interval includes 1 "
                    "(ratio) or 0 (difference); the same ratio for the final population's hypervolume, and the "
                    "hypervolume ratio at equal total env steps (training + the algorithm's own evaluations: both "
                    "runs read at the smaller of their two totals, linearly interpolated between evaluations).", "",
                f"| configuration | HV / {ref} HV | EUM - {ref} EUM | population HV / {ref} population HV | "
                f"HV / {ref} HV at equal total steps |",
                "|---|---|---|---|---|"]
        for lab in labels:
            controls = lab == CONTROL or lab.startswith(CONTROL + "[")
            if lab == ref or (ref != CONTROL and controls) or (ref == DEFAULT and lab == THESIS):
                continue
            out.append(_paired_row(lab, g, base))
    pairs = [(e, c) for e, c in SAME_TRAINING.items() if e in labels and c in labels]
    if pairs:
        out += ["", "Paired with the control trained the same way (same normalizers and start states, no selection, "
                    "no evolution), on the same seeds:", "",
                "| configuration / control | HV ratio | EUM difference | population HV ratio | "
                "HV ratio at equal total steps |", "|---|---|---|---|---|"]
        for emos_label, control_label in pairs:
            base = {r["seed"]: r for r in g if r["label"] == control_label}
            out.append(_paired_row(emos_label, g, base, f"{emos_label} / {control_label}"))
    return "\n".join(out)


def _paired_row(label: str, rows: list[dict], base: dict[int, dict], name: str | None = None) -> str:
    rs = {r["seed"]: r for r in rows if r["label"] == label}
    hv = paired({s: r["hv"] for s, r in rs.items()}, {s: r["hv"] for s, r in base.items()}, "hypervolume")
    eum = paired({s: r["eum"] for s, r in rs.items()}, {s: r["eum"] for s, r in base.items()}, "eum")
    pop = paired(*({s: r["pop_hv"] for s, r in d.items() if r.get("pop_hv") is not None} for d in (rs, base)),
                 "hypervolume")
    total = paired(*at_equal_total(rs, base), "hypervolume")
    mixed = sorted({d for s in rs.keys() & base.keys() for d in version_differences(rs[s]["versions"], base[s]["versions"])})
    note = f" (versions differ: {', '.join(mixed)})" if mixed else ""
    return f"| {name or label}{note} | {hv} | {eum} | {pop} | {total} |"


def primary_section(rows: list[dict], emos: str | None = None, control: str | None = None) -> str:
    """The page's family of primary comparisons (:mod:`benchmarks.family`): the default EMOS against the control,
    hypervolume per env (each run's final front as recorded: archive rule (b) every kept policy), Holm-corrected
    over the envs; every other pairing of the page is exploratory. ``emos`` / ``control``: the labels of the
    default configuration of these runs and of its control (default ``EMOS`` / ``MOPPO-indep``)."""
    from benchmarks.family import ALPHA, EMOS_LABEL
    from benchmarks.stats import holm

    emos, control = emos or EMOS_LABEL, control or CONTROL

    tests, skipped = [], []
    for env in sorted({r["env"] for r in rows}):
        a, b = ({r["seed"]: r for r in rows if r["env"] == env and r["label"] == lab} for lab in (emos, control))
        # a pair across library releases is no primary comparison: the env itself may differ between them
        mixed = {s: version_differences(a[s].get("versions") or {}, b[s].get("versions") or {})
                 for s in set(a) & set(b)}
        seeds = sorted(s for s, d in mixed.items() if not d)
        skipped += [f"{env} seed {s} ({', '.join(d)})" for s, d in sorted(mixed.items()) if d]
        if seeds:
            tests.append((env, seeds, compare("hypervolume", [a[s]["hv"] for s in seeds],
                                              [b[s]["hv"] for s in seeds])))
    note = (f" Not in the family, the runs of a pair being on different library versions: {'; '.join(skipped)}."
            if skipped else "")
    if not tests:
        return (f"No primary comparison on this page ({emos} and {control} share no env and seed on the same "
                f"library versions): every pairing below is exploratory (no correction for multiple comparisons)."
                + note)
    adjusted, rejected = holm([p.p for _, _, p in tests], ALPHA)
    out = [f"Primary comparisons: {emos} against {control}, hypervolume (final front as recorded: archive and "
           f"population) per env, Holm-corrected over these {len(tests)} (alpha {ALPHA}; p: paired t-test on the "
           "per-seed differences; established when Holm rejects and Fieller's interval agrees; 'weak': the bound "
           "nearest 1 within 2% of 1). **Every other pairing on this page is exploratory** (uncorrected)." + note, "",
           "| env | seeds | HV ratio | 95% interval | p | Holm p | verdict |", "|---|---|---|---|---|---|---|"]
    for (env, seeds, p), adj, rej in zip(tests, adjusted, rejected):
        verdict = p.verdict if rej else "not established"
        verdict = {"A higher": f"{emos} higher", "B higher": f"{control} higher"}.get(verdict, verdict)
        weak = " (weak)" if rej and p.weak else ""
        interval = f"[{p.low:.2f}, {p.high:.2f}]" if np.isfinite(p.low) and np.isfinite(p.high) else "[unbounded]"
        pv = "n/a" if not np.isfinite(p.p) else f"{p.p:.4f}"
        av = "n/a" if not np.isfinite(adj) else f"{adj:.4f}"
        out.append(f"| {env} | {', '.join(map(str, seeds))} | {p.estimate:.2f} | {interval} | {pv} | {av} | "
                   f"{verdict}{weak} |")
    return "\n".join(out)


def build_ablation(dirs: str | Path | list, out: str | Path, figures: str | Path | None = None,
                   thesis_dir: str | Path | None = None, order: list[str] | None = None, emos: str | None = None,
                   control: str | None = None) -> Path:
    """Write the ablation tables (markdown, to ``out``) and curve figures (PNG, to ``figures``) of results folders."""
    dirs = [dirs] if isinstance(dirs, (str, Path)) else list(dirs)
    out = Path(out)
    figures = Path(figures) if figures is not None else out.parent / "figures"
    thesis = Path(thesis_dir) if thesis_dir is not None else THESIS_DIR
    records, ev, _ = _load([Path(d) for d in dirs])  # a run in several folders: the last one's
    rows = _run_rows(records)
    order = order or ["EMOS", "EMOS[thesis]", CONTROL]
    env_cfg = load_toml("envs").get("envs", {})
    parts = [versions_note(records).rstrip(), primary_section(rows, emos, control)]
    for env in sorted({r["env"] for r in rows}):
        budgets = sorted(set(ev[ev["env"] == env]["budget"]))
        figs = []
        for budget in budgets:
            path = figures / f"ablation-curves_{env}_{budget}.png"
            plot_curves(ev, env, budget, path, thesis if thesis.exists() else None,
                        env_cfg.get(env, {}).get("thesis_curves"))
            figs.append(f"![curves {env} {budget}]({path.relative_to(out.parent) if path.is_relative_to(out.parent) else path})")
        parts.append(env_section(rows, env, order) + "\n\n" + "\n".join(figs))
    atomic_write_text(out, "\n\n".join(parts) + "\n")
    return out
