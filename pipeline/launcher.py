"""The run launcher `./dev` configures: Dagster's DefaultRunLauncher plus a run-worker health check.

With run monitoring on, Dagster's daemon asks the run launcher whether the process of each started run is
still alive, and marks the run failed when it is not. DefaultRunLauncher cannot answer (its
`supports_check_run_worker_health` is False), so on `dagster dev` a run whose process was killed together
with the server (`kill -9`, a reboot) stayed "Started" forever. This launcher answers from the process id
the run recorded in its own event log: the first engine event with a `pid` ("Started process for run" of a
run launched from the UI, or the executor's "parent process" of `dagster asset materialize`).

A dead worker may leave step processes behind (each step is a child process of the worker; a step outlived
its killed run, finished training and swapped the store: pipeline/lifeline.py). Before the run is marked
failed, every later pid the run recorded (its step processes) that is still the same process is ended,
with its own children (data loaders, Dask workers).

Dagster APIs used beyond the top-level `dagster` package (checked by tests/pipeline/test_launcher.py):
`dagster._core.launcher.{CheckRunHealthResult, WorkerStatus}` and `dagster._core.events.DagsterEventType`.
"""

from __future__ import annotations

import os

import psutil
from dagster import DefaultRunLauncher
from dagster._core.events import DagsterEventType
from dagster._core.launcher import CheckRunHealthResult, WorkerStatus
from dagster._core.storage.dagster_run import DagsterRun

# A pid reused by a process started later than the run's event is not the run's worker; the second of
# slack covers the event being stamped just before the process's own start time is rounded.
_START_SLACK_S = 1.0


def recorded_pids(instance, run_id: str) -> list[tuple[int, float]]:
    """(pid, event timestamp, s since the epoch) of every engine event of the run that names a pid, in
    order: the run's worker first, then its step processes."""
    found = []
    kinds = {DagsterEventType.ENGINE_EVENT, DagsterEventType.STEP_WORKER_STARTED}
    for entry in instance.all_logs(run_id, of_type=kinds):
        event = entry.dagster_event
        data = event.engine_event_data if event is not None else None
        pid = data.metadata.get("pid") if data is not None else None
        if pid is not None:
            found.append((int(getattr(pid, "value", pid)), float(entry.timestamp)))
    return found


def run_worker_pid(instance, run_id: str) -> tuple[int, float] | None:
    """(pid, event timestamp, s since the epoch) of the run's worker process; None if not recorded yet."""
    found = recorded_pids(instance, run_id)
    return found[0] if found else None


_STEP_MARK = "multiprocessing"
"""Dagster's step processes are multiprocessing children: forked by the fork server (`python -c "from
multiprocessing.forkserver import main; ..."`, pipeline/definitions.py) or `spawn`ed
(`... multiprocessing.spawn ...`); either command line names the package."""


def _leftover_step(pid: int, recorded_at: float) -> psutil.Process | None:
    """The live step process `pid` if it existed when `recorded_at` was stamped (not a reused pid) and is a
    multiprocessing child as every step process is, else None: nothing else is ever ended."""
    try:
        process = psutil.Process(pid)
        if process.status() == psutil.STATUS_ZOMBIE or process.create_time() > recorded_at + _START_SLACK_S:
            return None
        return process if _STEP_MARK in " ".join(process.cmdline()) else None
    except (psutil.NoSuchProcess, psutil.AccessDenied):
        return None


def end_leftover_processes(instance, run_id: str) -> list[int]:
    """SIGKILL every recorded step process of the run that still lives, children first; returns their pids."""
    ended = []
    found = recorded_pids(instance, run_id)
    worker = found[0][0] if found else None
    for pid, recorded_at in found[1:]:
        process = _leftover_step(pid, recorded_at)
        if process is None or pid in (worker, os.getpid()):
            continue
        try:
            family = [*process.children(recursive=True), process]
        except psutil.NoSuchProcess:
            continue
        for member in family:
            try:
                member.kill()
                ended.append(member.pid)
            except psutil.NoSuchProcess:
                pass
        psutil.wait_procs(family, timeout=5)
    return ended


def worker_health(pid: int, recorded_at: float) -> CheckRunHealthResult:
    """RUNNING if process `pid` is alive and older than `recorded_at`; FAILED if it is gone or was reused."""
    try:
        process = psutil.Process(pid)
        alive = process.status() != psutil.STATUS_ZOMBIE
        started = process.create_time()
    except psutil.NoSuchProcess:
        return CheckRunHealthResult(WorkerStatus.FAILED, f"run worker process {pid} is gone")
    if not alive:
        return CheckRunHealthResult(WorkerStatus.FAILED, f"run worker process {pid} exited (zombie)")
    if started > recorded_at + _START_SLACK_S:
        return CheckRunHealthResult(
            WorkerStatus.FAILED, f"run worker process {pid} is gone (the pid now belongs to a newer process)"
        )
    return CheckRunHealthResult(WorkerStatus.RUNNING, f"run worker process {pid} is alive")


class MonitoredRunLauncher(DefaultRunLauncher):
    """DefaultRunLauncher whose run workers the run-monitoring daemon can check (module docstring)."""

    @property
    def supports_check_run_worker_health(self) -> bool:
        return True

    def check_run_worker_health(self, run: DagsterRun) -> CheckRunHealthResult:
        found = run_worker_pid(self._instance, run.run_id)
        if found is None:
            # The process has not written its pid yet (it does so before the run starts): nothing to judge.
            return CheckRunHealthResult(WorkerStatus.RUNNING, "run worker pid not recorded yet")
        health = worker_health(*found)
        if health.status == WorkerStatus.FAILED:
            ended = end_leftover_processes(self._instance, run.run_id)
            if ended:
                msg = f"{health.msg}; ended its leftover processes {', '.join(map(str, sorted(ended)))}"
                return CheckRunHealthResult(WorkerStatus.FAILED, msg)
        return health
