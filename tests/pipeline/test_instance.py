"""The dagster.yaml that `./dev` writes: its own keys refreshed, the user's kept, and Dagster accepts it."""

from __future__ import annotations

import subprocess
import sys

import dagster as dg
import pytest
import yaml

from params import PROJECT_ROOT
from pipeline.instance import OWNED, refreshed, write_instance_yaml
from pipeline.launcher import MonitoredRunLauncher


def test_fresh_home_gets_every_owned_key(tmp_path):
    assert write_instance_yaml(tmp_path) is True
    assert yaml.safe_load((tmp_path / "dagster.yaml").read_text()) == OWNED
    assert write_instance_yaml(tmp_path) is False  # nothing to refresh the second time


def test_existing_file_keeps_other_keys_and_gets_ours(tmp_path):
    old = {"telemetry": {"enabled": True}, "run_monitoring": {"enabled": False}, "retention": {"a": 1}}
    (tmp_path / "dagster.yaml").write_text(yaml.safe_dump(old))
    assert write_instance_yaml(tmp_path) is True
    new = yaml.safe_load((tmp_path / "dagster.yaml").read_text())
    assert new["retention"] == {"a": 1}
    assert new["telemetry"] == {"enabled": False} and new["run_monitoring"] == OWNED["run_monitoring"]


@pytest.mark.parametrize(("text", "match"), [("- a list\n", "mapping"), ("a: [unclosed\n", "not valid YAML")])
def test_bad_file_raises_naming_it(tmp_path, text, match):
    path = tmp_path / "dagster.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as err:
        write_instance_yaml(tmp_path)
    assert str(path) in str(err.value)
    with pytest.raises(ValueError, match="mapping"):
        refreshed(["not", "a", "mapping"])  # type: ignore[arg-type]


def test_dagster_loads_the_written_instance_with_monitoring_on(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "pipeline.instance", str(tmp_path)], cwd=PROJECT_ROOT, capture_output=True
    )
    assert done.returncode == 0, done.stderr
    with dg.DagsterInstance.from_config(str(tmp_path)) as instance:
        assert instance.run_monitoring_enabled
        assert isinstance(instance.run_launcher, MonitoredRunLauncher)
        assert instance.run_launcher.supports_check_run_worker_health
        assert instance.run_monitoring_start_timeout_seconds == 120
        assert instance.run_monitoring_max_resume_run_attempts == 0
