"""The supervisor of the planning worker: :class:`PlanningWorker` owns the worker process (:mod:`.child`).

``start`` launches it, ``submit`` hands it one job at a time (held while the worker is not yet
ready), ``poll`` services it without blocking (pipe I/O, liveness, deadlines, restarts) and hands back
at most one :class:`Result`, ``settle`` waits for the job in flight, ``stop`` ends it.  Messages go
over the pipes of :mod:`.protocol`.  A job's ``options`` (a dict of plain data) go to the job
function as they are (``WorkerConfig.job``, :mod:`.config`): a test's job function misbehaves on
the jobs it is told to, without this module knowing how.

Faults (each reaction leaves the caller on its previous soil estimate and plan until a good result)
----------------------------------------------------------------------------------------------------
=================================  ===========================================================  ===================
fault                              reaction                                                     counter
=================================  ===========================================================  ===================
worker process dies (killed,       seen by the next ``poll`` (pipe EOF or exit status); a job   ``worker_died``;
crashed, exits)                    in flight comes back as a ``Result`` with ``error`` (exit    each respawn
                                   code / signal named); the worker is restarted after a        ``restarts``
                                   back-off ``backoff_s``·2^(k−1), capped at ``backoff_max_s``,
                                   k = failures since the last completed job
job late: running longer than      counted once when the deadline passes; the result is         ``late``
``timeout_s`` after it is sent     *accepted* when it arrives, with ``Result.late = True`` (the
                                   soil estimate is still the newest; the caller decides
                                   whether a plan is still usable for the coming dig)
job hung: running longer than      the worker is killed (SIGKILL), the job comes back with      ``hung_killed``
``kill_after_s``                   ``error``, restart with back-off as above
exception in identify, plan or     caught in the worker, returned as a ``Result`` with          ``job_failed``
the baseline conversion            ``error`` ("identify: …" / "plan: …" / "baseline NAME: …")
                                   and traceback; θ and
                                   the identification are kept if only planning failed; the
                                   worker stays alive
plan with ``success`` False        returned as is (fallback template arrays, status saying      ``plan_failed``
                                   why); the caller decides
identification not converged       returned as is (θ = best estimate, plan made for it)         ``identify_failed``
``submit`` while a job runs        refused, returns False                                       ``busy_refused``
``submit`` while the worker        accepted and held: sent when the worker is ready (a dig      ``held``
starts or restarts (not ready,     that ends before the worker is up is not lost); its
back-off)                          deadlines count from then; stop() fails it
``submit`` before ``start`` or     refused, returns False                                       ``not_ready_refused``
after ``stop``
start-up fails (Planner build      the worker reports ``fatal`` / is killed; ``last_error``     ``start_failed``
raises, no ``ready`` within        says why; restart with back-off as above
``startup_timeout_s``)
result for a job not in flight     discarded                                                    ``stale_discarded``
corrupt frame                      worker killed, treated as a death (job failed, restart)      ``protocol_error``
=================================  ===========================================================  ===================

Jobs lost to a dead or hung worker count under ``worker_died`` / ``hung_killed``, not
``job_failed`` (which counts exceptions the worker caught).  ``submitted`` and ``completed`` count
accepted jobs and results the worker delivered.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from . import process, result
from .config import WorkerConfig, check_path
from .protocol import ParentEnds, ProtocolError, frame, job_message
from .result import Result

if TYPE_CHECKING:  # runtime imports are local: the spawned worker must set its thread limits before numpy loads
    from ...soil.params import SoilParams
    from ...soil.record import DigRecord

log = logging.getLogger(__name__)

COUNTERS: tuple[str, ...] = (
    "submitted", "held", "completed", "busy_refused", "not_ready_refused", "late", "job_failed", "plan_failed",
    "identify_failed", "worker_died", "hung_killed", "start_failed", "restarts", "stale_discarded", "protocol_error",
)


@dataclass
class _Job:
    job_id: int | str
    submitted: float  # time.monotonic() of submit
    timeout_s: float
    frame: bytes | None = None  # the job's frame, held while no worker is ready (sent when one is)
    sent: float | None = None  # time.monotonic() the frame went to the worker: the deadlines count from here
    started: bool = False
    late: bool = False


class PlanningWorker:
    """Owns the worker process: ``start``, non-blocking ``submit`` / ``poll``, fault handling, ``stop``."""

    def __init__(self, config: WorkerConfig):
        self.config = config
        settings = config.planner_settings()  # load here: a bad planner file fails in the caller, not in the worker
        self.settings = settings
        self._plain = config.process_config(settings)
        self._counters = dict.fromkeys(COUNTERS, 0)
        self._proc = None
        self._ends: ParentEnds | None = None  # the pipes to the process (non-blocking)
        self._ready = False
        self._launched_at = 0.0
        self._expected_exit: str | None = None  # counter that already accounts for the coming exit
        self._job: _Job | None = None
        self._results: deque[Result] = deque()
        self._zombies: list = []
        self._failures = 0  # consecutive failures since the last completed job
        self._restart_at: float | None = None
        self._started = False
        self._stopped = False
        self.restart_delay_s = 0.0  # the last back-off applied
        self.last_error: str | None = None
        self.last_start_block_s: float | None = None  # how long Process.start() blocked the caller
        self.info: dict = {}  # the last ``ready`` message
        self.exitcode: int | None = None  # exit code of the process stop() ended
        self.last_exit: str | None = None  # how the last lost worker ended ("worker process N: killed by SIGKILL")

    # ------------------------------------------------------------------ public API

    @property
    def counters(self) -> dict[str, int]:
        return dict(self._counters)

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    @property
    def ready(self) -> bool:
        """The worker is up, has built its Planner and said so."""
        return self._proc is not None and self._ready and not self._ends.eof

    @property
    def busy(self) -> bool:
        """A job is in flight (submitted, no result handed back yet)."""
        return self._job is not None

    @property
    def job_started(self) -> bool:
        """The in-flight job has been taken up by the worker."""
        return self._job is not None and self._job.started

    def alive(self) -> bool:
        return self._proc is not None and not self._ends.eof and self._proc.is_alive()

    def start(self) -> "PlanningWorker":
        """Launch the worker process (returns at once; it reports ``ready`` after building its Planner)."""
        if self._proc is not None:
            raise RuntimeError("worker already started")
        self._stopped = False
        self._started = True
        self._restart_at = None
        self._launch()
        return self

    def submit(self, job_id: int | str, record: "DigRecord | None", prior: "SoilParams", *, information=None,
               alpha: float | None = None,
               x0=None, m_min: float | None = None, timeout_s: float | None = None, path: str | None = None,
               options: Mapping[str, Any] | None = None, horizon_s: float | None = None,
               warm_from: str | None = None) -> bool:
        """Queue IDENTIFY + PLAN of ``record`` from ``prior``; never blocks.  False (counted) if busy or stopped.
        ``record`` None is a re-plan inside the dig: PLAN only, for soil ``prior`` from ``x0`` over ``horizon_s``
        (s), warm-started from the worker's last re-plan, or from its last dig plan with ``warm_from`` "dig"
        (:func:`~wlctl.control.worker.job.run`).

        While the worker is starting or restarting (not yet ``ready``) the job is held (counted ``held``) and
        sent when it is ready, so a dig that ends before the worker is up is not lost; the deadlines
        (``timeout_s``, ``kill_after_s``) count from when the job is sent.

        ``information`` is the prior's information matrix (8×8, SI; None: unknown), for the MAP fit when the
        config's ``memory`` > 0.  ``alpha``, ``x0``, ``m_min`` override the config's pile slope and the planner's start state and
        minimum payload for this job; ``timeout_s`` overrides the lateness deadline; ``path`` the config's
        path (:mod:`.config`); ``options`` (plain data) go to the job function as they are.
        """
        if not isinstance(job_id, (int, str)) or isinstance(job_id, bool):
            raise TypeError(f"job_id must be an int or str, got {type(job_id).__name__}")
        if path is not None:
            check_path(path)  # the config's path was checked when the config was made
        if self._job is not None:
            self._counters["busy_refused"] += 1
            return False
        if self._stopped or not self._started:
            self._counters["not_ready_refused"] += 1
            return False
        message = job_message(
            job_id, record, prior, information, alpha=float(self.config.alpha if alpha is None else alpha),
            x0=None if x0 is None else [float(v) for v in x0], m_min=None if m_min is None else float(m_min),
            horizon_s=None if horizon_s is None else float(horizon_s), warm_from=warm_from,
            path=self.config.path if path is None else path, options=None if options is None else dict(options))
        self._job = _Job(job_id, time.monotonic(), float(self.config.timeout_s if timeout_s is None else timeout_s),
                         frame=frame(message))
        self._counters["submitted"] += 1
        if self.ready:
            self._send_job()
        else:
            self._counters["held"] += 1
        return True

    def poll(self) -> Result | None:
        """Service the worker (I/O, liveness, deadlines, restart) without blocking; at most one result."""
        self._step()
        return self._results.popleft() if self._results else None

    def wait_ready(self, timeout: float) -> bool:
        """Block (sleeping 10 ms steps) until the worker is ready; for start-up and tests, not the loop."""
        return self._block(lambda: self.ready, timeout, 0.01)

    def settle(self, timeout: float) -> bool:
        """Block (sleeping 2 ms steps) until the job in flight has its result, *without* handing it over: the
        next ``poll`` returns it.  True if no job is in flight any more.  For virtual-time replay, not the loop."""
        return self._block(lambda: not self.busy, timeout, 0.002)

    def wait_result(self, timeout: float) -> Result | None:
        """Block (sleeping 10 ms steps) until a result; for tools and tests, not the loop."""
        self._block(lambda: bool(self._results), timeout, 0.01)
        return self._results.popleft() if self._results else None

    def stop(self, timeout: float | None = None) -> int | None:
        """Ask the worker to exit, wait up to ``timeout`` (default ``stop_timeout_s``), then terminate, then kill.

        Idempotent.  Returns the worker's exit code (0 = clean; None if no process was running).  A job the
        worker finishes meanwhile is delivered by the next ``poll``; one it does not finish is reported failed.
        """
        if self._stopped:
            return self.exitcode
        self._stopped = True
        self._restart_at = None
        timeout = self.config.stop_timeout_s if timeout is None else timeout
        if self._proc is not None:
            self._end_process(time.monotonic() + timeout)
        for zombie in self._zombies:
            zombie.join(0.5)
        self._reap()
        return self.exitcode

    def __enter__(self) -> "PlanningWorker":
        if self._proc is None:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ internals

    def _block(self, done, timeout: float, step_s: float) -> bool:
        """Service the worker every ``step_s`` (s) until ``done()`` (True) or ``timeout`` (s) has passed (False)."""
        deadline = time.monotonic() + timeout
        while True:
            self._step()
            if done():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(step_s)

    def _end_process(self, deadline: float) -> None:
        """stop(): end the process (:func:`.process.end`), take its last messages, fail a job it did not finish."""
        self.exitcode = process.end(self._proc, self._ends, deadline)
        try:
            self._handle_messages()
        except ProtocolError:
            self._counters["protocol_error"] += 1
        if self._job is not None:
            self._fail_job(f"worker stopped before job {self._job.job_id!r} finished")
        self._release()

    def _launch(self) -> None:
        self._proc, self._ends, self.last_start_block_s = process.launch(self.config.start_method, self._plain)
        self._ready = False
        self._expected_exit = None
        self._launched_at = time.monotonic()

    def _step(self) -> None:
        if self._proc is not None:
            self._service()
        elif self._restart_at is not None and not self._stopped and time.monotonic() >= self._restart_at:
            self._restart_at = None
            self._counters["restarts"] += 1
            try:
                self._launch()
                log.warning("planning worker restarted (pid %s)", self._proc.pid)
            except Exception as exc:  # noqa: BLE001 - e.g. EAGAIN from fork: try again later
                self.last_error = f"cannot start the worker: {type(exc).__name__}: {exc}"
                self._counters["start_failed"] += 1
                self._schedule_restart()
        if self._zombies:
            self._reap()

    def _reap(self) -> None:
        """Collect lost workers whose exit status has arrived (waitpid WNOHANG: never blocks)."""
        alive = []
        for zombie in self._zombies:
            if zombie.is_alive():
                alive.append(zombie)
            else:
                self.last_exit = f"worker process {zombie.pid}: {process.describe_exit(zombie.exitcode)}"
                log.warning("planning worker reaped: %s", self.last_exit)
        self._zombies = alive

    def _service(self) -> None:
        proc = self._proc
        exited = not proc.is_alive()  # waitpid(WNOHANG): look before reading, so no message sent before death is missed
        self._ends.flush()
        self._ends.drain()
        try:
            self._handle_messages()
        except ProtocolError as exc:
            self._counters["protocol_error"] += 1
            self._expected_exit = "protocol_error"
            proc.kill()
            self._lost(f"protocol error from the worker: {exc}")
            return
        if self._proc is None:  # a handler already dealt with the process
            return
        if exited or self._ends.eof:
            self._lost(None)
            return
        now = time.monotonic()
        if not self._ready and now - self._launched_at > self.config.startup_timeout_s:
            self._counters["start_failed"] += 1
            self._expected_exit = "start_failed"
            proc.kill()
            self._lost(f"worker not ready within startup_timeout_s = {self.config.startup_timeout_s} s")
            return
        self._check_deadlines(now)

    def _check_deadlines(self, now: float) -> None:
        """Count the job in flight late once past ``timeout_s``; kill the worker once past ``kill_after_s``."""
        job = self._job
        if job is None or job.sent is None:
            return
        elapsed = now - job.sent
        if not job.late and elapsed > job.timeout_s:
            job.late = True
            self._counters["late"] += 1
            log.warning("planning job %r late: %.2f s > timeout %.2f s", job.job_id, elapsed, job.timeout_s)
        kill_after = self.config.kill_after_s
        if kill_after is not None and elapsed > kill_after:
            self._counters["hung_killed"] += 1
            self._expected_exit = "hung_killed"
            self._proc.kill()
            self._lost(f"job {job.job_id!r} hung: running {elapsed:.1f} s > kill_after_s = {kill_after} s; worker killed")

    def _send_job(self) -> None:
        """Send the held job's frame to the (ready) worker."""
        job = self._job
        job_frame, job.frame, job.sent = job.frame, None, time.monotonic()
        self._ends.send(job_frame)

    def _handle_messages(self) -> None:
        for message in self._ends.messages():
            kind = message["type"]
            if kind == "ready":
                self._ready = True
                self.info = {k: v for k, v in message.items() if k != "type"}
                log.info("planning worker ready: %s", self.info)
                if self._job is not None and self._job.frame is not None:
                    self._send_job()
            elif kind == "fatal":
                self.last_error = f"worker start-up failed: {message.get('error')}"
                self._counters["start_failed"] += 1
                self._expected_exit = "start_failed"
                log.error("%s\n%s", self.last_error, message.get("traceback", ""))
            elif kind == "started":
                if self._job is not None and self._job.job_id == message.get("job_id"):
                    self._job.started = True
            elif kind == "result":
                self._on_result(message)
            else:
                raise ProtocolError(f"unknown message type {kind!r}")

    def _on_result(self, message: dict) -> None:
        job = self._job
        if job is None or job.job_id != message.get("job_id"):
            self._counters["stale_discarded"] += 1
            return
        now = time.monotonic()
        if not job.late and now - job.sent > job.timeout_s:
            job.late = True
            self._counters["late"] += 1
        res = result.from_message(job.job_id, message, now - job.submitted, job.late)
        self._job = None
        self._failures = 0  # the worker delivered: it is healthy, back-off starts over
        self._counters["completed"] += 1
        if res.error is not None:
            self._counters["job_failed"] += 1
            self.last_error = res.error
            log.warning("planning job %r failed: %s", job.job_id, res.error)
        plan, identification = message.get("plan"), message.get("identification")
        if plan is not None and not plan["success"]:
            self._counters["plan_failed"] += 1
        if identification is not None and not identification.get("success", True):
            self._counters["identify_failed"] += 1
        self._results.append(res)

    def _fail_job(self, why: str) -> None:
        job = self._job
        self._job = None
        self._results.append(result.lost(job.job_id, time.monotonic() - job.submitted, job.late, why))

    def _lost(self, why: str | None) -> None:
        """The worker is gone (or being killed): report the job in flight, release, schedule a restart."""
        proc = self._proc
        code = proc.exitcode
        if why is None:
            why = f"worker process {proc.pid} died ({process.describe_exit(code)})"
            if self._expected_exit == "start_failed" and self.last_error:
                why = f"{self.last_error}; worker process {proc.pid} exited ({process.describe_exit(code)})"
        if self._expected_exit is None:
            self._counters["worker_died"] += 1
        self.last_error = why
        log.warning("planning worker lost: %s", why)
        if self._job is not None and self._job.frame is None:  # a held job waits for the restarted worker
            self._fail_job(f"{why} while running job {self._job.job_id!r}")
        if code is None:
            proc.kill()  # EOF before the exit status: make sure it goes, reap it later
            self._zombies.append(proc)
        else:
            self.last_exit = f"worker process {proc.pid}: {process.describe_exit(code)}"
        self._release()
        if not self._stopped:
            self._schedule_restart()

    def _release(self) -> None:
        if self._ends is not None:
            self._ends.close()
        self._proc = self._ends = None
        self._ready = False

    def _schedule_restart(self) -> None:
        self._failures += 1
        delay = min(self.config.backoff_max_s, self.config.backoff_s * 2 ** (self._failures - 1))
        self.restart_delay_s = delay
        self._restart_at = time.monotonic() + delay
