"""Worker bodies for the runner lifecycle tests (importable by spawned worker processes)."""

import os
import signal
import time

from benchmarks.runner import run_one


def crash_on_seed_1(task):
    """Seed 1 dies by SIGSEGV, other seeds run normally."""
    if task.seed == 1:
        os.kill(os.getpid(), signal.SIGSEGV)
    return run_one(task)


def hang_on_seed_1(task):
    """Seed 1 never ends, other seeds run normally."""
    while task.seed == 1:
        time.sleep(1)
    return run_one(task)


def _slow_to_load():
    """Runs while the worker unpickles its target: 30 s, like importing torch and MuJoCo on a starved machine."""
    time.sleep(30)
    return run_one


class SlowToUnpickle:
    """A target whose unpickling takes 30 s."""

    def __reduce__(self):
        return (_slow_to_load, ())


def open_wandb_then_die_on_seed_1(task):
    """Seed 1 dies by SIGKILL right after run_one opened its wandb run; other seeds run normally."""
    if task.seed == 1:
        import benchmarks.runner as runner

        def die(seed):
            os.kill(os.getpid(), signal.SIGKILL)
        runner.seed_everything = die  # run_one's next step after wandb.init
        return runner.run_one(task)
    return run_one(task)
