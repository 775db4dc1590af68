"""A started run whose process is gone is marked failed by Dagster's run monitoring with our launcher.

The monitoring daemon's per-run step (`dagster._daemon.monitoring.run_monitoring.monitor_started_run`, the
function `dagster dev`'s daemon calls for every started run) is run directly on an instance configured by
pipeline/instance.py, for a run whose recorded worker is a real subprocess: alive, the run stays started;
killed, the run is failed with a message naming the pid. If a Dagster upgrade moves that function, this
import fails first.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import subprocess
import sys
import time

import dagster as dg
import psutil
import pytest
from dagster._core.events import DagsterEventType, EngineEventData
from dagster._core.launcher import WorkerStatus
from dagster._core.storage.dagster_run import DagsterRun, DagsterRunStatus
from dagster._core.utils import make_new_run_id
from dagster._daemon.monitoring.run_monitoring import monitor_started_run

from pipeline.instance import write_instance_yaml
from pipeline.launcher import run_worker_pid, worker_health

LOG = logging.getLogger("test_launcher")
NO_SUCH_PID = (
    int(open("/proc/sys/kernel/pid_max").read()) + 1
    if os.path.exists("/proc/sys/kernel/pid_max")
    else 2**31 - 1
)
"""A pid no process can have (above the kernel's largest)."""


@pytest.fixture()
def instance(tmp_path):
    write_instance_yaml(tmp_path)
    with dg.DagsterInstance.from_config(str(tmp_path)) as inst:
        yield inst


def _started_run(instance: dg.DagsterInstance, pid: int | None) -> DagsterRun:
    run = DagsterRun(job_name="stand_in", run_id=make_new_run_id(), status=DagsterRunStatus.STARTED)
    instance.add_run(run)
    instance.report_engine_event("run created", run)
    if pid is not None:
        instance.report_engine_event(
            f"Started process for run (pid: {pid}).", run, EngineEventData.in_process(pid)
        )
        # A later pid event (a step process) that names no process: the worker is the first one recorded.
        # Never a real pid: the monitor ends a dead run's live step processes.
        instance.report_engine_event("a step process", run, EngineEventData.in_process(NO_SUCH_PID))
    return run


def _monitor(instance: dg.DagsterInstance, run: DagsterRun) -> DagsterRunStatus:
    monitor_started_run(instance, None, instance.get_run_record_by_id(run.run_id), LOG)
    return instance.get_run_by_id(run.run_id).status


def test_killed_worker_fails_the_run_and_a_live_one_does_not(instance):
    worker = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        time.sleep(0.05)
        run = _started_run(instance, worker.pid)
        assert run_worker_pid(instance, run.run_id)[0] == worker.pid  # the first pid event, not the step's
        assert _monitor(instance, run) == DagsterRunStatus.STARTED
    finally:
        worker.kill()
        worker.wait()
    assert _monitor(instance, run) == DagsterRunStatus.FAILURE
    messages = [e.message for e in instance.all_logs(run.run_id, of_type=DagsterEventType.RUN_FAILURE)]
    assert any(f"run worker process {worker.pid} is gone" in m for m in messages), messages


def test_run_without_a_recorded_pid_is_left_alone(instance):
    run = _started_run(instance, None)
    assert run_worker_pid(instance, run.run_id) is None
    assert _monitor(instance, run) == DagsterRunStatus.STARTED


def test_a_reused_pid_counts_as_gone():
    # This process started long after a run recorded "its" pid a day ago: the pid now belongs to another one.
    result = worker_health(os.getpid(), recorded_at=time.time() - 86400)
    assert result.status == WorkerStatus.FAILED and "newer process" in result.msg
    assert worker_health(os.getpid(), recorded_at=time.time()).status == WorkerStatus.RUNNING


def test_the_monitor_ends_the_steps_a_dead_worker_left_behind(instance):
    # A dead worker and a live spawned "step" with a child of its own: the monitor ends both before it marks
    # the run failed; a process the run never recorded, and a recorded one that is no step, are left alone.
    worker = subprocess.Popen([sys.executable, "-c", "pass"])
    worker.wait()
    # A stand-in step process: a spawned multiprocessing child (as Dagster starts steps) that starts a child
    # of its own (a data loader) and waits for it. Its target is a stdlib function, so the spawned child
    # needs nothing of this test module.
    sleeper = [sys.executable, "-c", "import time; time.sleep(120)"]
    step = multiprocessing.get_context("spawn").Process(target=subprocess.call, args=(sleeper,))
    step.start()
    not_a_step = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    bystander = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        deadline = time.monotonic() + 30
        while not psutil.Process(step.pid).children() and time.monotonic() < deadline:
            time.sleep(0.1)
        grandchild = psutil.Process(step.pid).children()[0]
        run = DagsterRun(job_name="stand_in", run_id=make_new_run_id(), status=DagsterRunStatus.STARTED)
        instance.add_run(run)
        instance.report_engine_event(
            f"worker (pid: {worker.pid})", run, EngineEventData.in_process(worker.pid)
        )
        for pid in (step.pid, not_a_step.pid):
            instance.report_engine_event("a step process", run, EngineEventData.in_process(pid))
        assert _monitor(instance, run) == DagsterRunStatus.FAILURE
        # Here the step is this test's own child, so the monitor's wait already reaped it.
        assert not psutil.pid_exists(step.pid)
        psutil.wait_procs([grandchild], timeout=5)
        assert not grandchild.is_running() or grandchild.status() == psutil.STATUS_ZOMBIE
        assert not_a_step.poll() is None and bystander.poll() is None
        messages = [e.message for e in instance.all_logs(run.run_id, of_type=DagsterEventType.RUN_FAILURE)]
        assert any(
            "ended its leftover processes" in m and str(step.pid) in m and str(not_a_step.pid) not in m
            for m in messages
        ), messages
    finally:
        step.kill()
        for proc in (not_a_step, bystander):
            proc.kill()
            proc.wait()
