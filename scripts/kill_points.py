"""Deterministic kill points inside and right after each kind of generation step of an EMOS run.

A kill point ``PHASE:WHEN:GENERATION`` names one moment of a run:

- PHASE ``update`` (the MOPPO iterations of the selected members), ``evolve`` (the evolutionary step
  that writes a child), ``finetune`` (the children's MOPPO iterations) or ``evaluate`` (the
  evaluation of the members after the update);
- WHEN ``inside`` (the step has done part of its work: one member's iteration or one worker batch
  trained, the child computed but not yet written, the episodes run but not yet recorded) or
  ``after`` (the step has returned, the generation is not finished);
- GENERATION the generation (>= 1) in which the step runs.

:func:`arm` patches :class:`emos_plugin.EMOS` (class level, so that it applies to the instance the
command line builds) to call an action at that moment, once. As a program it runs ``emos`` with a kill
point armed to SIGKILL itself::

    python scripts/kill_points.py evolve:inside:2 train --env mo-hopper-2d-v4 ...

Used by ``scripts/chaos_resume.py`` and the kill-and-resume tests.
"""

from __future__ import annotations

import os
import signal
import sys
from dataclasses import dataclass
from typing import Callable

PHASES = ("update", "evolve", "finetune", "evaluate")
WHEN = ("inside", "after")


@dataclass(frozen=True)
class KillPoint:
    """One moment of a run: ``phase`` in :data:`PHASES`, ``when`` in :data:`WHEN`, ``generation`` >= 1."""

    phase: str
    when: str
    generation: int

    def __post_init__(self) -> None:
        if self.phase not in PHASES or self.when not in WHEN or int(self.generation) < 1:
            raise ValueError(f"kill point must be PHASE:WHEN:GENERATION with PHASE in {list(PHASES)}, WHEN in "
                             f"{list(WHEN)}, GENERATION >= 1; got {self}")

    def __str__(self) -> str:
        return f"{self.phase}:{self.when}:{self.generation}"

    @classmethod
    def parse(cls, text: str) -> "KillPoint":
        """``KillPoint`` of ``"PHASE:WHEN:GENERATION"``."""
        parts = text.split(":")
        if len(parts) != 3 or not parts[2].isdigit():
            raise ValueError(f"kill point must be PHASE:WHEN:GENERATION (e.g. evolve:inside:2); got {text!r}")
        return cls(parts[0], parts[1], int(parts[2]))


def every_point(generation: int) -> list[KillPoint]:
    """The eight kill points (every phase, inside and after) of one generation."""
    return [KillPoint(p, w, generation) for p in PHASES for w in WHEN]


def arm(point: KillPoint, action: Callable[[], None]) -> Callable[[], None]:
    """Call ``action()`` once, at ``point`` of the next EMOS run in this process; returns a function that disarms.

    ``action`` may raise (an in-process crash) or kill the process. Works with the inline backend
    and with worker pools (``inside`` then fires after the first pool call of the step).
    """
    from emos_plugin import emos as emos_module
    from emos_plugin import evolution
    from emos_plugin import execution

    cls = emos_module.EMOS
    state = {"fired": False, "inside": None, "evolving": False}
    originals = {"_train_round": cls._train_round, "_train_agent": cls._train_agent, "evolve": cls.evolve,
                 "evaluate_members": cls.evaluate_members, "_evolution_phase": cls._evolution_phase}
    module_originals = {"make_pool": emos_module.make_pool, "evaluate_networks": execution.evaluate_networks,
                        "mutate": evolution.mutate}

    def fire() -> None:
        if not state["fired"]:
            state["fired"] = True
            action()

    def at(agent, phase: str) -> bool:
        return not state["fired"] and phase == point.phase and agent.generation == point.generation

    def step(phase: str, run: Callable[[], object]) -> object:
        state["inside"] = phase if point.when == "inside" else None
        try:
            out = run()
        finally:
            state["inside"] = None
        if point.when == "after":
            fire()
        return out

    def inside(kind: str) -> None:
        if state["inside"] == kind:
            fire()

    def _evolution_phase(self, *args, **kwargs):
        state["evolving"] = True
        try:
            return originals["_evolution_phase"](self, *args, **kwargs)
        finally:
            state["evolving"] = False

    def _train_round(self, members, iterations, **kwargs):
        phase = "finetune" if state["evolving"] else "update"
        if iterations > 0 and len(members) and at(self, phase):
            return step(phase, lambda: originals["_train_round"](self, members, iterations, **kwargs))
        return originals["_train_round"](self, members, iterations, **kwargs)

    def _train_agent(self, i):
        out = originals["_train_agent"](self, i)
        inside("update" if not state["evolving"] else "finetune")
        return out

    def evolve(self, *args, **kwargs):
        if at(self, "evolve"):
            out = step("evolve", lambda: originals["evolve"](self, *args, **kwargs))
            return out
        return originals["evolve"](self, *args, **kwargs)

    def evaluate_members(self, *args, **kwargs):
        if not state["evolving"] and self.generation >= 1 and at(self, "evaluate"):
            return step("evaluate", lambda: originals["evaluate_members"](self, *args, **kwargs))
        return originals["evaluate_members"](self, *args, **kwargs)

    def mutate(*args, **kwargs):
        out = module_originals["mutate"](*args, **kwargs)
        inside("evolve")
        return out

    def evaluate_networks(*args, **kwargs):
        out = module_originals["evaluate_networks"](*args, **kwargs)
        inside("evaluate")
        return out

    def make_pool(*args, **kwargs):
        pool = module_originals["make_pool"](*args, **kwargs)
        real_map = pool.map

        def map_then_maybe_fire(kind, tasks):
            out = real_map(kind, tasks)
            inside("evaluate" if kind == "evaluate" else ("finetune" if state["evolving"] else "update"))
            return out
        pool.map = map_then_maybe_fire
        return pool

    patched = {"_train_round": _train_round, "_train_agent": _train_agent, "evolve": evolve,
               "evaluate_members": evaluate_members, "_evolution_phase": _evolution_phase}
    for name, fn in patched.items():
        setattr(cls, name, fn)
    emos_module.make_pool, execution.evaluate_networks, evolution.mutate = make_pool, evaluate_networks, mutate

    def disarm() -> None:
        for name, fn in originals.items():
            setattr(cls, name, fn)
        emos_module.make_pool = module_originals["make_pool"]
        execution.evaluate_networks = module_originals["evaluate_networks"]
        evolution.mutate = module_originals["mutate"]
    return disarm


def fired_marker(path: str | None) -> Callable[[], None]:
    """An action that writes ``path`` (proof the point was reached; None: nothing), then SIGKILLs this process."""
    def kill() -> None:
        if path is not None:
            with open(path, "w") as f:
                f.write("fired\n")
                f.flush()
                os.fsync(f.fileno())
        os.kill(os.getpid(), signal.SIGKILL)
    return kill


def set_learner_defaults(values: dict) -> None:
    """Make ``values`` (EMOS constructor arguments the command line does not set, e.g. ``update_epochs``) the
    defaults of every ``EMOS(...)`` built in this process (short MOPPO updates keep chaos runs short)."""
    from emos_plugin import emos as emos_module

    original = emos_module.EMOS.__init__

    def __init__(self, *args, **kwargs):
        for k, v in values.items():
            kwargs.setdefault(k, v)
        original(self, *args, **kwargs)
    emos_module.EMOS.__init__ = __init__
    from emos_plugin import learner as learner_module  # the command line's resume check builds the same learner

    original_for = learner_module.learner_for

    def learner_for(env_id, learner=None, **explicit):
        return original_for(env_id, learner, **{**values, **{k: v for k, v in explicit.items() if v is not None}})
    learner_module.learner_for = learner_for


def _parse_values(text: str) -> dict:
    out = {}
    for item in filter(None, text.split(",")):
        key, _, value = item.partition("=")
        out[key] = int(value) if value.lstrip("-").isdigit() else float(value)
    return out


def main(argv: list[str]) -> int:
    """``kill_points.py POINT|none [--marker FILE] [--learner K=V,...] EMOS-ARGS...``: run ``emos EMOS-ARGS``
    (with those EMOS constructor defaults) and SIGKILL it at POINT (``none``: never)."""
    point = None if argv[0] == "none" else KillPoint.parse(argv[0])
    rest = argv[1:]
    marker = None
    if rest[:1] == ["--marker"]:
        marker, rest = rest[1], rest[2:]
    if rest[:1] == ["--learner"]:
        set_learner_defaults(_parse_values(rest[1]))
        rest = rest[2:]
    if point is not None:
        arm(point, fired_marker(marker))
    from emos_plugin.cli import main as emos_main

    return emos_main(rest)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
