"""Resources: where work runs, never what it computes (result-changing values live in params/ only)."""

from __future__ import annotations

from typing import Literal

import dagster as dg

from components.executors import DaskExecutor, LocalExecutor


class EpisodeEngine(dg.ConfigurableResource):
    """Where demonstration and evaluation episodes run; results are identical on either engine.

    Invisible to staleness on purpose: every episode draws from its own seed stream, so switching the
    engine never changes a dataset or a table (tests/components/test_executors.py and
    tests/components/data/test_collect.py prove it).
    """

    engine: Literal["local", "dask"] = "local"
    """'local': a plain loop in the asset's process; 'dask': one Dask task per episode."""
    dask_address: str | None = None
    """Scheduler address, e.g. 'tcp://10.0.0.5:8786'; None starts a LocalCluster per asset run."""
    dask_workers: int = 2
    """Worker processes of that LocalCluster (ignored with an address)."""

    def executor(self) -> LocalExecutor | DaskExecutor:
        """The matching executor; use it as a context manager so a local cluster is shut down."""
        if self.engine == "local":
            return LocalExecutor()
        return DaskExecutor(self.dask_address, n_workers=self.dask_workers)
