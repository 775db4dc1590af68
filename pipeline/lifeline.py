"""A step process lives only as long as its run: it dies with the run's process and never commits after it.

Dagster's multiprocess executor starts every step in a `spawn`ed child of the run's process (the run worker
of a run launched from the UI, or the `dagster asset materialize` process). Killed with `kill -9`, that
process leaves its children running: a step then finished training, recorded a materialization and "step
success" after its run had died, swapped the store's `current` version and deleted the previous one, and
the automation sensor launched a downstream re-run because of it. Three guards close that:

1. `bind_step_to_run` (called when a step process initializes the IO manager, and by every asset body)
   asks the kernel to SIGKILL the step when its parent dies (Linux `prctl(PR_SET_PDEATHSIG)`); elsewhere a
   watchdog thread polls the parent's pid. A parent that died before the request is caught at once.
   Steps started by the `forkserver` method (pipeline/definitions.py) are children of the fork server, not
   of the run: the server exits when the run's process does (its end of the server's "alive" pipe closes),
   which the death signal covers, and a watchdog thread also polls the run's own pid.
2. `ensure_run_alive` is called right before the store swaps `current` (pipeline/io_manager.py): a step
   whose run process is gone, or whose run is already marked failed or canceled, raises and writes nothing.
3. The run monitor (pipeline/launcher.py) ends every recorded step process of a run whose worker is gone,
   with their children (data loaders, Dask workers), before it marks the run failed.

In-process execution (tests, `execute_in_process`) has no parent run process: there the step is the run and
nothing is bound.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading

PR_SET_PDEATHSIG = 1
"""prctl option: the signal the kernel sends this process when its parent thread exits (linux/prctl.h)."""
WATCHDOG_POLL_S = 0.5
"""How often the watchdog (forkserver steps, platforms without PR_SET_PDEATHSIG) looks at the run's pid."""

_run_pid: int | None = None
"""Pid of the run process this step belongs to; None when the step is the run (in-process execution)."""
_parent_pid: int | None = None
"""Pid of the step's parent when bound: the run's (spawn) or the fork server's (forkserver)."""


class RunGoneError(RuntimeError):
    """The step's run is dead or marked failed: the step must not commit anything."""


def run_process_pid() -> int | None:
    """Pid of the process that started this one with multiprocessing (the run), or None."""
    parent = multiprocessing.parent_process()
    return None if parent is None else parent.pid


def bind_step_to_run() -> int | None:
    """Make this step process die with its run's process (module doc); idempotent. Returns the run's pid."""
    global _run_pid, _parent_pid
    pid = run_process_pid()
    if pid is None or _run_pid == pid:
        return pid
    _run_pid, _parent_pid = pid, os.getppid()
    signalled = _request_parent_death_signal()
    if not signalled or _parent_pid != pid:
        threading.Thread(target=_watch_run, name="run-lifeline", daemon=True).start()
    if not _run_alive():  # the run died before the request took effect: nothing would signal us now
        os._exit(1)
    return pid


def _pid_alive(pid: int) -> bool:
    """The process lives and is not a zombie (a dead run not yet reaped by its own parent)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:  # Linux: state is the field after "(comm)"
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: signal 0 tells only whether the pid exists
        try:
            os.kill(pid, 0)
            return True
        except ProcessLookupError:
            return False


def _run_alive() -> bool:
    """The bound run's process lives and this step's parent is still the one it was bound under."""
    if _run_pid is None:
        return True
    if os.getppid() != _parent_pid:
        return False
    return _parent_pid == _run_pid or _pid_alive(_run_pid)


def _request_parent_death_signal() -> bool:
    """SIGKILL this process when its parent exits; False where the kernel has no such request."""
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    return True


def _watch_run() -> None:
    stop = threading.Event()
    while not stop.wait(WATCHDOG_POLL_S):
        if not _run_alive():
            os._exit(1)


def ensure_run_alive(what: str, run_status: str | None = None) -> None:
    """Raise RunGoneError, naming `what`, unless the step's run process lives and the run is not over.

    Args:
        what: what the caller was about to commit, e.g. "diffusion_checkpoint".
        run_status: the run's status in the instance (a DagsterRunStatus value), if the caller knows it.
    """
    if not _run_alive():
        raise RunGoneError(f"{what}: the run's process {_run_pid} is gone; not committing its result")
    if run_status in ("FAILURE", "CANCELED", "CANCELING"):
        raise RunGoneError(f"{what}: the run is marked {run_status}; not committing its result")
