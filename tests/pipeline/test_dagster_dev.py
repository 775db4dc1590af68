"""`dagster dev` serves the whole graph and `dagster definitions validate` passes, both run as
the README runs them (workspace.yaml from the repository root)."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from params import PROJECT_ROOT

pytestmark = pytest.mark.slow
DAGSTER = str(Path(sys.executable).with_name("dagster"))


def _env(tmp_path: Path) -> dict[str, str]:
    home = tmp_path / "home"
    home.mkdir(exist_ok=True)
    (home / "dagster.yaml").write_text("telemetry:\n  enabled: false\n")
    return {
        **os.environ,
        "DAGSTER_HOME": str(home),
        "MATT_PROFILE": "smoke",
        "MATT_ASSETS_STORE": str(tmp_path / "store"),
    }


def test_definitions_validate(tmp_path):
    done = subprocess.run(
        [DAGSTER, "definitions", "validate", "-w", "workspace.yaml"],
        cwd=PROJECT_ROOT,
        env=_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "All code locations passed validation" in done.stdout + done.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _graphql(port: int, query: str) -> dict:
    req = urllib.request.Request(
        f"http://127.0.0.1:{port}/graphql",
        data=json.dumps({"query": query}).encode(),
        headers={"Content-Type": "application/json"},
    )
    with urllib.request.urlopen(req, timeout=10) as resp:
        return json.loads(resp.read())


def test_dagster_dev_serves_the_whole_graph(tmp_path):
    port = _free_port()
    proc = subprocess.Popen(
        [DAGSTER, "dev", "-w", "workspace.yaml", "-h", "127.0.0.1", "-p", str(port)],
        cwd=PROJECT_ROOT,
        env=_env(tmp_path),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 240
        keys = None
        while time.monotonic() < deadline and keys is None:
            time.sleep(3)
            try:
                data = _graphql(port, "{ assetNodes { assetKey { path } } }")
            except OSError:
                continue
            nodes = (data.get("data") or {}).get("assetNodes") or []
            if nodes:
                keys = {"/".join(n["assetKey"]["path"]) for n in nodes}
        assert keys is not None, "dagster dev did not serve the asset graph within 240 s"
        assert {
            "floorplans",
            "expert_demonstrations",
            "diffusion_checkpoint",
            "vbll_heads",
            "table_i",
            "figure_1",
        } <= keys
        assert len([k for k in keys if k.startswith("eval_")]) == 26
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
