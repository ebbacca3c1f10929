"""A worker process as its supervisor handles it: launched with its pipes, ended, and how it ended.

The process runs :func:`wlctl.control.worker.child.main`; the pipes are :mod:`.protocol`'s.
"""

from __future__ import annotations

import logging
import signal
import time

from . import child
from .protocol import ParentEnds, enlarge_pipe, frame

log = logging.getLogger(__name__)


def launch(start_method: str, cfg: dict):
    """Start a worker process with ``cfg`` (:meth:`~.config.WorkerConfig.process_config`).

    Returns (the ``multiprocessing`` Process, the parent's :class:`~.protocol.ParentEnds`, how long
    ``Process.start()`` blocked the caller in s)."""
    import multiprocessing

    ctx = multiprocessing.get_context(start_method)
    jobs_r, jobs_w = ctx.Pipe(duplex=False)
    results_r, results_w = ctx.Pipe(duplex=False)
    for conn in (jobs_w, results_w):
        enlarge_pipe(conn.fileno())
    proc = ctx.Process(target=child.main, args=(cfg, jobs_r, results_w), name="wlctl-planning-worker", daemon=True)
    t0 = time.perf_counter()
    try:
        proc.start()
    finally:
        block_s = time.perf_counter() - t0
        jobs_r.close()  # the worker has its own copies; ours must go or EOF would never show
        results_w.close()
    return proc, ParentEnds(jobs_w, results_r), block_s


def end(proc, ends: ParentEnds, deadline: float) -> int | None:
    """Send ``stop``, wait for the exit until ``deadline`` (time.monotonic(), s) reading what the worker still
    writes, then terminate, then kill.  Returns the exit code; the pipes stay open for the last messages."""
    if not ends.eof:
        ends.outbox += frame({"type": "stop"})
        ends.flush_until(deadline)
    while proc.is_alive() and time.monotonic() < deadline:
        ends.drain()  # keep the worker from blocking on a full result pipe
        proc.join(0.02)
    for stop in (proc.terminate, proc.kill):
        if not proc.is_alive():
            break
        log.warning("planning worker %s did not exit in time; %s", proc.pid, stop.__name__)
        stop()
        proc.join(1.0)
    ends.drain()
    return proc.exitcode


def describe_exit(code: int | None) -> str:
    """An exit code in words: "exit code 3", "killed by SIGKILL", "exit status not yet known"."""
    if code is None:
        return "exit status not yet known"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"
