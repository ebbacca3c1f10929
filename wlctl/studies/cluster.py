"""Run study work items on a dask.distributed cluster: local worker processes by default, or the cluster
of ``--scheduler tcp://HOST:8786``.  One code path for both: a :class:`dask.distributed.Client`.

A work item is a :class:`Item`: a picklable *top-level* function and its arguments.  Workers import wlctl
(it must be installed on a remote cluster's workers) and run the item through :func:`run_item`, which
catches its exception (a failed item is reported, the run goes on) and measures its wall time.

Worker processes, local cluster:

* one thread per worker and one BLAS/OpenMP thread (``OMP/OPENBLAS/MKL_NUM_THREADS=1``, set in the
  nanny's pre-spawn environment, so it holds before numpy loads);
* *not daemonic* (``distributed.worker.daemon = False``): the energy study's closed loop starts the
  planning worker process (:mod:`wlctl.control.worker`), and a daemonic process cannot have children.

A remote cluster's workers need the same: start them with ``OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
MKL_NUM_THREADS=1 DASK_DISTRIBUTED__WORKER__DAEMON=False dask worker tcp://HOST:8786 --nthreads 1``.
"""

from __future__ import annotations

import logging
import os
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

from .progress import StageProgress

#: Thread limits of every worker process (BLAS/OpenMP: one thread per worker).
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass(frozen=True)
class Item:
    """One unit of work: ``fn(*args)`` on a worker.  ``study`` groups items; ``label`` names it in errors;
    higher ``priority`` runs first (long items first keeps both cores busy to the end)."""

    study: str
    label: str
    fn: Callable
    args: tuple = ()
    priority: int = 0


@dataclass(frozen=True)
class ItemResult:
    """What came back: the value (None if the item raised), the error text, the item's wall time (s)."""

    label: str
    value: object = None
    error: str | None = None
    wall_s: float = 0.0
    worker_pid: int = 0

    @property
    def ok(self) -> bool:
        return self.error is None


def run_item(label: str, fn: Callable, args: tuple) -> ItemResult:
    """Executed on a worker: ``fn(*args)`` with its exception caught and its wall time measured."""
    t0 = time.perf_counter()
    try:
        value, error = fn(*args), None
    except Exception as exc:  # a failed item is reported with the study's outputs; the others go on
        value = None
        error = f"{type(exc).__name__}: {exc}\n{''.join(traceback.format_exc(limit=4))}"
    return ItemResult(label, value, error, time.perf_counter() - t0, os.getpid())


@contextmanager
def client(workers: int = 2, scheduler: str | None = None) -> Iterator:
    """A dask Client: of the cluster at ``scheduler``, or of a LocalCluster of ``workers`` processes."""
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler, timeout="30s") as c:
            yield c
        return
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    os.environ.update(ONE_THREAD)  # inherited by the spawned workers as well
    overrides = {"distributed.worker.daemon": False,
                 "distributed.nanny.pre-spawn-environ": {**dask.config.get("distributed.nanny.pre-spawn-environ", {}),
                                                         **ONE_THREAD}}
    with dask.config.set(overrides), \
            LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                         silence_logs=logging.CRITICAL) as cluster, Client(cluster) as c:
        yield c


def execute(dask_client, items: Sequence[Item], progress: StageProgress | None = None,
            on_study_done: Callable[[str, list[ItemResult]], None] | None = None) -> dict[str, list[ItemResult]]:
    """Run ``items`` on the cluster; results per study in item order.  ``on_study_done(study, results)`` is
    called (on the client) as soon as all of a study's items are back, so its outputs are written while the
    other studies still run."""
    from dask.distributed import as_completed

    futures = {}
    for index, item in enumerate(items):
        future = dask_client.submit(run_item, item.label, item.fn, item.args, pure=False, priority=item.priority,
                                    key=f"{item.study}-{index}-{os.urandom(4).hex()}")
        futures[future] = (index, item)
    slots: dict[str, dict[int, ItemResult]] = {item.study: {} for item in items}
    remaining = {study: sum(1 for it in items if it.study == study) for study in slots}
    results: dict[str, list[ItemResult]] = {}
    for future in as_completed(futures):
        index, item = futures[future]
        try:
            result = future.result()
        except Exception as exc:  # the worker died or the result could not be unpickled
            result = ItemResult(item.label, None, f"{type(exc).__name__}: {exc}")
        slots[item.study][index] = result
        remaining[item.study] -= 1
        if progress is not None:
            progress.item_done(item.study, result.ok)
        if remaining[item.study] == 0:
            results[item.study] = [slots[item.study][i] for i in sorted(slots[item.study])]
            if on_study_done is not None:
                on_study_done(item.study, results[item.study])
    return results
