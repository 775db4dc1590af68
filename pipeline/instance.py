"""The settings `./dev` owns in `$DAGSTER_HOME/dagster.yaml`, written on every `./dev` command.

- `telemetry`: off.
- `run_monitoring` with `pipeline.launcher.MonitoredRunLauncher`: the daemon of `dagster dev` checks every
  started run's process and marks a run whose process is gone (killed, machine rebooted) as failed, instead
  of leaving it "Started" forever; a run stuck starting or cancelling is failed or cancelled after a short
  timeout. Runs are not resumed (`max_resume_run_attempts: 0`): DefaultRunLauncher cannot resume them.

Every other key of an existing file is kept; its comments are not (the file is rewritten by PyYAML).

    python -m pipeline.instance "$DAGSTER_HOME"     # what ./dev runs
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import yaml

OWNED: dict[str, Any] = {
    "telemetry": {"enabled": False},
    "run_launcher": {"module": "pipeline.launcher", "class": "MonitoredRunLauncher"},
    "run_monitoring": {
        "enabled": True,
        # Loading the code location in a fresh run worker takes tens of seconds on a busy 2-core laptop.
        "start_timeout_seconds": 120,
        "cancel_timeout_seconds": 60,
        "max_resume_run_attempts": 0,
        "poll_interval_seconds": 15,
    },
}
"""The keys `./dev` sets, with their values; each replaces the whole key of an existing file."""


def refreshed(settings: dict[str, Any] | None) -> dict[str, Any]:
    """`settings` (a parsed dagster.yaml, or None for no file) with every key of OWNED set to ours."""
    if settings is not None and not isinstance(settings, dict):
        raise ValueError(f"dagster.yaml must hold a mapping, got {type(settings).__name__}")
    return {**(settings or {}), **OWNED}


def write_instance_yaml(home: Path) -> bool:
    """Create or refresh `home/dagster.yaml`; True when the file changed.

    Raises:
        ValueError: naming the file, if it exists but is not a YAML mapping.
    """
    path = Path(home) / "dagster.yaml"
    old = None
    if path.exists():
        try:
            old = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise ValueError(f"{path}: not valid YAML ({exc}); fix or delete it") from exc
    try:
        new = refreshed(old)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    if new == old:
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(new, sort_keys=False))
    return True


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python -m pipeline.instance DAGSTER_HOME")
    write_instance_yaml(Path(sys.argv[1]))
