"""The results store's manifest, ``benchmarks/experiments.toml``: which record folders make which experiment.

``python -m benchmarks report NAME`` and ``python -m benchmarks ablation NAME`` resolve ``NAME`` through it
(folder lists keep working). Each ``[experiments.NAME]`` has ``description``, ``folders`` (record folders,
relative to the repository root; a run in several: the last folder's) and optionally ``report`` (the
default ``--out`` of ``report``), ``ablation`` / ``figures`` (the defaults of ``ablation``) and ``headline``
(the headline budget of the primary comparisons, :mod:`benchmarks.family`), ``emos`` / ``control`` (the labels
of the default EMOS configuration of those runs and of its control, when not ``EMOS`` / ``MOPPO-indep``) and
``cross_budget`` (pairs of runs at two different budgets the report compares per seed, :mod:`benchmarks.crossbudget`:
a list of ``[A label, A budget, B label, B budget]``, e.g. ``["MORL/D", "steps200000", "EMOS", "steps1000000"]``
for the hypervolume ratio MORL/D at 200k steps / EMOS at 1M steps; budgets as the records tag them,
``steps<N>`` or ``min<N>``, the two different) and ``focus`` (the algorithms, ``--algos`` names, whose labels are
side A of the report's paired table; default ``["emos"]``, e.g. ``["emos", "moppo-indep"]`` to pair two
controls with each other too).
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MANIFEST = Path(__file__).resolve().parent / "experiments.toml"
KEYS = {"description", "folders", "report", "ablation", "figures", "headline", "emos", "control", "cross_budget",
        "focus"}
BUDGET = re.compile(r"(steps|min)[0-9]+(\.[0-9]+)?")  # a record's budget tag, as benchmarks.family orders them
CrossPair = tuple[str, str, str, str]  # (A label, A budget, B label, B budget)


@dataclass(frozen=True)
class Experiment:
    """One manifest entry (paths as written in the manifest, relative to the repository root)."""

    name: str
    description: str
    folders: tuple[str, ...]
    report: str | None = None
    ablation: str | None = None
    figures: str | None = None
    headline: str | None = None
    emos: str | None = None
    control: str | None = None
    cross_budget: tuple[CrossPair, ...] = ()
    focus: tuple[str, ...] = ("emos",)

    def paths(self) -> list[Path]:
        """The record folders: as written when run from the repository root, else under it."""
        return [_path(f) for f in self.folders]

    def check_records(self) -> None:
        """``ValueError`` naming the experiment and the folders when some have no records (yet)."""
        absent = [str(p) for p in self.paths() if not (p / "runs").is_dir() or not any((p / "runs").glob("*.json"))]
        if absent:
            raise ValueError(f"experiment {self.name} has no records in {', '.join(absent)} (benchmarks/"
                             f"experiments.toml): nothing to report yet; run its grid with --out into that folder")


def _path(p: str | None) -> Path | None:
    if p is None:
        return None
    return Path(p) if Path.cwd().resolve() == ROOT else ROOT / p


def parse_cross_budget(value, where: str) -> tuple[CrossPair, ...]:
    """The ``cross_budget`` entries of one experiment, validated: ``ValueError`` naming ``where`` (the manifest and
    experiment), the field, the bad entry and the allowed shape."""
    shape = ('cross_budget = [["A label", "A budget", "B label", "B budget"], ...], budgets steps<N> or min<N> '
             '(e.g. ["MORL/D", "steps200000", "EMOS", "steps1000000"])')
    if not isinstance(value, list):
        raise ValueError(f"{where}: cross_budget must be a list of pairs; allowed: {shape}")
    pairs = []
    for i, entry in enumerate(value):
        if not (isinstance(entry, list) and len(entry) == 4 and all(isinstance(x, str) and x for x in entry)):
            raise ValueError(f"{where}: cross_budget entry {i} {entry!r} is not a list of 4 non-empty strings; "
                             f"allowed: {shape}")
        bad = [b for b in (entry[1], entry[3]) if not BUDGET.fullmatch(b)]
        if bad:
            raise ValueError(f"{where}: cross_budget entry {i} {entry!r} has budget {bad[0]!r}; allowed: {shape}")
        if entry[1] == entry[3]:
            raise ValueError(f"{where}: cross_budget entry {i} {entry!r} pairs one budget ({entry[1]}): the report's "
                             f"paired table of that budget compares it already; allowed: two different budgets, "
                             f"{shape}")
        pairs.append(tuple(entry))
    return tuple(pairs)


def parse_focus(value, where: str) -> tuple[str, ...]:
    """The ``focus`` algorithms of one experiment, validated against the registered ``--algos`` names:
    ``ValueError`` naming ``where``, the field and the allowed values."""
    from benchmarks.registry import algorithm_names

    names = algorithm_names()
    if not (isinstance(value, list) and value and all(isinstance(x, str) for x in value)):
        raise ValueError(f"{where}: focus must be a non-empty list of algorithm names (e.g. [\"emos\", "
                         f"\"moppo-indep\"]); allowed names: {', '.join(names)}")
    bad = [x for x in value if x not in names]
    if bad:
        raise ValueError(f"{where}: focus names unknown algorithm(s) {bad}; allowed names: {', '.join(names)}")
    return tuple(dict.fromkeys(value))


def load_manifest(path: str | Path | None = None) -> dict[str, Experiment]:
    """Every experiment of the manifest, by name; ``ValueError`` naming the entry and key on a bad one."""
    path = Path(path) if path is not None else MANIFEST
    data = tomllib.loads(path.read_text()).get("experiments", {})
    out = {}
    for name, entry in data.items():
        unknown = sorted(set(entry) - KEYS)
        if unknown:
            raise ValueError(f"{path}: experiment {name} has unknown key(s) {unknown}; allowed: {sorted(KEYS)}")
        folders = entry.get("folders")
        if not folders or not all(isinstance(f, str) for f in folders):
            raise ValueError(f"{path}: experiment {name} needs folders = [\"benchmarks/results-...\", ...]")
        out[name] = Experiment(name, entry.get("description", ""), tuple(folders), entry.get("report"),
                               entry.get("ablation"), entry.get("figures"), entry.get("headline"), entry.get("emos"),
                               entry.get("control"),
                               parse_cross_budget(entry.get("cross_budget", []), f"{path}: experiment {name}"),
                               parse_focus(entry.get("focus", ["emos"]), f"{path}: experiment {name}"))
    return out


def resolve(args: list[str], manifest: str | Path | None = None) -> tuple[list[Path], Experiment | None]:
    """Record folders of ``args``: one experiment name of the manifest, or folders (kept as given).

    ``ValueError`` when a single argument is neither a folder nor an experiment (naming the experiments), or
    when the experiment has no records yet."""
    if len(args) == 1 and not Path(args[0]).is_dir():
        experiments = load_manifest(manifest)
        if args[0] not in experiments:
            raise ValueError(f"{args[0]} is not a results folder (no such folder) nor an experiment of "
                             f"benchmarks/experiments.toml (experiments: {', '.join(sorted(experiments))})")
        exp = experiments[args[0]]
        exp.check_records()
        return exp.paths(), exp
    return [Path(a) for a in args], None


def default_out(exp: Experiment | None, key: str) -> Path | None:
    """The experiment's default output path for ``key`` ("report", "ablation" or "figures"), or None."""
    return _path(getattr(exp, key)) if exp is not None else None
