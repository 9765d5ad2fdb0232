"""Independent jobs on one core, N worker processes, or a Dask distributed cluster.

:class:`Batch` maps a picklable top-level function over argument tuples and returns
the results in submission order, whatever order the workers finish in, so that a
caller summing them gets the same bits on ``--jobs 1``, ``--jobs N`` and ``--dask``.

``jobs == 1`` runs in this process (no pickling); ``jobs > 1`` a
:class:`concurrent.futures.ProcessPoolExecutor`; ``dask`` (a ``tcp://HOST:PORT``
scheduler address, or a ``distributed.Client``) a ``dask.distributed`` cluster, the
optional extra ``navkf[cluster]``. Worker-side caches (a log decoded once per worker)
live in the worker's module globals: each process keeps what it loaded.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from navkf.errors import ConfigError, NavkfError

__all__ = ["MAX_JOBS", "Batch"]

T = TypeVar("T")

MAX_JOBS = 256
"""More worker processes than this is a typo, not a machine."""


class Batch:
    """Runs ``fn(*args)`` for many ``args``; results in submission order (see module doc)."""

    def __init__(self, jobs: int = 1, dask: Any = None) -> None:
        if not 1 <= jobs <= MAX_JOBS:
            raise ConfigError(f"--jobs must be 1 .. {MAX_JOBS}, got {jobs}")
        self.jobs = jobs
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self._client: Any = None
        self._own_client = False
        if dask is not None:
            self._client, self._own_client = _dask_client(dask), isinstance(dask, str)

    def warm(self, fn: Callable[..., object], calls: Iterable[tuple[Any, ...]]) -> None:
        """Run ``fn(*args)`` for every ``args`` once on *every* worker, before any job
        (each worker loads its logs once; jobs then find them in its cache)."""
        calls = list(calls)
        if self._client is not None:
            self._client.run(_run_all, fn, calls)
        elif self.jobs > 1 and self._pool is None:
            # a worker meeting the others at the barrier takes no second task: one each,
            # so when all return, every worker has run its initializer (loaded the logs)
            context = multiprocessing.get_context("spawn")
            barrier = context.Barrier(self.jobs)
            self._pool = self._new_pool((fn, calls, barrier))
            for future in [self._pool.submit(_meet) for _ in range(self.jobs)]:
                future.result()
        elif self.jobs == 1:
            _run_all(fn, calls)

    def _new_pool(
        self, warm: tuple[Any, ...] | None = None
    ) -> concurrent.futures.ProcessPoolExecutor:
        # spawn: a fresh interpreter per worker (no forked locks, same on every OS)
        init: dict[str, Any] = {} if warm is None else {"initializer": _init, "initargs": warm}
        return concurrent.futures.ProcessPoolExecutor(
            self.jobs, mp_context=multiprocessing.get_context("spawn"), **init
        )

    @property
    def where(self) -> str:
        """For people: where the jobs run."""
        if self._client is not None:
            workers = len(self._client.scheduler_info().get("workers", {}))
            return f"Dask cluster at {self._client.scheduler.address} ({workers} workers)"
        if self.jobs > 1:
            return f"{self.jobs} worker processes"
        return "this process"

    def map(self, fn: Callable[..., T], calls: Iterable[tuple[Any, ...]]) -> list[T]:
        """``[fn(*args) for args in calls]``, run where this batch runs."""
        calls = list(calls)
        if self._client is not None:
            # pure=False: every call runs (a cached result would hide a worker's failure)
            futures = [self._client.submit(fn, *args, pure=False) for args in calls]
            results: list[T] = self._client.gather(futures)
            return results
        if self.jobs > 1:
            if self._pool is None:
                self._pool = self._new_pool()
            pool = self._pool
            return [f.result() for f in [pool.submit(fn, *args) for args in calls]]
        return [fn(*args) for args in calls]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._client is not None and self._own_client:
            self._client.close()
        self._client = None

    def __enter__(self) -> Batch:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _run_all(fn: Callable[..., object], calls: list[tuple[Any, ...]]) -> None:
    for args in calls:
        fn(*args)


_BARRIER: Any = None
_WARM_TIMEOUT_S = 3600.0


def _init(fn: Callable[..., object], calls: list[tuple[Any, ...]], barrier: Any) -> None:
    global _BARRIER
    _BARRIER = barrier
    _run_all(fn, calls)


def _meet() -> None:
    _BARRIER.wait(_WARM_TIMEOUT_S)


def _dask_client(dask: Any) -> Any:
    """A ``distributed.Client`` for an address (ours to close) or the one given."""
    if not isinstance(dask, str):
        return dask
    if not dask.startswith(("tcp://", "tls://")):
        raise ConfigError(f"--dask takes a scheduler address tcp://HOST:PORT, got {dask!r}")
    try:
        from distributed import Client  # the optional extra navkf[cluster]
    except ImportError as exc:
        raise NavkfError("--dask needs dask.distributed: pip install 'navkf[cluster]'") from exc
    try:
        return Client(dask, timeout=10, set_as_default=False)  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError) as exc:
        raise NavkfError(f"cannot reach the Dask scheduler at {dask}: {exc}") from exc
