"""`./dev serve`: `dagster dev` that stops cleanly on Ctrl-C, SIGINT or SIGTERM, however it was started.

A process started in the background by a non-interactive shell (`./dev serve &` in a script, `nohup`, a
CI step) inherits SIGINT as ignored, and `dagster dev` maps SIGTERM onto SIGINT's handler, so such an
instance ignored both and only SIGKILL stopped it (skipping its shutdown). Restoring Python's SIGINT
handler before `dagster dev` starts makes `kill PID` and `kill -INT PID` shut it down like Ctrl-C.

    python -m pipeline.serve [dagster dev options]     # what ./dev serve runs, with -w workspace.yaml
"""

from __future__ import annotations

import signal
import sys

from dagster._cli import main as dagster_main  # the `dagster` command's entry point


def restore_interrupts() -> None:
    """SIGINT raises KeyboardInterrupt again (Python's default), even if it was ignored on entry."""
    signal.signal(signal.SIGINT, signal.default_int_handler)


if __name__ == "__main__":
    restore_interrupts()
    sys.argv = ["dagster", "dev", *sys.argv[1:]]
    sys.exit(dagster_main())
