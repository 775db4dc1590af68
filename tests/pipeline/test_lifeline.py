"""A step process dies with its run's process and never commits after it (pipeline/lifeline.py).

Cases:

* a child started by `spawn` or by `forkserver` (as pipeline/definitions.py starts steps) that binds itself
  (as every step process does) dies within a second or two of its parent's `kill -9`, while an unbound
  sibling, the control, outlives it: the test can tell;
* a process started otherwise (in-process execution: the step is the run) binds nothing;
* `ensure_run_alive` refuses once the run's process is gone or the run is marked failed or canceled.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import psutil
import pytest

from params import PROJECT_ROOT
from pipeline import lifeline

_PARENT = textwrap.dedent(
    """
    import multiprocessing, sys, time

    def child(bind):
        if bind:
            from pipeline import lifeline
            lifeline.bind_step_to_run()
        time.sleep(120)

    if __name__ == "__main__":
        ctx = multiprocessing.get_context(sys.argv[1])
        kids = [ctx.Process(target=child, args=(bind,)) for bind in (True, False)]
        for kid in kids:
            kid.start()
        time.sleep(3.0)  # both children imported and (the first) bound
        print(" ".join(str(kid.pid) for kid in kids), flush=True)
        time.sleep(120)
    """
)


def _wait_gone(pid: int, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("start_method", ["spawn", "forkserver"])
def test_a_bound_step_dies_with_its_run_and_an_unbound_one_does_not(tmp_path, start_method):
    script = tmp_path / "parent.py"
    script.write_text(_PARENT)
    env = {**os.environ, "PYTHONPATH": str(PROJECT_ROOT)}
    parent = subprocess.Popen(
        [sys.executable, str(script), start_method],
        stdout=subprocess.PIPE, text=True, env=env, start_new_session=True,
    )  # fmt: skip
    try:
        bound, unbound = (int(p) for p in parent.stdout.readline().split())
        assert not _wait_gone(bound, 0.5) and not _wait_gone(unbound, 0.1), "a child died before its parent"
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        assert _wait_gone(bound, 5.0), "the bound child outlived its parent"
        assert not _wait_gone(unbound, 1.0), "the control died too: the test could not tell"
    finally:
        os.killpg(parent.pid, signal.SIGKILL) if _group_alive(parent.pid) else None


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


def test_in_process_execution_binds_nothing():
    assert lifeline.run_process_pid() is None
    assert lifeline.bind_step_to_run() is None
    lifeline.ensure_run_alive("an asset")  # nothing bound, no status: nothing to refuse


def test_ensure_run_alive_refuses_a_dead_or_failed_run(monkeypatch):
    monkeypatch.setattr(lifeline, "_parent_pid", os.getppid() + 100_000)  # not our parent: the run is gone
    monkeypatch.setattr(lifeline, "_run_pid", os.getppid() + 100_000)
    with pytest.raises(lifeline.RunGoneError, match=r"diffusion_checkpoint: the run's process \d+ is gone"):
        lifeline.ensure_run_alive("diffusion_checkpoint")
    # Started by a fork server: the parent is the server, the run another process, which is gone.
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    monkeypatch.setattr(lifeline, "_parent_pid", os.getppid())
    monkeypatch.setattr(lifeline, "_run_pid", dead.pid)
    with pytest.raises(lifeline.RunGoneError, match="is gone"):
        lifeline.ensure_run_alive("table_i")
    monkeypatch.setattr(lifeline, "_run_pid", os.getpid())  # a live run beside the server: alive
    lifeline.ensure_run_alive("table_i")
    monkeypatch.setattr(lifeline, "_run_pid", os.getppid())
    lifeline.ensure_run_alive("diffusion_checkpoint", "STARTED")
    for status in ("FAILURE", "CANCELED", "CANCELING"):
        with pytest.raises(lifeline.RunGoneError, match=f"the run is marked {status}"):
            lifeline.ensure_run_alive("table_i", status)
