"""Background IDENTIFY + PLAN between digs, in a separate process, so the control loop never blocks.

The control loop owns a :class:`PlanningWorker`.  During CARRY/DUMP it ``submit``\\ s the dig just
finished (its :class:`~wlctl.soil.record.DigRecord` and the prior soil estimate); every cycle it
calls ``poll()``, which never blocks and returns at most one complete :class:`Result`.  The
worker process builds the :class:`~wlctl.planning.planner.Planner` once at start-up (~0.5 s,
CasADi), then per job runs :func:`~wlctl.soil.identify.identify` on the record and plans the next
dig for the identified soil with a warm start.  One job is in flight at a time.

A job's ``path`` (``WorkerConfig.path``, or per job in ``submit``) is ``"optimal"`` (the planner's
plan, the default) or a comparison path of :mod:`wlctl.planning.comparison` (:func:`baseline_paths`:
``bezier_drive_curl``, ``bezier_dive``, ``linear``, ``stepwise``).  For a comparison path the
worker turns the optimal plan into that path (same start, exit and enclosed area,
:func:`~wlctl.planning.comparison.comparison_paths`) and its states
(:func:`~wlctl.planning.comparison.path_states`, 501 samples over the plan's horizon) and returns
those as the plan's t, x (u = None): a baseline for the controller to dig instead.  If the planner
found no optimal plan, its fallback is returned unconverted (``success`` False); if the conversion
fails, the result has ``error`` ("baseline NAME: …") and no plan, θ is kept.

Protocol
--------
Two one-way OS pipes (``multiprocessing.Pipe(duplex=False)``), one per direction.  Every message
is a frame: an 8-byte big-endian length, then a pickle of a dict of plain data (str, float, int,
bool, None, lists, dicts, float64 numpy arrays).  No CasADi object, dataclass or callable crosses
the boundary; the parent turns θ back into :class:`~wlctl.soil.params.SoilParams` itself.  The
parent's ends are non-blocking: ``submit`` queues the frame and writes what the pipe takes, the
rest goes out on the next ``poll``; ``poll`` reads whatever bytes are there and unpickles only
complete frames, so a worker that stalls half-way through a write cannot stall the loop, and a
result is handed over whole or not at all (atomic hand-back).

=======================  =========  =====================================================================
message                  direction  fields
=======================  =========  =====================================================================
``job``                  → worker   job_id (int | str), record {t, d, L_t, rho, alpha, W_load, F_T, F_N:
                                    float64 arrays}, prior {θ name: float}, alpha, x0 (6 floats | None),
                                    m_min (kg | None), path (str), inject (test hook | None)
``stop``                 → worker   (none): finish the current job, exit with code 0
``ready``                ← worker   pid, build_s (Planner build), startup_s (process start → ready),
                                    solver, blas_threads_applied
``fatal``                ← worker   error, traceback: start-up failed (the worker then exits with 1)
``started``              ← worker   job_id: the worker took the job off the pipe
``result``               ← worker   job_id, theta {name: float} | None, identification (IdentificationResult
                                    .as_json()) | None, plan {t, x, u: arrays (u None for a
                                    comparison path), json: Plan.as_json() (of the optimal plan),
                                    status, success, path: the path t, x follow} | None, identify_s,
                                    plan_s, error, traceback
=======================  =========  =====================================================================

Start method: ``spawn`` (default; ``forkserver`` allowed, ``fork`` refused)
------------------------------------------------------------------------------------------------
``fork`` would clone the control process as it is at that moment: its threads vanish in the child
while the locks they held (logging, python-can's bus and notifier, the allocator, OpenBLAS/OpenMP
thread pools, CasADi's plugin loader) stay locked, so the child can deadlock at random; it also
inherits the loop's CAN sockets and file descriptors.  ``spawn`` starts a fresh interpreter that
imports only this module (stdlib imports at the top) and then numpy/scipy/CasADi itself, so the
CasADi state of the worker is built from scratch in a single-threaded process, and the parent
never needs to import CasADi for the worker.  The cost is interpreter start + imports (~0.5 s)
once per process start, i.e. at controller start and after a crash, both far off the 10 ms path.
``Process.start()`` itself blocks the parent only for the fork/exec (a few ms; measured and kept
in ``last_start_block_s``).  ``forkserver`` forks from a clean single-threaded server and is also
safe; it is accepted for deployments that want it.  Because of ``spawn`` the program that creates a
worker must guard its entry point (``if __name__ == "__main__":``), as console scripts do.

Before importing numpy the worker sets OPENBLAS/OMP/MKL_NUM_THREADS to ``blas_threads`` (default
1; effective when the parent's ``__main__`` does not import numpy at top level, reported in
``ready``), returns to the normal scheduling policy if it inherited a real-time one (the control
process may run under SCHED_FIFO), lowers its priority by ``nice`` (default 10) and, if ``cpus`` is given, pins itself to
those cores, so that on the 2-core gateway it competes with the loop as little as possible.  It
ignores SIGINT: Ctrl-C goes to the control process, whose clean shutdown calls ``stop()``.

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

Test hook: ``submit(..., inject=...)`` makes the worker misbehave on that job: ``"raise"`` (an
exception in the identify stage), ``"raise_plan"`` (in the plan stage, after identification),
``"raise_baseline"`` (in the conversion to a comparison path, after planning; only for such a path),
``"sleep:S"`` (sleep S seconds before identifying), ``"exit:C"`` (``os._exit(C)``, a crash).
"""

from __future__ import annotations

import errno
import logging
import os
import pickle
import select
import signal
import struct
import sys
import time
import traceback
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # runtime imports are local: the spawned worker must set its thread limits before numpy loads
    import numpy as np

    from ..planning.settings import PlannerSettings
    from ..soil.params import SoilParams
    from ..soil.record import DigRecord

log = logging.getLogger(__name__)

START_METHODS: tuple[str, ...] = ("spawn", "forkserver")
RECORD_COLUMNS: tuple[str, ...] = ("t", "d", "L_t", "rho", "alpha", "W_load", "F_T", "F_N")
COUNTERS: tuple[str, ...] = (
    "submitted", "held", "completed", "busy_refused", "not_ready_refused", "late", "job_failed", "plan_failed",
    "identify_failed", "worker_died", "hung_killed", "start_failed", "restarts", "stale_discarded", "protocol_error",
)
_HEADER = struct.Struct("!Q")
_MAX_FRAME = 1 << 28  # 256 MiB: anything larger is a corrupt length
_PIPE_SIZE = 1 << 20  # ask Linux for 1 MiB pipes so a whole record or result fits in one write


@dataclass(frozen=True)
class WorkerConfig:
    """What the worker needs: machine (w, b in m), pile slope alpha (rad), planner settings, identification options, fault limits (s)."""

    w: float
    b: float
    alpha: float
    planner: Any = None  # PlannerSettings, or a path to a planner TOML; None = packaged configs/planner.toml
    solver: str | None = None  # None = the settings' solver
    rule: str = "min_n_gamma"
    fixed: tuple[str, ...] = ()
    starts: int = 1
    seed: int = 0
    refine: bool = True
    timeout_s: float = 10.0  # a job still running this long after submit is late
    kill_after_s: float | None = 60.0  # a job still running this long is hung: kill and restart the worker
    start_method: str = "spawn"
    startup_timeout_s: float = 60.0  # process start → ready
    stop_timeout_s: float = 5.0  # stop(): wait this long for a clean exit before terminate/kill
    backoff_s: float = 0.5  # restart delay after the first failure, doubled per further failure
    backoff_max_s: float = 30.0
    nice: int = 10  # added to the worker's nice value (lower priority than the loop)
    cpus: tuple[int, ...] | None = None  # pin the worker to these cores
    blas_threads: int | None = 1  # OPENBLAS/OMP/MKL_NUM_THREADS in the worker; None = leave as is
    path: str = "optimal"  # the path jobs return: "optimal" or one of baseline_paths() (module docstring)

    def __post_init__(self) -> None:
        object.__setattr__(self, "fixed", tuple(self.fixed))
        if self.cpus is not None:
            object.__setattr__(self, "cpus", tuple(int(c) for c in self.cpus))
        self.identify_options()  # validates rule, fixed, starts
        from ..soil.params import Environment

        Environment(w=float(self.w), b=float(self.b), alpha=float(self.alpha))  # validates w, b > 0 and alpha
        if self.start_method not in START_METHODS:
            why = " ('fork' is unsafe with CasADi and threads; see wlctl.control.worker)" if self.start_method == "fork" else ""
            raise ValueError(f"start_method must be one of {', '.join(START_METHODS)}, got {self.start_method!r}{why}")
        if not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {self.timeout_s}")
        if self.kill_after_s is not None and not self.kill_after_s >= self.timeout_s:
            raise ValueError(f"kill_after_s must be >= timeout_s ({self.timeout_s}), got {self.kill_after_s}")
        for name in ("startup_timeout_s", "stop_timeout_s", "backoff_max_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.backoff_s <= self.backoff_max_s:
            raise ValueError(f"need 0 <= backoff_s <= backoff_max_s, got {self.backoff_s}, {self.backoff_max_s}")
        if self.blas_threads is not None and self.blas_threads < 1:
            raise ValueError(f"blas_threads must be >= 1 or None, got {self.blas_threads}")
        _check_path(self.path)

    @classmethod
    def for_environment(cls, env, **kwargs) -> "WorkerConfig":
        """Config for an :class:`~wlctl.soil.params.Environment` (w, b, alpha)."""
        return cls(w=env.w, b=env.b, alpha=env.alpha, **kwargs)

    def identify_options(self):
        from ..soil.identify import IdentifyOptions

        return IdentifyOptions(rule=self.rule, fixed=tuple(self.fixed), starts=int(self.starts), seed=int(self.seed),
                               refine=bool(self.refine))

    def planner_settings(self) -> "PlannerSettings":
        from ..planning import settings as planner_settings

        if self.planner is None or isinstance(self.planner, (str, Path)):
            return planner_settings.load(self.planner)
        if isinstance(self.planner, planner_settings.PlannerSettings):
            return self.planner
        raise TypeError(f"planner must be PlannerSettings, a path or None, got {type(self.planner).__name__}")


@dataclass(frozen=True, eq=False)
class Result:
    """One job's outcome, handed back whole.  ``ok`` = no error and an optimal plan."""

    job_id: int | str
    theta: "SoilParams | None"  # identified soil (None if identification failed)
    identification: dict | None  # IdentificationResult.as_json()
    t: "np.ndarray | None"  # plan time, s [N+1]
    x: "np.ndarray | None"  # plan states [N+1, 6]
    u: "np.ndarray | None"  # plan inputs [N, 2]
    plan: dict | None  # Plan.as_json()
    plan_status: str | None
    plan_success: bool
    identify_s: float | None  # worker wall time of identify
    plan_s: float | None  # worker wall time of Planner.plan
    total_s: float  # submit → handed back by poll (parent clock)
    late: bool  # came back after timeout_s
    error: str | None
    traceback: str | None = None
    path: str | None = None  # the path t, x follow: "optimal" or a comparison path name (None: no plan)

    @property
    def ok(self) -> bool:
        return self.error is None and self.plan_success


@dataclass
class _Job:
    job_id: int | str
    submitted: float  # time.monotonic() of submit
    timeout_s: float
    frame: bytes | None = None  # the job's frame, held while no worker is ready (sent when one is)
    sent: float | None = None  # time.monotonic() the frame went to the worker: the deadlines count from here
    started: bool = False
    late: bool = False


class _ProtocolError(RuntimeError):
    pass


def _frame(message: dict) -> bytes:
    payload = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEADER.pack(len(payload)) + payload


def _split_frames(buffer: bytearray) -> list[dict]:
    """Unpickle and remove every complete frame at the front of ``buffer``."""
    messages = []
    while len(buffer) >= _HEADER.size:
        (size,) = _HEADER.unpack_from(buffer)
        if size > _MAX_FRAME:
            raise _ProtocolError(f"frame length {size} exceeds {_MAX_FRAME}")
        end = _HEADER.size + size
        if len(buffer) < end:
            break
        payload = bytes(buffer[_HEADER.size:end])
        del buffer[:end]
        try:
            message = pickle.loads(payload)
        except Exception as exc:  # noqa: BLE001 - any unpickling failure is a corrupt frame
            raise _ProtocolError(f"cannot unpickle a frame: {type(exc).__name__}: {exc}") from None
        if not isinstance(message, dict) or "type" not in message:
            raise _ProtocolError(f"frame is not a message: {type(message).__name__}")
        messages.append(message)
    return messages


def _enlarge_pipe(fd: int) -> None:
    try:
        import fcntl

        fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, _PIPE_SIZE)
    except (ImportError, AttributeError, OSError):
        pass  # not Linux or above /proc/sys/fs/pipe-max-size: the outbox handles partial writes


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "exit status not yet known"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def baseline_paths() -> tuple[str, ...]:
    """Names of the comparison paths (:mod:`wlctl.planning.comparison`) a job's plan can be turned into."""
    from ..planning.comparison import BEZIER_VARIANTS

    return (*BEZIER_VARIANTS, "linear", "stepwise")


def _check_path(path: str) -> None:
    if path != "optimal" and path not in baseline_paths():
        raise ValueError(f"path must be 'optimal' or one of {', '.join(baseline_paths())}, got {path!r}")


def _settings_plain(settings: "PlannerSettings") -> dict:
    return asdict(settings)


def _settings_from_plain(plain: dict) -> "PlannerSettings":
    from ..planning.settings import BucketModel, CheckTolerances, PlannerSettings

    return PlannerSettings(**{**plain, "bucket": BucketModel(**plain["bucket"]), "check": CheckTolerances(**plain["check"])})


class PlanningWorker:
    """Owns the worker process: ``start``, non-blocking ``submit`` / ``poll``, fault handling, ``stop``."""

    def __init__(self, config: WorkerConfig):
        self.config = config
        settings = config.planner_settings()  # load here: a bad planner file fails in the caller, not in the worker
        self.settings = settings
        self._plain = {
            "w": float(config.w), "b": float(config.b), "alpha": float(config.alpha), "solver": config.solver,
            "planner": _settings_plain(settings), "rule": config.rule, "fixed": list(config.fixed),
            "starts": int(config.starts), "seed": int(config.seed), "refine": bool(config.refine),
            "nice": int(config.nice), "cpus": list(config.cpus) if config.cpus is not None else None,
            "blas_threads": config.blas_threads,
        }
        self._counters = dict.fromkeys(COUNTERS, 0)
        self._proc = None
        self._jobs_conn = None  # parent's write end (non-blocking)
        self._results_conn = None  # parent's read end (non-blocking)
        self._inbox = bytearray()
        self._outbox = bytearray()
        self._eof = False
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
        return self._proc is not None and self._ready and not self._eof

    @property
    def busy(self) -> bool:
        """A job is in flight (submitted, no result handed back yet)."""
        return self._job is not None

    @property
    def job_started(self) -> bool:
        """The in-flight job has been taken up by the worker."""
        return self._job is not None and self._job.started

    def alive(self) -> bool:
        return self._proc is not None and not self._eof and self._proc.is_alive()

    def start(self) -> "PlanningWorker":
        """Launch the worker process (returns at once; it reports ``ready`` after building its Planner)."""
        if self._proc is not None:
            raise RuntimeError("worker already started")
        self._stopped = False
        self._started = True
        self._restart_at = None
        self._launch()
        return self

    def submit(self, job_id: int | str, record: "DigRecord", prior: "SoilParams", *, alpha: float | None = None,
               x0=None, m_min: float | None = None, timeout_s: float | None = None, path: str | None = None,
               inject: str | None = None) -> bool:
        """Queue IDENTIFY + PLAN of ``record`` from ``prior``; never blocks.  False (counted) if busy or stopped.

        While the worker is starting or restarting (not yet ``ready``) the job is held (counted ``held``) and
        sent when it is ready, so a dig that ends before the worker is up is not lost; the deadlines
        (``timeout_s``, ``kill_after_s``) count from when the job is sent.

        ``alpha``, ``x0``, ``m_min`` override the config's pile slope and the planner's start state and
        minimum payload for this job; ``timeout_s`` overrides the lateness deadline; ``path`` the config's
        path (module docstring); ``inject`` is the test hook of the module docstring.
        """
        if not isinstance(job_id, (int, str)) or isinstance(job_id, bool):
            raise TypeError(f"job_id must be an int or str, got {type(job_id).__name__}")
        if path is not None:
            _check_path(path)  # the config's path was checked when the config was made
        if self._job is not None:
            self._counters["busy_refused"] += 1
            return False
        if self._stopped or not self._started:
            self._counters["not_ready_refused"] += 1
            return False
        import numpy as np

        message = {
            "type": "job", "job_id": job_id,
            "record": {name: np.ascontiguousarray(getattr(record, name), dtype=float) for name in RECORD_COLUMNS},
            "prior": {name: float(value) for name, value in prior.as_dict().items()},
            "alpha": float(self.config.alpha if alpha is None else alpha),
            "x0": None if x0 is None else [float(v) for v in x0],
            "m_min": None if m_min is None else float(m_min),
            "path": self.config.path if path is None else path,
            "inject": inject,
        }
        self._job = _Job(job_id, time.monotonic(), float(self.config.timeout_s if timeout_s is None else timeout_s),
                         frame=_frame(message))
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
        deadline = time.monotonic() + timeout
        while True:
            self._step()
            if self.ready:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    def settle(self, timeout: float) -> bool:
        """Block (sleeping 2 ms steps) until the job in flight has its result, *without* handing it over: the
        next ``poll`` returns it.  True if no job is in flight any more.  For virtual-time replay, not the loop."""
        deadline = time.monotonic() + timeout
        while True:
            self._step()
            if not self.busy or time.monotonic() >= deadline:
                return not self.busy
            time.sleep(0.002)

    def wait_result(self, timeout: float) -> Result | None:
        """Block (sleeping 10 ms steps) until a result; for tools and tests, not the loop."""
        deadline = time.monotonic() + timeout
        while True:
            result = self.poll()
            if result is not None or time.monotonic() >= deadline:
                return result
            time.sleep(0.01)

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
        proc = self._proc
        if proc is not None:
            deadline = time.monotonic() + timeout
            if not self._eof:
                self._outbox += _frame({"type": "stop"})
                self._flush_until(deadline)
            while proc.is_alive() and time.monotonic() < deadline:
                self._drain()  # keep the worker from blocking on a full result pipe
                proc.join(0.02)
            for end in (proc.terminate, proc.kill):
                if not proc.is_alive():
                    break
                log.warning("planning worker %s did not exit in time; %s", proc.pid, end.__name__)
                end()
                proc.join(1.0)
            self.exitcode = proc.exitcode
            self._drain()
            try:
                self._handle_messages()
            except _ProtocolError:
                self._counters["protocol_error"] += 1
            if self._job is not None:
                self._fail_job(f"worker stopped before job {self._job.job_id!r} finished")
            self._release()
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

    def _launch(self) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context(self.config.start_method)
        jobs_r, jobs_w = ctx.Pipe(duplex=False)
        results_r, results_w = ctx.Pipe(duplex=False)
        for conn in (jobs_w, results_w):
            _enlarge_pipe(conn.fileno())
        proc = ctx.Process(target=_worker_main, args=(self._plain, jobs_r, results_w), name="wlctl-planning-worker",
                           daemon=True)
        t0 = time.perf_counter()
        try:
            proc.start()
        finally:
            self.last_start_block_s = time.perf_counter() - t0
            jobs_r.close()  # the worker has its own copies; ours must go or EOF would never show
            results_w.close()
        os.set_blocking(jobs_w.fileno(), False)
        os.set_blocking(results_r.fileno(), False)
        self._proc, self._jobs_conn, self._results_conn = proc, jobs_w, results_r
        self._inbox.clear()
        self._outbox.clear()
        self._eof = False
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
                self.last_exit = f"worker process {zombie.pid}: {_describe_exit(zombie.exitcode)}"
                log.warning("planning worker reaped: %s", self.last_exit)
        self._zombies = alive

    def _service(self) -> None:
        proc = self._proc
        exited = not proc.is_alive()  # waitpid(WNOHANG): look before reading, so no message sent before death is missed
        self._flush()
        self._drain()
        try:
            self._handle_messages()
        except _ProtocolError as exc:
            self._counters["protocol_error"] += 1
            self._expected_exit = "protocol_error"
            proc.kill()
            self._lost(f"protocol error from the worker: {exc}")
            return
        if self._proc is None:  # a handler already dealt with the process
            return
        if exited or self._eof:
            self._lost(None)
            return
        now = time.monotonic()
        if not self._ready and now - self._launched_at > self.config.startup_timeout_s:
            self._counters["start_failed"] += 1
            self._expected_exit = "start_failed"
            proc.kill()
            self._lost(f"worker not ready within startup_timeout_s = {self.config.startup_timeout_s} s")
            return
        job = self._job
        if job is not None and job.sent is not None:
            elapsed = now - job.sent
            if not job.late and elapsed > job.timeout_s:
                job.late = True
                self._counters["late"] += 1
                log.warning("planning job %r late: %.2f s > timeout %.2f s", job.job_id, elapsed, job.timeout_s)
            kill_after = self.config.kill_after_s
            if kill_after is not None and elapsed > kill_after:
                self._counters["hung_killed"] += 1
                self._expected_exit = "hung_killed"
                proc.kill()
                self._lost(f"job {job.job_id!r} hung: running {elapsed:.1f} s > kill_after_s = {kill_after} s; worker killed")

    def _send_job(self) -> None:
        """Send the held job's frame to the (ready) worker."""
        job = self._job
        self._outbox += job.frame
        job.frame, job.sent = None, time.monotonic()
        self._flush()

    def _flush(self) -> None:
        if not self._outbox or self._jobs_conn is None or self._eof:
            return
        try:
            while self._outbox:
                written = os.write(self._jobs_conn.fileno(), self._outbox)
                del self._outbox[:written]
        except BlockingIOError:
            pass  # the rest goes out on the next poll
        except OSError as exc:  # EPIPE: the worker is gone; the liveness check reports it
            if exc.errno not in (errno.EPIPE, errno.EBADF):
                raise
            self._eof = True

    def _flush_until(self, deadline: float) -> None:
        while self._outbox and not self._eof and time.monotonic() < deadline:
            self._flush()
            if self._outbox and not self._eof:
                select.select([], [self._jobs_conn.fileno()], [], max(0.0, min(0.05, deadline - time.monotonic())))

    def _drain(self) -> None:
        if self._results_conn is None or self._eof:
            return
        fd = self._results_conn.fileno()
        while True:
            try:
                chunk = os.read(fd, 1 << 20)
            except BlockingIOError:
                return
            except OSError:
                self._eof = True
                return
            if not chunk:
                self._eof = True
                return
            self._inbox += chunk

    def _handle_messages(self) -> None:
        for message in _split_frames(self._inbox):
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
                raise _ProtocolError(f"unknown message type {kind!r}")

    def _on_result(self, message: dict) -> None:
        job = self._job
        if job is None or job.job_id != message.get("job_id"):
            self._counters["stale_discarded"] += 1
            return
        now = time.monotonic()
        elapsed = now - job.submitted
        if not job.late and now - job.sent > job.timeout_s:
            job.late = True
            self._counters["late"] += 1
        error = message.get("error")
        theta = None
        if message.get("theta") is not None:
            from ..soil.params import SoilParams

            try:
                theta = SoilParams(**message["theta"])
            except (TypeError, ValueError) as exc:
                error = error or f"identify: invalid soil estimate: {exc}"
        plan = message.get("plan")
        identification = message.get("identification")
        result = Result(
            job_id=job.job_id, theta=theta, identification=identification,
            t=plan["t"] if plan else None, x=plan["x"] if plan else None, u=plan["u"] if plan else None,
            plan=plan["json"] if plan else None, plan_status=plan["status"] if plan else None,
            plan_success=bool(plan["success"]) if plan else False,
            identify_s=message.get("identify_s"), plan_s=message.get("plan_s"), total_s=elapsed, late=job.late,
            error=error, traceback=message.get("traceback"), path=plan["path"] if plan else None,
        )
        self._job = None
        self._failures = 0  # the worker delivered: it is healthy, back-off starts over
        self._counters["completed"] += 1
        if error is not None:
            self._counters["job_failed"] += 1
            self.last_error = error
            log.warning("planning job %r failed: %s", job.job_id, error)
        if plan is not None and not plan["success"]:
            self._counters["plan_failed"] += 1
        if identification is not None and not identification.get("success", True):
            self._counters["identify_failed"] += 1
        self._results.append(result)

    def _fail_job(self, why: str) -> None:
        job = self._job
        self._job = None
        self._results.append(Result(job_id=job.job_id, theta=None, identification=None, t=None, x=None, u=None, plan=None,
                                    plan_status=None, plan_success=False, identify_s=None, plan_s=None,
                                    total_s=time.monotonic() - job.submitted, late=job.late, error=why))

    def _lost(self, why: str | None) -> None:
        """The worker is gone (or being killed): report the job in flight, release, schedule a restart."""
        proc = self._proc
        code = proc.exitcode
        if why is None:
            why = f"worker process {proc.pid} died ({_describe_exit(code)})"
            if self._expected_exit == "start_failed" and self.last_error:
                why = f"{self.last_error}; worker process {proc.pid} exited ({_describe_exit(code)})"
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
            self.last_exit = f"worker process {proc.pid}: {_describe_exit(code)}"
        self._release()
        if not self._stopped:
            self._schedule_restart()

    def _release(self) -> None:
        for conn in (self._jobs_conn, self._results_conn):
            if conn is not None:
                conn.close()
        self._proc = self._jobs_conn = self._results_conn = None
        self._ready = False
        self._eof = False
        self._inbox.clear()
        self._outbox.clear()

    def _schedule_restart(self) -> None:
        self._failures += 1
        delay = min(self.config.backoff_max_s, self.config.backoff_s * 2 ** (self._failures - 1))
        self.restart_delay_s = delay
        self._restart_at = time.monotonic() + delay


# ---------------------------------------------------------------------- the worker process


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def _send(fd: int, message: dict) -> None:
    _write_all(fd, _frame(message))


def _receive(fd: int, buffer: bytearray, pending: deque) -> dict | None:
    """Next message (blocking); None at EOF (the parent is gone or closed the pipe)."""
    while not pending:
        chunk = os.read(fd, 1 << 20)
        if not chunk:
            return None
        buffer += chunk
        pending.extend(_split_frames(buffer))
    return pending.popleft()


def _setup_process(cfg: dict) -> bool:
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


def _baseline_states(plan, name: str):
    """(t s [K], states [K, 6]) of the comparison path ``name`` matched to ``plan`` (same start, exit and area)."""
    from ..planning.comparison import comparison_paths, path_states

    skipped: list = []
    paths = comparison_paths(plan.t, plan.x, plan.scenario, plan.settings, skipped=skipped)
    match = next((c for c in paths if c["name"] == name), None)
    if match is None:
        raise ValueError(next((s["reason"] for s in skipped if s["name"] == name), f"no comparison path {name!r}"))
    return match["t"], path_states(match["t"], match["x_b"], match["z_b"], plan.scenario, plan.settings)


def _run_job(planner, options, cfg: dict, message: dict) -> dict:
    import numpy as np

    from ..soil.identify import identify
    from ..soil.params import SoilParams
    from ..soil.record import DigRecord

    out = {"type": "result", "job_id": message["job_id"], "theta": None, "identification": None, "plan": None,
           "identify_s": None, "plan_s": None, "error": None, "traceback": None}
    inject = message.get("inject")
    stage = "identify"
    try:
        if inject:
            if inject.startswith("sleep:"):
                time.sleep(float(inject.split(":", 1)[1]))
            elif inject.startswith("exit:"):
                os._exit(int(inject.split(":", 1)[1]))
            elif inject == "raise":
                raise RuntimeError("injected failure in identify (test hook)")
            elif inject not in ("raise_plan", "raise_baseline"):
                raise ValueError(f"unknown inject {inject!r}")
        record = DigRecord(**message["record"])
        prior = SoilParams(**message["prior"])
        t0 = time.perf_counter()
        try:
            ident = identify(record, cfg["w"], cfg["b"], prior, options)
        finally:
            out["identify_s"] = time.perf_counter() - t0
        out["theta"] = ident.theta.as_dict()
        out["identification"] = ident.as_json()
        stage = "plan"
        if inject == "raise_plan":
            raise RuntimeError("injected failure in plan (test hook)")
        t0 = time.perf_counter()
        try:
            plan = planner.plan(ident.theta.as_dict(), message["alpha"], x0=message.get("x0"), m_min=message.get("m_min"))
        finally:
            out["plan_s"] = time.perf_counter() - t0
        path = message.get("path", "optimal")
        t, x, u = plan.t, plan.x, plan.u
        if path != "optimal" and plan.success:  # a fallback stays as it is: not ok, the loop keeps its plan
            stage = f"baseline {path}"
            if inject == "raise_baseline":
                raise RuntimeError("injected failure in the baseline conversion (test hook)")
            (t, x), u = _baseline_states(plan, path), None
        else:
            path = "optimal"
        out["plan"] = {"t": np.array(t, dtype=float), "x": np.array(x, dtype=float),
                       "u": None if u is None else np.array(u, dtype=float), "json": plan.as_json(),
                       "status": str(plan.status), "success": bool(plan.success), "path": path}
    except Exception as exc:  # noqa: BLE001 - every failure of a job goes back as its error
        out["error"] = f"{stage}: {type(exc).__name__}: {exc}"
        out["traceback"] = traceback.format_exc()
    return out


def _worker_main(cfg: dict, jobs_conn, results_conn) -> None:
    """Entry point of the worker process (module level, so ``spawn`` can import it)."""
    t_start = time.perf_counter()
    blas_applied = _setup_process(cfg)
    jobs_fd, results_fd = jobs_conn.fileno(), results_conn.fileno()
    os.set_blocking(jobs_fd, True)
    os.set_blocking(results_fd, True)
    try:
        from ..planning.planner import Planner

        options = WorkerConfig(w=cfg["w"], b=cfg["b"], alpha=cfg["alpha"], rule=cfg["rule"], fixed=tuple(cfg["fixed"]),
                               starts=cfg["starts"], seed=cfg["seed"], refine=cfg["refine"]).identify_options()
        planner = Planner(_settings_from_plain(cfg["planner"]), cfg["w"], cfg["b"], cfg["solver"])
    except Exception as exc:  # noqa: BLE001 - report why, then exit non-zero
        try:
            _send(results_fd, {"type": "fatal", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()})
        except OSError:
            pass
        sys.exit(1)
    try:
        _send(results_fd, {"type": "ready", "pid": os.getpid(), "build_s": float(planner.build_time_s),
                           "startup_s": time.perf_counter() - t_start, "solver": planner.solver,
                           "blas_threads_applied": blas_applied})
        buffer, pending = bytearray(), deque()
        while True:
            message = _receive(jobs_fd, buffer, pending)
            if message is None or message["type"] == "stop":
                break
            if message["type"] != "job":
                continue
            _send(results_fd, {"type": "started", "job_id": message["job_id"]})
            result = _run_job(planner, options, cfg, message)
            try:
                frame = _frame(result)
            except Exception as exc:  # noqa: BLE001 - an unpicklable result must still come back, as an error
                frame = _frame({"type": "result", "job_id": message["job_id"], "theta": None, "identification": None,
                                "plan": None, "identify_s": result.get("identify_s"), "plan_s": result.get("plan_s"),
                                "error": f"result not picklable: {type(exc).__name__}: {exc}",
                                "traceback": traceback.format_exc()})
            _write_all(results_fd, frame)
    except BrokenPipeError:
        pass  # the parent is gone: nothing left to report to
