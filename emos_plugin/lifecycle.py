"""Spawned processes that die with their parent from their first instruction.

A spawned child unpickles its target and arguments before it runs anything; for an EMOS worker or a
benchmark run that unpickling imports the library, torch and MuJoCo (seconds of CPU, far more on a
loaded machine), and a death signal armed only afterwards leaves a child alive for that long when its
parent is killed. Here the child's target (or a process pool's initializer) is :func:`entry` of this
module, which imports only the standard library (and the package's ``__init__`` imports nothing
eagerly): it arms the death signal, then unpickles and runs the real target. Used by
:class:`emos_plugin.workers.ProcessPool` and by the benchmark runner's and tuner's workers.
"""

from __future__ import annotations

import ctypes
import os
import pickle
import signal
import threading
import time
from multiprocessing.context import BaseContext
from multiprocessing.process import BaseProcess
from typing import Any, Callable

PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int) -> None:
    """Make this process exit when ``parent_pid`` dies: PR_SET_PDEATHSIG (Linux) and a watchdog thread."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGKILL)
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os.kill(os.getpid(), signal.SIGKILL)
    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def entry(parent_pid: int, payload: bytes, *passed: Any) -> None:
    """Child body: arm :func:`die_with_parent`, then run ``target(*passed, *args)`` from the pickled payload."""
    die_with_parent(parent_pid)
    target, args = pickle.loads(payload)
    target(*passed, *args)


def deferred(target: Callable[..., None], args: tuple = ()) -> tuple[int, bytes]:
    """The first two arguments of :func:`entry` for running ``target(*args)`` in a child of this process."""
    return os.getpid(), pickle.dumps((target, args))


def process(ctx: BaseContext, target: Callable[..., None], args: tuple = (), passed: tuple = (),
            name: str | None = None) -> BaseProcess:
    """A (not yet started) ``ctx`` process running ``target(*passed, *args)`` that dies with this process.

    ``target`` and ``args`` are pickled here, with plain pickle, and unpickled in the child only after
    the death signal is armed; ``passed`` (pipe ends and other objects that only multiprocessing can
    send) go to the child as multiprocessing sends a process's arguments.
    """
    return ctx.Process(target=entry, args=(*deferred(target, args), *passed), name=name)
