"""Running one function over many jobs: in this process, in a pool of worker processes, or on Dask
distributed (a running scheduler or a LocalCluster). All or nothing: the first failure cancels the rest and
is raised with a note naming its job. Below the evaluation and the campaign, which both run seeds on it.

``progress(n)`` is told of ``n`` more jobs done (0 once the work has started), for a front-end's bar.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from typing import TYPE_CHECKING, TypeVar

from tools.errors import InputError

if TYPE_CHECKING:
    from distributed import Client

J = TypeVar("J")
R = TypeVar("R")
Progress = Callable[[int], None]


class SchedulerError(InputError):
    """A Dask scheduler that cannot be reached, or a local cluster of no workers."""


def _tell(progress: Progress | None, n: int) -> None:
    if progress is not None:
        progress(n)


def _noted(fn: Callable[[J], R], job: J, note: Callable[[J], str]) -> R:
    try:
        return fn(job)
    except Exception as exc:
        exc.add_note(note(job))
        raise


def run_in_processes(fn: Callable[[J], R], jobs: Sequence[J], workers: int, *, note: Callable[[J], str],
                     progress: Progress | None = None) -> list[R]:
    """``fn`` of every job, ``workers`` processes at a time (1, or a single job: in this process); results in
    job order. ``fn`` and the jobs must pickle (module-level function, plain data)."""
    results: dict[int, R] = {}
    if workers <= 1 or len(jobs) <= 1:
        _tell(progress, 0)
        for i, job in enumerate(jobs):
            results[i] = _noted(fn, job, note)
            _tell(progress, 1)
        return [results[i] for i in range(len(jobs))]
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
        # every worker is forked by the submits, before a progress bar's monitor thread exists
        futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
        _tell(progress, 0)
        pending = set(futures)
        while pending:
            done, pending = wait(pending, return_when=FIRST_EXCEPTION)
            for f in done:
                i = futures[f]
                exc = f.exception()
                if exc is not None:
                    for p in pending:
                        p.cancel()
                    exc.add_note(note(jobs[i]))
                    raise exc
                results[i] = f.result()
                _tell(progress, 1)
    return [results[i] for i in range(len(jobs))]


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int, *,
                warn: Callable[[str], None] | None = None) -> Iterator[Client]:
    """A Dask client on ``scheduler``, or on a LocalCluster of ``workers`` processes on 127.0.0.1 (no
    dashboard: nothing listens beyond this machine), closed on the way out whatever happens. ``warn`` is told
    when the scheduler has no workers yet (the tasks wait for one)."""
    from distributed import Client, LocalCluster  # distributed is an analysis extra, loaded when used

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as e:
            raise SchedulerError(f"scheduler {scheduler}: cannot connect: {e}") from None
        with client:
            if not client.scheduler_info().get("workers") and warn is not None:
                warn(f"scheduler {scheduler} has no workers yet; the tasks wait for one")
            yield client
        return
    if workers < 1:
        raise SchedulerError(f"workers {workers}: at least 1")
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        yield client


def run_on_dask(fn: Callable[[J], R], jobs: Sequence[J], scheduler: str, workers: int, *,
                note: Callable[[J], str], progress: Progress | None = None,
                warn: Callable[[str], None] | None = None) -> list[R]:
    """``fn`` of every job on Dask (``scheduler``: a running one's address, or ``local``: a LocalCluster of
    ``workers``), results in job order; the first failure cancels the rest, as the process pool does."""
    from distributed import as_completed  # the analysis extra, loaded when used

    results: dict[int, R] = {}
    with dask_client(None if scheduler == "local" else scheduler, workers, warn=warn) as client:
        futures = {client.submit(fn, job, pure=False): i for i, job in enumerate(jobs)}
        _tell(progress, 0)
        for fut in as_completed(futures):
            i = futures[fut]
            if fut.status != "finished":
                exc = fut.exception()
                client.cancel(list(futures))
                exc.add_note(note(jobs[i]))
                raise exc
            results[i] = fut.result()
            _tell(progress, 1)
    return [results[i] for i in range(len(jobs))]
