"""The planning worker's process: its start method, its set-up, and its loop over jobs (:func:`main`).

Start method: ``spawn`` (default; ``forkserver`` allowed, ``fork`` refused)
------------------------------------------------------------------------------------------------
``fork`` would clone the control process as it is at that moment: its threads vanish in the child
while the locks they held (logging, python-can's bus and notifier, the allocator, OpenBLAS/OpenMP
thread pools, CasADi's plugin loader) stay locked, so the child can deadlock at random; it also
inherits the loop's CAN sockets and file descriptors.  ``spawn`` starts a fresh interpreter that
imports only this package (stdlib imports at the top) and then numpy/scipy/CasADi itself, so the
CasADi state of the worker is built from scratch in a single-threaded process, and the parent
never needs to import CasADi for the worker.  The cost is interpreter start + imports (~0.5 s)
once per process start, i.e. at controller start and after a crash, both far off the 10 ms path.
``Process.start()`` itself blocks the parent only for the fork/exec (a few ms; measured and kept
in ``last_start_block_s``).  ``forkserver`` forks from a clean single-threaded server and is also
safe; it is accepted for deployments that want it.  Because of ``spawn`` the program that creates a
worker must guard its entry point (``if __name__ == "__main__":``), as console scripts do.  The
spawned interpreter gets the parent's ``sys.path`` (multiprocessing's preparation data), so a job
function (``WorkerConfig.job``) is found where the parent would find it.

Set-up
------
Before importing numpy the worker sets OPENBLAS/OMP/MKL_NUM_THREADS to ``blas_threads`` (default
1; effective when the parent's ``__main__`` does not import numpy at top level, reported in
``ready``), returns to the normal scheduling policy if it inherited a real-time one (the control
process may run under SCHED_FIFO), lowers its priority by ``nice`` (default 10) and, if ``cpus`` is given, pins itself to
those cores, so that on the 2-core gateway it competes with the loop as little as possible.  It
ignores SIGINT: Ctrl-C goes to the control process, whose clean shutdown calls ``stop()``.  Then it
imports the job function, builds the Planner, loads the identification's compiled library (building it if the cache
has none: about 0.4 s, :mod:`wlctl.compiled`) and reports ``ready`` (or ``fatal``, and exits with 1).

Jobs
----
Per ``job`` message: ``started``, then the job function's result (:mod:`.job`), framed whole; a
result that cannot be pickled comes back as an error.  A job function should not raise: an
exception ends the process, which the supervisor handles as a death.  ``stop`` or EOF ends the loop
and the process (exit code 0).
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
import time
import traceback
from collections import deque
from collections.abc import Callable

from . import protocol
from .config import WorkerConfig, settings_from_plain


def setup_process(cfg: dict) -> bool:
    """Signals, thread limits, priority, affinity.  True if the BLAS thread limit could take effect."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:  # a control process under SCHED_FIFO (drivers/wlctl.service) must not pass it on: the worker is best effort
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    applied = False
    if cfg["blas_threads"] is not None:
        for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[name] = str(cfg["blas_threads"])
        applied = "numpy" not in sys.modules
    if cfg["nice"]:
        try:
            os.nice(cfg["nice"])
        except OSError:
            pass
    if cfg["cpus"]:
        try:
            os.sched_setaffinity(0, cfg["cpus"])
        except (AttributeError, OSError):
            pass
    return applied


def load_job(name: str) -> Callable:
    """The job function named ``"module:function"`` (``WorkerConfig.job``)."""
    module, _, function = name.partition(":")
    return getattr(importlib.import_module(module), function)


def _context(cfg: dict):
    """The process's :class:`~wlctl.control.worker.job.JobContext` (the Planner, a CasADi build, and the options), and
    how it evaluates the identification's Jacobians: its compiled library is loaded here, built first if the cache
    has none (:mod:`wlctl.compiled`), so that no job waits for a compiler."""
    from ...planning.planner import Planner
    from ...soil import derivatives
    from .job import JobContext

    options = WorkerConfig(w=cfg["w"], b=cfg["b"], alpha=cfg["alpha"], rule=cfg["rule"], fixed=tuple(cfg["fixed"]),
                           starts=cfg["starts"], seed=cfg["seed"], refine=cfg["refine"],
                           memory=cfg["memory"]).identify_options()
    planner = Planner(settings_from_plain(cfg["planner"]), cfg["w"], cfg["b"], cfg["solver"])
    return JobContext(planner=planner, options=options, w=cfg["w"], b=cfg["b"]), derivatives.evaluation()


def _result_frame(job: Callable, context, message: dict) -> bytes:
    """The ``result`` frame of one job; an unpicklable result comes back as an error."""
    result = {"type": "result", "job_id": message["job_id"], **job(context, message)}
    try:
        return protocol.frame(result)
    except Exception as exc:  # noqa: BLE001 - an unpicklable result must still come back, as an error
        return protocol.frame({"type": "result", "job_id": message["job_id"], "theta": None, "identification": None,
                               "plan": None, "identify_s": result.get("identify_s"), "plan_s": result.get("plan_s"),
                               "error": f"result not picklable: {type(exc).__name__}: {exc}",
                               "traceback": traceback.format_exc()})


def _serve(job: Callable, context, jobs_fd: int, results_fd: int) -> None:
    """Run jobs until ``stop`` or EOF."""
    buffer, pending = bytearray(), deque()
    while True:
        message = protocol.receive(jobs_fd, buffer, pending)
        if message is None or message["type"] == "stop":
            return
        if message["type"] != "job":
            continue
        protocol.send(results_fd, {"type": "started", "job_id": message["job_id"]})
        protocol.write_all(results_fd, _result_frame(job, context, message))


def main(cfg: dict, jobs_conn, results_conn) -> None:
    """Entry point of the worker process (module level, so ``spawn`` can import it); ``cfg``:
    :meth:`WorkerConfig.process_config`."""
    t_start = time.perf_counter()
    blas_applied = setup_process(cfg)
    jobs_fd, results_fd = jobs_conn.fileno(), results_conn.fileno()
    os.set_blocking(jobs_fd, True)
    os.set_blocking(results_fd, True)
    try:
        job = load_job(cfg["job"])
        context, evaluation = _context(cfg)
    except Exception as exc:  # noqa: BLE001 - report why, then exit non-zero
        try:
            protocol.send(results_fd, {"type": "fatal", "error": f"{type(exc).__name__}: {exc}",
                                       "traceback": traceback.format_exc()})
        except OSError:
            pass
        sys.exit(1)
    try:
        protocol.send(results_fd, {"type": "ready", "pid": os.getpid(), "build_s": float(context.planner.build_time_s),
                                   "startup_s": time.perf_counter() - t_start, "solver": context.planner.solver,
                                   "blas_threads_applied": blas_applied, "identify_evaluation": evaluation})
        _serve(job, context, jobs_fd, results_fd)
    except BrokenPipeError:
        pass  # the parent is gone: nothing left to report to
