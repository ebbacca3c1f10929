"""Re-planning inside the dig: the loop's side of the worker's re-plans (docs/control.md, "Re-planning inside the dig").

Every ``replan_period`` (s) of a dig the :class:`~wlctl.control.dig.DigController` asks for a re-plan from the
setpoint's state over the time left (:meth:`~wlctl.control.dig.DigController.replan_request`).  :class:`Replanner`
sends it to the planning worker (PLAN only: :func:`wlctl.control.worker.job.run` with no record), holds the result
when it comes back, and at the request's due time, ``replan_delay`` after it was asked for, hands it to the dig
controller to join into the stream (:meth:`~wlctl.control.dig.DigController.join_replan`), or tells it the result is
not back (late).  Joining at a fixed delay, not when the result happens to arrive, makes a dig the same however long
the worker takes within the delay, in real time and in virtual time (the demo waits for a result before its due
cycle: :attr:`Replanner.due`).  The loop never waits: a re-plan not back at its due time is dropped, and one that the
worker cannot take (not up, busy with the last dig's job, or with a late re-plan) is not sent; both are counted by
the dig controller, and the dig goes on with the plan it follows.
"""

from __future__ import annotations

import logging
from collections import deque

from .dig import ReplanRequest

log = logging.getLogger(__name__)

#: Job ids of re-plans start with this (the dig jobs' ids are the digs' numbers).
JOB_PREFIX = "replan-"
#: The latencies kept (:attr:`Replanner.latencies_s`).
LATENCIES_KEPT = 2000


class Replanner:
    """The re-plan in flight between the loop's dig controller and its planning worker; ``alpha`` (rad) the slope of
    the planner's linear pile."""

    def __init__(self, alpha: float):
        self.alpha = float(alpha)
        self._request: ReplanRequest | None = None  # asked for, not yet due
        self._request_id: str | None = None  # its job id
        self._result = None  # its result, back before the due time
        self._job_id: str | None = None  # the re-plan the worker is running (it may outlive its request)
        self._sent = 0
        self._sent_dig: int | None = None  # the dig whose re-plan was sent last (its first starts from the dig plan)
        #: s, submit → result handed back (the worker's Result.total_s) of the latest re-plans, late ones included
        self.latencies_s: deque[float] = deque(maxlen=LATENCIES_KEPT)

    @property
    def due(self) -> float | None:
        """s on the loop's clock: when the re-plan asked for is joined (None: none is)."""
        return self._request.due if self._request is not None else None

    @property
    def in_worker(self) -> bool:
        """The worker is running a re-plan: the dig's job must wait for it (:meth:`owns`)."""
        return self._job_id is not None

    def owns(self, result) -> bool:
        """True if ``result`` is a re-plan's (this loop's or a late one): it is taken here, not as a dig's."""
        return isinstance(result.job_id, str) and result.job_id.startswith(JOB_PREFIX)

    def take(self, result) -> None:
        """A re-plan's result from the worker: held for its due time, or dropped if its request is gone (late)."""
        self.latencies_s.append(float(result.total_s))
        if result.job_id == self._job_id:
            self._job_id = None
        if self._request is not None and result.job_id == self._request_id and self._result is None:
            self._result = result
        else:
            log.info("re-plan %r came back after its due time: dropped", result.job_id)

    def join_due(self, now: float, dig) -> None:
        """Once the request's due time has come: hand its result (None: not back) to ``dig`` to join."""
        if self._request is None or now < self._request.due:
            return
        request, result = self._request, self._result
        self._request = self._result = None
        dig.join_replan(request, result)

    def ask(self, now: float, dig, worker) -> None:
        """Send the dig controller's re-plan request of this cycle, if it has one and ``worker`` (None: none) can take
        it now (it is up and idle: a re-plan is never held for a worker that is starting or restarting).  A dig's first
        re-plan sent starts from the worker's dig plan, the others from its last re-plan."""
        request = dig.replan_request(now)
        if request is None:
            return
        if worker is None or self._request is not None or not worker.ready or worker.busy:
            dig.replan_refused()
            return
        self._sent += 1
        job_id = f"{JOB_PREFIX}{request.dig}-{self._sent}"
        first = request.dig != self._sent_dig
        if not worker.submit(job_id, None, dig.soil, alpha=self.alpha, x0=request.x0, m_min=request.m_min,
                                  horizon_s=request.horizon_s, warm_from="dig" if first else None, path="optimal"):
            dig.replan_refused()
            return
        self._sent_dig = request.dig
        self._request, self._result, self._job_id, self._request_id = request, None, job_id, job_id
