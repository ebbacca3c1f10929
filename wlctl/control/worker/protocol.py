"""The wire protocol between a :class:`~wlctl.control.worker.PlanningWorker` and its worker process.

Two one-way OS pipes (``multiprocessing.Pipe(duplex=False)``), one per direction.  Every message
is a frame: an 8-byte big-endian length, then a pickle of a dict of plain data (str, float, int,
bool, None, lists, dicts, float64 numpy arrays).  No CasADi object, dataclass or callable crosses
the boundary; the parent turns θ back into :class:`~wlctl.soil.params.SoilParams` itself.  The
parent's ends are non-blocking (:class:`ParentEnds`): ``submit`` queues the frame and writes what
the pipe takes, the rest goes out on the next ``poll``; ``poll`` reads whatever bytes are there and
unpickles only complete frames, so a worker that stalls half-way through a write cannot stall the
loop, and a result is handed over whole or not at all (atomic hand-back).  The worker's ends block
(:func:`send`, :func:`receive`).

=======================  =========  =====================================================================
message                  direction  fields
=======================  =========  =====================================================================
``job``                  → worker   job_id (int | str), record {t, d, L_t, rho, alpha, W_load, F_T, F_N:
                                    float64 arrays} | None (a re-plan inside the dig: plan only, from x0, with
                                    prior as the soil), prior {θ name: float}, information (the prior's
                                    information matrix, 8×8 floats | None: none known), alpha, x0 (6 floats | None),
                                    m_min (kg | None), horizon_s (s | None: the planner's), warm_from ("dig" |
                                    None: the slot a re-plan's warm start comes from), path (str), options (dict
                                    of plain data | None: the caller's, for the job function as they are)
``stop``                 → worker   (none): finish the current job, exit with code 0
``ready``                ← worker   pid, build_s (Planner build), startup_s (process start → ready),
                                    solver, blas_threads_applied, identify_evaluation (how the
                                    identification's Jacobians are evaluated: derivatives.evaluation())
``fatal``                ← worker   error, traceback: start-up failed (the worker then exits with 1)
``started``              ← worker   job_id: the worker took the job off the pipe
``result``               ← worker   job_id, theta {name: float} | None, identification (IdentificationResult
                                    .as_json()) | None, plan {t, x, u: arrays (u None for a
                                    comparison path), json: Plan.as_json() (of the optimal plan),
                                    status, success, path: the path t, x follow} | None, identify_s,
                                    plan_s, error, traceback
=======================  =========  =====================================================================

A frame longer than 256 MiB, one that does not unpickle, or one that is not a dict with a ``type``
is corrupt: :class:`ProtocolError`.
"""

from __future__ import annotations

import errno
import os
import pickle
import select
import struct
import time
from collections import deque
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # runtime imports are local: the spawned worker must set its thread limits before numpy loads
    from ...soil.params import SoilParams
    from ...soil.record import DigRecord

_HEADER = struct.Struct("!Q")
_MAX_FRAME = 1 << 28  # 256 MiB: anything larger is a corrupt length
_PIPE_SIZE = 1 << 20  # ask Linux for 1 MiB pipes so a whole record or result fits in one write
_READ_SIZE = 1 << 20  # bytes asked for per read


class ProtocolError(RuntimeError):
    """A corrupt frame (module docstring)."""


def frame(message: dict) -> bytes:
    """The frame of one message: its 8-byte length, then its pickle."""
    payload = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEADER.pack(len(payload)) + payload


def split_frames(buffer: bytearray) -> list[dict]:
    """Unpickle and remove every complete frame at the front of ``buffer``."""
    messages = []
    while len(buffer) >= _HEADER.size:
        (size,) = _HEADER.unpack_from(buffer)
        if size > _MAX_FRAME:
            raise ProtocolError(f"frame length {size} exceeds {_MAX_FRAME}")
        end = _HEADER.size + size
        if len(buffer) < end:
            break
        payload = bytes(buffer[_HEADER.size:end])
        del buffer[:end]
        try:
            message = pickle.loads(payload)
        except Exception as exc:  # noqa: BLE001 - any unpickling failure is a corrupt frame
            raise ProtocolError(f"cannot unpickle a frame: {type(exc).__name__}: {exc}") from None
        if not isinstance(message, dict) or "type" not in message:
            raise ProtocolError(f"frame is not a message: {type(message).__name__}")
        messages.append(message)
    return messages


def enlarge_pipe(fd: int) -> None:
    """Ask for a 1 MiB pipe buffer (Linux); where that fails, partial writes are handled anyway."""
    try:
        import fcntl

        fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, _PIPE_SIZE)
    except (ImportError, AttributeError, OSError):
        pass  # not Linux or above /proc/sys/fs/pipe-max-size: the outbox handles partial writes


def job_message(job_id: int | str, record: "DigRecord | None", prior: "SoilParams", information=None,
                **fields: Any) -> dict:
    """The ``job`` message (the table above): the record's columns (:data:`wlctl.soil.record.COLUMNS`) as float
    arrays (None for a re-plan), the prior as floats, its ``information`` as nested lists of floats (or None), and
    ``fields`` (alpha, x0, m_min, horizon_s, warm_from, path, options) as they are."""
    import numpy as np

    from ...soil.record import COLUMNS

    return {"type": "job", "job_id": job_id,
            "record": None if record is None else
            {name: np.ascontiguousarray(getattr(record, name), dtype=float) for name in COLUMNS},
            "prior": {name: float(value) for name, value in prior.as_dict().items()},
            "information": None if information is None else np.asarray(information, dtype=float).tolist(), **fields}


# ---------------------------------------------------------------------- the worker's (blocking) ends


def write_all(fd: int, data: bytes) -> None:
    """Write all of ``data`` to a blocking ``fd``."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def send(fd: int, message: dict) -> None:
    """Write one message's frame to a blocking ``fd``."""
    write_all(fd, frame(message))


def receive(fd: int, buffer: bytearray, pending: deque) -> dict | None:
    """Next message (blocking); None at EOF (the parent is gone or closed the pipe)."""
    while not pending:
        chunk = os.read(fd, _READ_SIZE)
        if not chunk:
            return None
        buffer += chunk
        pending.extend(split_frames(buffer))
    return pending.popleft()


# ---------------------------------------------------------------------- the parent's (non-blocking) ends


class ParentEnds:
    """The parent's ends of one worker process's pipes, non-blocking: frames out through an outbox, bytes in through
    an inbox.  ``eof`` once the worker's end is gone (EOF or EPIPE)."""

    def __init__(self, jobs_conn, results_conn):
        self.jobs_conn, self.results_conn = jobs_conn, results_conn  # write end, read end
        os.set_blocking(jobs_conn.fileno(), False)
        os.set_blocking(results_conn.fileno(), False)
        self.outbox = bytearray()
        self.inbox = bytearray()
        self.eof = False

    def send(self, data: bytes) -> None:
        """Queue a frame and write what the pipe takes now."""
        self.outbox += data
        self.flush()

    def flush(self) -> None:
        """Write as much of the outbox as the pipe takes (never blocks)."""
        if not self.outbox or self.eof:
            return
        try:
            while self.outbox:
                written = os.write(self.jobs_conn.fileno(), self.outbox)
                del self.outbox[:written]
        except BlockingIOError:
            pass  # the rest goes out on the next poll
        except OSError as exc:  # EPIPE: the worker is gone; the liveness check reports it
            if exc.errno not in (errno.EPIPE, errno.EBADF):
                raise
            self.eof = True

    def flush_until(self, deadline: float) -> None:
        """Write the outbox, waiting for the pipe (50 ms steps) until ``deadline`` (time.monotonic(), s)."""
        while self.outbox and not self.eof and time.monotonic() < deadline:
            self.flush()
            if self.outbox and not self.eof:
                select.select([], [self.jobs_conn.fileno()], [], max(0.0, min(0.05, deadline - time.monotonic())))

    def drain(self) -> None:
        """Read every byte the worker has written so far into the inbox (never blocks)."""
        if self.eof:
            return
        fd = self.results_conn.fileno()
        while True:
            try:
                chunk = os.read(fd, _READ_SIZE)
            except BlockingIOError:
                return
            except OSError:
                self.eof = True
                return
            if not chunk:
                self.eof = True
                return
            self.inbox += chunk

    def messages(self) -> list[dict]:
        """The complete messages in the inbox, removed from it (:class:`ProtocolError` on a corrupt frame)."""
        return split_frames(self.inbox)

    def close(self) -> None:
        for conn in (self.jobs_conn, self.results_conn):
            conn.close()
