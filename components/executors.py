"""Where episodes run: a plain local loop, or one Dask task per job.

On the ground floor of `components/` (it imports no other module of it), so that every floor that runs
episodes can use it. A job is one demonstration episode (`data/collect.py`) or a lockstep batch of one
method's evaluation episodes (`evaluation/rollout.py`); an error inside a batch arrives as an
`EpisodeError` naming the episode, and leaves `map` as `EpisodeFailed` with that name.

The engine decides where work runs, never what it computes: every episode draws only from its own
`SeedSequence` streams (`seeding.children`), so a job gives the same result in any process, in any
order. `map(fn, jobs)` therefore returns exactly what `[fn(job) for job in jobs]` returns.

Jobs and `fn` travel to Dask workers by cloudpickle: `fn` must be a module-level function of an
importable module (pickled by reference), and each job a plain value (frozen dataclasses of numpy
arrays, pydantic params, CPU torch modules). See docs/DISTRIBUTED.md.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol, Self, TypeVar

J = TypeVar("J")
R = TypeVar("R")


class EpisodeFailed(RuntimeError):
    """An episode raised; the message names its index, the original error is the `__cause__`."""


class EpisodeError(RuntimeError):
    """Raised inside a job that runs several episodes (a lockstep batch), naming the one that raised.

    Args:
        label: e.g. 'episode 3', or the episodes of a batched decision that raised.
        cause: the original error (kept in `args`, so it survives pickling back from a Dask worker).
    """

    def __init__(self, label: str, cause: BaseException) -> None:
        super().__init__(label, cause)
        self.label, self.cause = label, cause

    def __str__(self) -> str:
        return f"{self.label}: {type(self.cause).__name__}: {self.cause}"


class EpisodeExecutor(Protocol):
    """Runs one function over a list of per-episode jobs and returns the results in job order."""

    def map(
        self, fn: Callable[[J], R], jobs: Sequence[J], on_result: Callable[[int, R], None] | None = None
    ) -> list[R]: ...


def _failed(index: int, where: str, err: BaseException) -> EpisodeFailed:
    """`EpisodeFailed` naming job `index`, or the episode an `EpisodeError` names, with the original cause."""
    if isinstance(err, EpisodeError):
        failed = EpisodeFailed(f"{err.label} failed {where}: {type(err.cause).__name__}: {err.cause}")
        failed.__cause__ = err.cause
        return failed
    failed = EpisodeFailed(f"episode {index} failed {where}: {type(err).__name__}: {err}")
    failed.__cause__ = err
    return failed


class LocalExecutor:
    """Every episode in this process, one after the other (the default)."""

    def map(
        self, fn: Callable[[J], R], jobs: Sequence[J], on_result: Callable[[int, R], None] | None = None
    ) -> list[R]:
        """`[fn(job) for job in jobs]`, calling `on_result(i, result)` as each finishes; raises
        `EpisodeFailed` naming the index of the job that raised."""
        out = []
        for i, job in enumerate(jobs):
            try:
                out.append(fn(job))
            except Exception as err:
                failed = _failed(i, "locally", err)
                raise failed from failed.__cause__
            if on_result is not None:
                on_result(i, out[-1])
        return out

    def close(self) -> None:
        """Nothing to release."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class DaskExecutor:
    """One Dask task per episode, on an existing scheduler or on a `LocalCluster` started for this block.

    Args:
        address: scheduler address, e.g. 'tcp://10.0.0.5:8786'; None starts a `distributed.LocalCluster`
            of worker processes on this machine, shut down by `close()` / the end of the `with` block.
        n_workers: worker processes of the local cluster (ignored with an address).
        threads_per_worker: threads per local worker; 1 keeps one episode per process, like the local loop.

    Nothing is started until `__enter__` or the first `map`.
    """

    def __init__(self, address: str | None = None, n_workers: int = 2, threads_per_worker: int = 1) -> None:
        if n_workers < 1 or threads_per_worker < 1:
            raise ValueError(
                f"n_workers and threads_per_worker must be >= 1, got {n_workers} and {threads_per_worker}"
            )
        self.address, self.n_workers, self.threads_per_worker = address, n_workers, threads_per_worker
        self._cluster = None
        self._client = None

    @property
    def client(self):
        """The `distributed.Client`, connecting (or starting the local cluster) on first use."""
        if self._client is None:
            from distributed import Client, LocalCluster

            if self.address is None:
                self._cluster = LocalCluster(
                    n_workers=self.n_workers,
                    threads_per_worker=self.threads_per_worker,
                    processes=True,
                    dashboard_address=None,
                )
                self._client = Client(self._cluster)
            else:
                self._client = Client(self.address)
        return self._client

    def map(
        self, fn: Callable[[J], R], jobs: Sequence[J], on_result: Callable[[int, R], None] | None = None
    ) -> list[R]:
        """One task per job (`pure=False`: never deduplicated), gathered in job order; `on_result(i, result)`
        is called as each task finishes, in completion order.

        Raises:
            EpisodeFailed: naming the index of the first job found to have raised; the rest are cancelled.
        """
        from distributed import as_completed

        client = self.client
        futures = client.map(fn, list(jobs), pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        for future in as_completed(futures):
            if future.status == "error":
                err = future.exception()
                client.cancel(futures)
                where = f"on a Dask worker of {self.address or 'a local cluster'}"
                failed = _failed(index[future.key], where, err)
                raise failed from failed.__cause__
            if on_result is not None:
                on_result(index[future.key], future.result())
        return client.gather(futures)

    def close(self) -> None:
        """Disconnect; shut down the local cluster if this executor started it."""
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def __enter__(self) -> Self:
        _ = self.client
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
