"""Search spaces of ``python -m benchmarks tune``: a TOML file of EMOS parameters, parsed and checked.

Each ``[params.NAME]`` table is one parameter of EMOS (a constructor argument or an
:class:`emos_plugin.config.EMOSConfig` field, the keys ``--set emos.NAME=...`` accepts), or a field of
its learner as ``learner.FIELD`` (:class:`emos_plugin.learner.LearnerConfig`; network widths as strings
of comma-separated integers, e.g. ``"256,256"``)::

    [params.recombination_rate]
    type = "float"          # "float", "int" or "categorical"
    low = 0.0
    high = 1.0
    log = false             # optional (float/int)
    step = 1                # optional (int)
    grid = [0.5, 0.8]       # values of --sampler grid (categorical: its choices)

    [params.update_strategy]
    type = "categorical"
    choices = ["worst", "best"]
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from benchmarks.config import CONFIG_DIR

DEFAULT_SPACE = CONFIG_DIR / "tune_space.toml"
LEARNER_SPACE = CONFIG_DIR / "tune_space_learner.toml"  # the learner, tuned on the control moppo-indep
TYPES = ("float", "int", "categorical")
_KEYS = {"float": {"type", "low", "high", "log", "grid"}, "int": {"type", "low", "high", "log", "step", "grid"},
         "categorical": {"type", "choices"}}


@dataclass(frozen=True)
class Param:
    """One tuned parameter."""

    name: str
    type: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: int = 1
    choices: tuple = ()
    grid: tuple = ()

    def suggest(self, trial) -> Any:
        """The trial's value (Optuna's ``suggest_*``)."""
        if self.type == "float":
            return trial.suggest_float(self.name, self.low, self.high, log=self.log)
        if self.type == "int":
            return trial.suggest_int(self.name, int(self.low), int(self.high), log=self.log, step=self.step)
        return trial.suggest_categorical(self.name, list(self.choices))

    def check(self, value: Any, where: str) -> None:
        """``ValueError`` naming the parameter when ``value`` is not one this parameter can take."""
        if self.type == "categorical":
            if not any(value == c and isinstance(value, bool) == isinstance(c, bool) for c in self.choices):
                raise ValueError(f"{where}: {self.name} = {value!r} is not one of its choices {list(self.choices)}")
            return
        _number(where, self.name, value, integer=self.type == "int")
        if not self.low <= value <= self.high:
            raise ValueError(f"{where}: {self.name} = {value!r} lies outside [low, high] = [{self.low}, {self.high}]")

    def grid_values(self) -> list:
        """Values of ``--sampler grid``."""
        return list(self.choices) if self.type == "categorical" else list(self.grid)


def _number(where: str, key: str, value: Any, integer: bool = False) -> float:
    ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok:
        raise ValueError(f"{where}: {key} must be {'an integer' if integer else 'a number'}; got {value!r}")
    return value


def parse_param(name: str, table: Any, allowed: set[str], where: str) -> Param:
    """One ``[params.NAME]`` table -> :class:`Param`; ``ValueError`` naming the parameter and the problem."""
    where = f"{where}: parameter {name!r}"
    if name.startswith("learner.") and "learner" in allowed:
        from emos_plugin.learner import LearnerConfig

        fields = sorted(f.name for f in dataclasses.fields(LearnerConfig))
        if name.split(".", 1)[1] not in fields:
            raise ValueError(f"{where} is not a learner field; allowed: {', '.join(fields)}")
    elif name not in allowed:
        raise ValueError(f"{where} is not an EMOS parameter; allowed: {', '.join(sorted(allowed))}")
    if not isinstance(table, dict):
        raise ValueError(f"{where} must be a table ([params.{name}]) with a type")
    kind = table.get("type")
    if kind not in TYPES:
        raise ValueError(f"{where}: type must be one of {list(TYPES)}; got {kind!r}")
    unknown = sorted(set(table) - _KEYS[kind])
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown} for type {kind!r}; allowed: {sorted(_KEYS[kind])}")
    if kind == "categorical":
        choices = table.get("choices")
        if not isinstance(choices, list) or not choices:
            raise ValueError(f"{where}: choices must be a non-empty list")
        if len({json.dumps(c) for c in choices}) != len(choices):
            raise ValueError(f"{where}: choices repeat a value: {choices}")
        if any(not isinstance(c, (bool, int, float, str)) for c in choices):
            raise ValueError(f"{where}: choices must be booleans, numbers or strings; got {choices}")
        return Param(name, kind, choices=tuple(choices))
    for key in ("low", "high"):
        if key not in table:
            raise ValueError(f"{where}: {kind} needs {key}")
    integer = kind == "int"
    low, high = (_number(where, k, table[k], integer) for k in ("low", "high"))
    if low >= high:
        raise ValueError(f"{where}: low must be < high; got low={low!r}, high={high!r}")
    log = table.get("log", False)
    if not isinstance(log, bool):
        raise ValueError(f"{where}: log must be true or false; got {log!r}")
    if log and low <= 0:
        raise ValueError(f"{where}: log scale needs low > 0; got low={low!r}")
    step = _number(where, "step", table.get("step", 1), integer=True)
    if step < 1 or (log and step != 1):
        raise ValueError(f"{where}: step must be an integer >= 1 (and 1 with log); got {step!r}")
    grid = table.get("grid", [])
    if not isinstance(grid, list):
        raise ValueError(f"{where}: grid must be a list of values; got {grid!r}")
    for value in grid:
        _number(where, "every grid value", value, integer)
        if not low <= value <= high:
            raise ValueError(f"{where}: grid value {value!r} lies outside [low, high] = [{low}, {high}]")
    return Param(name, kind, low=low, high=high, log=log, step=step, grid=tuple(grid))


def _read_toml(path: Path, where: str) -> dict:
    """A TOML file's tables; ``ValueError`` starting with ``where`` when it is missing or unreadable."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ValueError(f"{where}: no such file") from None
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"{where}: not a readable TOML file ({err})") from None


def load_space(path: str | Path | None = None, algo: str = "emos") -> list[Param]:
    """The parameters of a search-space file (default ``configs/tune_space.toml``), checked against
    the keys ``--set ALGO.KEY`` accepts; ``ValueError`` with one line naming the file and parameter."""
    from benchmarks.config import allowed_keys

    path = Path(path) if path is not None else DEFAULT_SPACE
    where = f"--space {path}"
    data = _read_toml(path, where)
    unknown = sorted(set(data) - {"params"})
    if unknown:
        raise ValueError(f"{where}: unknown top-level key(s) {unknown}; parameters go in [params.NAME] tables")
    tables = data.get("params")
    if not isinstance(tables, dict) or not tables:
        raise ValueError(f"{where}: no parameters (add [params.NAME] tables)")
    allowed = allowed_keys(algo)["params"]
    return [parse_param(name, table, allowed, where) for name, table in tables.items()]


def load_start_points(path: str | Path, space: list[Param]) -> list[dict]:
    """The ``[[trial]]`` tables of a start-point file (``tune --enqueue``): each a full point of ``space``
    (every parameter, each a value it can take), tried first; ``ValueError`` naming the file, point and parameter."""
    path = Path(path)
    where = f"--enqueue {path}"
    data = _read_toml(path, where)
    unknown = sorted(set(data) - {"trial"})
    points = data.get("trial")
    if unknown or not isinstance(points, list) or not points:
        raise ValueError(f"{where}: expected [[trial]] tables only (one per start point); got keys {sorted(data)}")
    names = {p.name for p in space}
    out = []
    for i, point in enumerate(points):
        at = f"{where}: trial {i + 1}"
        extra, missing = sorted(set(point) - names), sorted(names - set(point))
        if extra or missing:
            raise ValueError(f"{at}: not a point of the search space ({'unknown ' + str(extra) if extra else ''}"
                             f"{'; ' if extra and missing else ''}{'missing ' + str(missing) if missing else ''})")
        for param in space:
            param.check(point[param.name], at)
        out.append({p.name: point[p.name] for p in space})
    return out


WIDTH_FIELDS = ("actor_hidden", "critic_hidden")


def nest_params(params: dict, base: dict | None = None) -> dict:
    """A trial's values as constructor arguments: ``learner.FIELD`` values go into the ``learner`` table
    (over ``base``'s; a base's learner name becomes its full table), widths given as ``"256,256"`` become lists."""
    out = dict(base or {})
    learner = out.get("learner") or {}
    if isinstance(learner, str):  # a learner name: all its fields, so the trial's values go on top of that learner
        from emos_plugin.learner import learner_for

        learner = json.loads(json.dumps(learner_for("", learner).to_dict()))
    learner = dict(learner)
    for name, value in params.items():
        if not name.startswith("learner."):
            out[name] = value
            continue
        field = name.split(".", 1)[1]
        if field in WIDTH_FIELDS and isinstance(value, str):
            value = [int(w) for w in value.split(",")]
        learner[field] = value
    if learner:
        out["learner"] = learner
    return out


def grid_space(space: list[Param]) -> dict[str, list]:
    """``{name: values}`` of ``--sampler grid``; ``ValueError`` naming a numeric parameter without grid."""
    missing = [p.name for p in space if not p.grid_values()]
    if missing:
        raise ValueError(f"--sampler grid needs grid = [...] values for parameter(s) {missing} of the space file")
    return {p.name: p.grid_values() for p in space}


def space_fingerprint(space: list[Param]) -> list[dict]:
    """Plain form of a space (stored with a study, compared on resume)."""
    return [asdict(p) | {"choices": list(p.choices), "grid": list(p.grid)} for p in space]
