"""Background IDENTIFY + PLAN between digs, in a separate process, so the control loop never blocks.

The control loop owns a :class:`PlanningWorker`.  During CARRY/DUMP it ``submit``\\ s the dig just
finished (its :class:`~wlctl.soil.record.DigRecord` and the prior soil estimate); every cycle it
calls ``poll()``, which never blocks and returns at most one complete :class:`Result`.  The
worker process builds the :class:`~wlctl.planning.planner.Planner` once at start-up (~0.5 s,
CasADi), then per job runs its job function (:attr:`WorkerConfig.job`; by default
:func:`wlctl.control.worker.job.run`: :func:`~wlctl.soil.identify.identify` on the record, then the
next dig planned for the identified soil with a warm start).  One job is in flight at a time.

=====================  ==========================================================================
module                 what it holds
=====================  ==========================================================================
:mod:`.config`         :class:`WorkerConfig`, the comparison paths (:func:`baseline_paths`)
:mod:`.protocol`       the wire protocol: frames, the message table, both ends' pipe I/O
:mod:`.supervisor`     :class:`PlanningWorker` (start/submit/poll/settle/stop), the fault table, counters
:mod:`.child`          the worker process: start method, set-up (signals, BLAS threads, nice, affinity)
:mod:`.job`            the job as a pure function (identify + plan + baseline conversion)
=====================  ==========================================================================

Every module of this package but :mod:`.job` imports only the standard library at the top: the
spawned worker imports this package before it sets its thread limits, which must come before numpy
loads (:mod:`.child`).
"""

from .config import WorkerConfig, baseline_paths
from .result import Result
from .supervisor import COUNTERS, PlanningWorker

__all__ = ["COUNTERS", "PlanningWorker", "Result", "WorkerConfig", "baseline_paths"]
