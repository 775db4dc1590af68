"""`./dev serve` stops on SIGTERM even when started where SIGINT is ignored (a background job of a script).

The child below starts with SIGINT ignored, as a background job of a non-interactive shell does, then sets
up signals as `dagster dev` does (`setup_interrupt_handlers` maps SIGTERM onto SIGINT's handler) and sends
itself SIGTERM. Without `pipeline.serve.restore_interrupts` the signal is ignored (the bug); with it, it
raises KeyboardInterrupt, which is how `dagster dev` shuts down.
"""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from params import PROJECT_ROOT

CHILD = """
import os, signal, sys, time
from dagster._utils.interrupts import setup_interrupt_handlers
if {restore}:
    from pipeline.serve import restore_interrupts
    restore_interrupts()
setup_interrupt_handlers()
try:
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(2)
except KeyboardInterrupt:
    print("shut down")
    sys.exit(0)
print("ignored")
sys.exit(3)
"""


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize(("restore", "rc", "out"), [(False, 3, "ignored"), (True, 0, "shut down")])
def test_sigterm_stops_a_background_server_only_with_restored_interrupts(restore, rc, out):
    done = subprocess.run(
        [sys.executable, "-c", CHILD.format(restore=restore)],
        cwd=PROJECT_ROOT,
        preexec_fn=_ignore_sigint,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert (done.returncode, done.stdout.strip()) == (rc, out), done.stderr[-2000:]
