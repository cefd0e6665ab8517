"""Bring run records written by older code to the current record layout, marking what they lack as unknown.

``python -m benchmarks migrate DIR [DIR ...]`` rewrites every record of the folders in place (atomically):
a field the current runner writes that a record lacks is written explicitly as unknown (``null``) and named
in the record's ``"missing"`` list; nothing is estimated from other fields (e.g. ``train_steps`` is not taken
from ``global_step``, which counted vector-env steps in older code). Running it again changes nothing.
"""

from __future__ import annotations

import json
from pathlib import Path

from benchmarks.archive import CONDITIONED, NO_POPULATION
from benchmarks.store import ResultsStore, atomic_write_text

#: record fields of finished runs the report reads, written as null where absent
FIELDS = ("train_steps", "eval_steps")
CODE_FIELDS = ("commit", "dirty", "tag")


def migrate_record(record: dict) -> tuple[dict, bool]:
    """The record with every absent field of :data:`FIELDS`, ``code`` and the final population (archive
    algorithms' final evaluation rows) marked unknown; True when something was added."""
    rec = json.loads(json.dumps(record))
    missing = list(rec.get("missing") or [])

    def mark(name: str) -> None:
        if name not in missing:
            missing.append(name)

    code = rec.get("code")
    if not isinstance(code, dict):
        code = rec["code"] = {}
    for key in CODE_FIELDS:
        if key not in code:
            code[key] = None
            mark(f"code.{key}")
    if rec.get("status") == "finished":
        for key in FIELDS:
            if key not in rec:
                rec[key] = None
                mark(key)
        finals = [e for e in rec.get("evaluations", []) if e.get("final")
                  and e.get("protocol") not in (CONDITIONED, NO_POPULATION)]
        for e in finals:
            if "population" not in e:
                e["population"] = None
                mark("final_population")
    changed = missing != list(record.get("missing") or [])
    if missing:
        rec["missing"] = missing
    return rec, changed


def migrate_folder(root: str | Path) -> int:
    """Migrate every record of ``root/runs`` (:func:`migrate_record`); the number of records changed."""
    root = Path(root)
    if not (root / "runs").is_dir():
        raise ValueError(f"DIR {root} is not a results folder (no runs/ inside)")
    store = ResultsStore(root)
    changed = 0
    for path in sorted(store.runs_dir.glob("*.json")):
        rec, did = migrate_record(json.loads(path.read_text()))
        if did:
            atomic_write_text(path, json.dumps(rec, indent=1))
            changed += 1
    return changed
