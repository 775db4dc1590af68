"""The code location's environment switches (pipeline/definitions.py): each is read once, with one default.

`MATT_WORKERS` sizes both the training DataLoader and Dask's local cluster; it used to be read twice with two
defaults (1 and 2). Each case imports the module in a fresh interpreter, as `dagster dev` does.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PROBE = "import json, pipeline.definitions as d; print(json.dumps([d.WORKERS, d.ENGINE.dask_workers]))"


@pytest.mark.parametrize(("value", "expected"), [(None, [1, 1]), ("3", [3, 3])])
def test_matt_workers_sizes_training_and_the_dask_cluster_alike(tmp_path, value, expected):
    env = {k: v for k, v in os.environ.items() if k != "MATT_WORKERS"}
    env |= {"MATT_PROFILE": "smoke", "MATT_ASSETS_STORE": str(tmp_path / "store")}
    if value is not None:
        env["MATT_WORKERS"] = value
    out = subprocess.run(
        [sys.executable, "-c", PROBE], cwd=ROOT, env=env, capture_output=True, text=True, check=True
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == expected
