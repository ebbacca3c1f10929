"""The run recorder: raw CAN traffic, every dig's record and result, and the pile map's journal.

"Nothing lost" (issue 6): every frame the controller receives and sends goes into a candump log
(:mod:`wlctl.control.canlog`); every dig's record CSV (the identification's input format) and its
result go to disk with ``fsync``; on restart :func:`wlctl.control.rundir.last_soil_estimate` returns
the last soil estimate.  The run directory's layout, and reading it back: :mod:`wlctl.control.rundir`.

Frames
======

The recorder is a python-can :class:`can.Listener`: attach it to the bus side (a
:class:`can.Notifier`, or a drain calling it) and it gets every received frame through
:meth:`Recorder.on_message_received`.  Sent frames come through :meth:`Recorder.on_message_sent`,
with their own timestamp (the time the frame went out, in the received frames' time base).
:meth:`Recorder.on_frame` takes either (``tx``).  All three only append the frame to an in-memory
queue: 0.5 µs per frame in a tight loop, 5 frames per 100 Hz cycle p50 17–20 µs / p99 33 µs (a bare
``deque.append`` measures 11 / 20 µs the same way; writing them through the CAN log directly costs
p50 87 µs / p99 273 µs, :mod:`wlctl.control.canlog`).  A background thread (``background=True``)
writes the queue to the CAN log every ``flush_interval_s`` and flushes it to the OS.  The queue holds
at most ``max_pending_frames``; beyond that the oldest frame is dropped and counted in
``frames_dropped`` (only if the writer stalls for that long).  A Notifier's ``stop()`` does not
close the recorder: its owner does (:meth:`Recorder.close`).

Files
=====

* **Dig records** ``digs/dig-NNNN.csv`` (index zero-padded to 4 digits) are written with
  :func:`wlctl.soil.record.write` and read back with :func:`wlctl.soil.record.read`; the samples
  are written as given (a NaN sample is written as ``nan``, which ``read`` rejects).  An existing
  file is never overwritten: the next free name ``dig-NNNN-2.csv``, ``-3``, … is used instead.
  The ``#`` header names the dig, the time written and the columns' units
  (:data:`wlctl.soil.record.UNITS`).
* **digs.jsonl**: one JSON object per line (UTF-8, ``\\n``-terminated) per dig: ``index``,
  ``timestamp`` (unix time, s), ``csv`` (path of the dig record relative to the run directory, or
  ``null`` if it could not be written), then every key of the caller's result (the recorder's
  three keys win on a clash, and a result key ``converted`` is dropped: the JSON rule's).  ``theta``, a
  :class:`~wlctl.soil.params.SoilParams`, is stored in its dict form ``{name: value}`` (the names of
  :data:`wlctl.soil.params.PARAM_NAMES`, SI).  The traffic of one dig is the CAN log between the dig's
  times, if the caller puts them in the result.
* **pile.jsonl**: the pile map's journal (:mod:`wlctl.control.rundir`), one event per line with its
  ``timestamp``, written under the same JSON rule.

The JSON rule of both files (strict JSON, no NaN; what had to be converted is listed):
:mod:`wlctl.control.jsonlines`.

Durability
==========

* **Digs.**  :meth:`Recorder.write_dig` first flushes the queued CAN frames to the OS and fsyncs
  the CAN log, then writes the CSV to a temporary file, fsyncs it, renames it into place and fsyncs
  ``digs/``, and only then appends the JSON line, flushes and fsyncs ``digs.jsonl`` (and fsyncs the
  run directory when it created the file).  A line in ``digs.jsonl`` therefore implies that its CSV
  and the CAN traffic up to that dig are on disk; a crash (or power loss) loses at most the dig
  being written.  A crash in the middle of the append can leave a torn last line, which the next
  append terminates (:mod:`wlctl.control.jsonlines`) and :func:`~wlctl.control.rundir.read_digs` /
  :func:`~wlctl.control.rundir.last_soil_estimate` skip, count and log.
* **CAN frames.**  A process crash loses at most the last ``flush_interval_s`` of traffic; a power
  loss loses what was written since the last fsync (each dig, each rotation, close).  A clean
  :meth:`Recorder.close` loses nothing: it writes the whole queue and the pending digs, fsyncs and
  renames the log.  With ``background=False`` frames are written only by :meth:`Recorder.flush_frames`,
  :meth:`Recorder.write_dig` and :meth:`Recorder.close`.
* :meth:`Recorder.write_dig` blocks for its fsyncs (milliseconds, more on slow flash): call it from a
  worker or use :meth:`Recorder.submit_dig`, which queues the dig for the background thread and
  returns at once.

Error reactions
===============

No write error (disk full, permission, I/O error, a closed file) raises out of
:meth:`~Recorder.on_frame`, :meth:`~Recorder.flush_frames`, :meth:`~Recorder.write_dig`,
:meth:`~Recorder.submit_dig` or :meth:`~Recorder.close`; each one adds 1 to ``write_errors``, sets
``last_error`` and is logged at warning on the 1st, 2nd, 4th, 8th, … occurrence; the process keeps
running.

* CAN log: the failed batch is dropped and the log reopened later (:mod:`wlctl.control.canlog`).
* Dig CSV: the JSON line is still appended, with ``"csv": null`` (the result is not lost).
* JSON line: :meth:`Recorder.write_dig` returns ``None``; the next dig is tried as usual.
* Only start-up raises: :class:`Recorder` raises :class:`OSError` if it cannot create the run
  directory or open the first CAN log.

Call :meth:`Recorder.close` from the control process (e.g. after the loop noticed SIGTERM), not from
inside a signal handler: it takes the recorder's locks.  Start worker processes with the ``spawn``
or ``forkserver`` method (or before the recorder): forking while the writer thread holds a file lock
can hang the child.
"""

from __future__ import annotations

import itertools
import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import can

from wlctl.soil import record as dig_record

from . import jsonlines
from .canlog import CanLog
from .rundir import DIGS_DIR, DIGS_JSONL, PILE_JSONL, fsync_path, last_dig_index

log = logging.getLogger(__name__)


def _now_iso(t: float) -> str:
    return datetime.fromtimestamp(t, timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


# --------------------------------------------------------------------------------------------
# the recorder


class Recorder(can.Listener):
    """Records one run into ``directory`` (module docstring: frames, files, durability, errors).

    ``max_log_bytes``: size at which ``can/can.log`` is rotated (0: never).  ``channel``: the bus
    channel; the CAN log names every frame's interface after it (:func:`~wlctl.control.canlog.log_interface`).  ``background``: write queued frames
    (and :meth:`submit_dig` digs) from a daemon thread every ``flush_interval_s``.
    ``max_pending_frames``: queue bound.  ``retry_s``: least time between attempts to reopen the
    CAN log after an error.  ``clock``: wall clock (s) for stamping sent frames and JSON lines.

    Counters (for ``ControllerStatus`` and the log; :attr:`stats` has them all): ``frames_written``,
    ``frames_dropped``, ``digs_written``, ``write_errors``, ``rotations`` (CAN logs finished and
    renamed: at the size limit, at close, and a crashed run's leftover at start-up).
    """

    def __init__(
        self,
        directory: str | Path,
        max_log_bytes: int = 32 * 1024**2,
        *,
        channel: str = "can0",
        background: bool = True,
        flush_interval_s: float = 0.1,
        max_pending_frames: int = 30_000,
        retry_s: float = 1.0,
        clock: Callable[[], float] = time.time,
    ):
        if max_log_bytes < 0:
            raise ValueError(f"max_log_bytes must be >= 0, got {max_log_bytes!r}")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s!r}")
        if max_pending_frames < 1:
            raise ValueError(f"max_pending_frames must be >= 1, got {max_pending_frames!r}")
        self.directory = Path(directory)
        self.flush_interval_s = float(flush_interval_s)
        self.clock = clock

        self._dropped_queue = 0  # counted by on_frame (the loop's thread)
        self.digs_written = 0
        self.write_errors = 0
        self.last_error: str | None = None

        self._frames: deque = deque(maxlen=max_pending_frames)
        self._max_pending = max_pending_frames
        self._digs: deque = deque()
        self._can_lock = threading.Lock()  # the CAN log and its counters
        self._dig_lock = threading.Lock()  # dig files; taken before _can_lock, never after
        self._err_lock = threading.Lock()
        self._closed = False

        self.directory.mkdir(parents=True, exist_ok=True)
        self._digs_dir = self.directory / DIGS_DIR
        self._digs_dir.mkdir(exist_ok=True)
        self.next_index = last_dig_index(self.directory) + 1
        self._can_log = CanLog(self.directory, max_log_bytes, channel, retry_s, self._error)  # OSError: start-up fails

        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if background:
            self._thread = threading.Thread(target=self._run, name="wlctl-recorder", daemon=True)
            self._thread.start()

    # ---- context manager ----------------------------------------------------------------
    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def frames_written(self) -> int:
        """Frames confirmed written to the CAN log (in the OS; on disk after each fsync)."""
        return self._can_log.frames_written

    @property
    def frames_dropped(self) -> int:
        """Frames that did not reach the CAN log (queue overflow, write errors, after close)."""
        return self._dropped_queue + self._can_log.dropped

    @property
    def rotations(self) -> int:
        """CAN logs finished and renamed (class docstring)."""
        return self._can_log.rotations

    @property
    def stats(self) -> dict[str, int]:
        return {
            "frames_written": self.frames_written,
            "frames_pending": len(self._frames),
            "frames_dropped": self.frames_dropped,
            "digs_written": self.digs_written,
            "digs_pending": len(self._digs),
            "write_errors": self.write_errors,
            "rotations": self.rotations,
        }

    @property
    def can_log_path(self) -> Path:
        """The CAN log being written (``can/can.log``)."""
        return self._can_log.path

    # ---- errors ---------------------------------------------------------------------------
    def _error(self, what: str, exc: BaseException) -> None:
        with self._err_lock:
            self.write_errors += 1
            self.last_error = f"{what}: {type(exc).__name__}: {exc}"
            n = self.write_errors
        if n & (n - 1) == 0:
            log.warning("recorder: %s (%d write errors so far)", self.last_error, n)

    # ---- frames ---------------------------------------------------------------------------
    def on_message_received(self, msg: can.Message) -> None:
        """A received frame (python-can :class:`can.Listener`): queued for the CAN log as :meth:`on_frame`."""
        self.on_frame(msg)

    def on_message_sent(self, msg: can.Message, timestamp: float | None = None) -> None:
        """A sent frame, logged as ``T`` at ``timestamp`` (s, in the received frames' time base; None: the frame's
        own, else ``clock()`` now): queued for the CAN log as :meth:`on_frame` with ``tx=True``."""
        self.on_frame(msg, tx=True, timestamp=timestamp)

    def on_frame(self, msg: can.Message, *, tx: bool = False, timestamp: float | None = None) -> None:
        """Queue one received (``tx=False``) or sent (``tx=True``) frame for the CAN log.

        Cheap (a deque append, ≈ 0.5 µs) and never raises.  A sent frame is logged as ``T``.  The
        log's timestamp is ``timestamp`` if given (s, in the received frames' time base), else the
        frame's own, else (a sent frame without one) ``clock()`` now.  The message object is kept,
        not copied: do not modify it afterwards.
        """
        if self._closed:
            self._dropped_queue += 1
            return
        if len(self._frames) >= self._max_pending:
            self._dropped_queue += 1  # the deque drops the oldest
        if timestamp is None and tx and not msg.timestamp:
            timestamp = self.clock()
        self._frames.append((msg, tx, timestamp))

    def flush_frames(self, fsync: bool = False) -> int:
        """Write the queued frames to the CAN log and flush it to the OS (``fsync``: and to disk).

        Returns the number of frames written; never raises (errors: module docstring).
        """
        with self._can_lock:
            return self._can_log.write(self._frames, fsync, reopen=not self._closed)

    # ---- digs -----------------------------------------------------------------------------
    def _csv_path(self, index: int) -> Path:
        base = f"dig-{index:04d}"
        for k in itertools.count(1):
            path = self._digs_dir / (f"{base}.csv" if k == 1 else f"{base}-{k}.csv")
            if not path.exists():
                return path
        raise AssertionError("unreachable")

    def _write_csv(self, index: int, rec: dig_record.DigRecord, now: float) -> str | None:
        path = self._csv_path(index)
        tmp = path.with_name(f".{path.name}.tmp")
        comment = "\n".join((
            f"wlctl dig record: dig {index}, {len(rec)} samples",
            f"written {_now_iso(now)} (unix {now:.3f} s); result: {DIGS_JSONL}, \"index\": {index}",
            "units: " + ", ".join(f"{c} {dig_record.UNITS[c]}" for c in dig_record.COLUMNS),
        ))
        try:
            dig_record.write(rec, tmp, comment=comment)
            fsync_path(tmp)
            os.rename(tmp, path)
            fsync_path(self._digs_dir)
        except Exception as exc:  # noqa: BLE001
            self._error(f"writing the dig record {path}", exc)
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
            return None
        return path.relative_to(self.directory).as_posix()

    def _append_line(self, line: dict[str, Any], name: str = DIGS_JSONL) -> bool:
        path = self.directory / name
        try:
            jsonlines.append(path, line)
        except Exception as exc:  # noqa: BLE001
            self._error(f"appending to {path}", exc)
            return False
        return True

    def write_dig(self, index: int, record: dig_record.DigRecord, result: Mapping[str, Any]) -> dict[str, Any] | None:
        """Write dig ``index``: its record CSV and its result line (module docstring: durability).

        ``result`` is any mapping (soil estimate ``theta``, ``nrmse_F_T``/``nrmse_F_N``,
        ``energy_J``, ``payload_kg``, ``energy_per_kg``, timings, …).  Blocks for the fsyncs.
        Returns the JSON object appended to ``digs.jsonl``, or ``None`` if the line could not be
        written; never raises for I/O errors (they are counted in ``write_errors``).
        """
        return self._write_dig(index, record, dict(result))

    def _write_dig(self, index: int, rec: dig_record.DigRecord, result: dict[str, Any]) -> dict[str, Any] | None:
        index = int(index)
        with self._dig_lock:
            if not self._closed:
                self.flush_frames(fsync=True)
            now = float(self.clock())
            csv = self._write_csv(index, rec, now)
            line = jsonlines.json_line(index, now, csv, result)
            if not self._append_line(line):
                return None
            self.digs_written += 1
            self.next_index = max(self.next_index, index + 1)
            return line

    def write_lost_dig(self, index: int, why: str) -> dict[str, Any] | None:
        """Append the line of a dig that was never recorded (``identification`` "lost", no CSV, ``lost`` = ``why``);
        blocks for the fsync.  Returns the line, or ``None`` if it could not be written."""
        index = int(index)
        with self._dig_lock:
            lost = {"theta": None, "identification": "lost", "lost": why}
            line = jsonlines.json_line(index, float(self.clock()), None, lost)
            if not self._append_line(line):
                return None
            self.next_index = max(self.next_index, index + 1)
            return line

    def submit_pile_event(self, event: Mapping[str, Any]) -> None:
        """Queue one event of the pile map's journal (``pile.jsonl``: :mod:`wlctl.control.rundir`), written in order
        with the digs and fsynced; returns at once (without a background thread: written now)."""
        self._queue((None, None, {**event, "timestamp": float(self.clock())}))

    def _write_item(self, item) -> None:
        index, record, doc = item
        if index is not None:
            self._write_dig(index, record, doc)
            return
        with self._dig_lock:
            self._append_line(jsonlines.event_line(doc), PILE_JSONL)

    def submit_dig(self, index: int, record: dig_record.DigRecord, result: Mapping[str, Any]) -> None:
        """Queue dig ``index`` for the background thread and return at once (for the control loop).

        Without a background thread (or after :meth:`close`) it is written now, as :meth:`write_dig`.
        ``result`` is copied (shallowly) now; do not modify its values afterwards.
        """
        self._queue((int(index), record, dict(result)))

    def _queue(self, item) -> None:
        """Hand a dig or pile event ``(index | None, record | None, doc)`` to the background thread, or write it now
        (no thread, or closed)."""
        if self._thread is None or self._closed:
            self._write_item(item)
            return
        self._digs.append(item)
        self._wake.set()

    def _write_pending_digs(self) -> None:
        while True:
            try:
                item = self._digs.popleft()
            except IndexError:
                return
            try:
                self._write_item(item)
            except Exception as exc:  # noqa: BLE001 - e.g. a malformed record from the caller
                self._error(f"writing dig {item[0]}" if item[0] is not None else "writing a pile event", exc)

    # ---- background thread and shutdown --------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self.flush_interval_s)
            self._wake.clear()
            try:
                self.flush_frames()
                self._write_pending_digs()
            except Exception as exc:  # noqa: BLE001 - the thread must survive anything
                self._error("recorder thread", exc)

    def close(self, timeout: float = 10.0) -> None:
        """Write everything queued, fsync and close the CAN log and rename it to its number.

        Idempotent; never raises for I/O errors.  ``timeout`` bounds the wait for the thread.
        """
        if self._closed:
            return
        if self._thread is not None:
            self._stop.set()
            self._wake.set()
            self._thread.join(timeout)
            if self._thread.is_alive():
                # Stuck in a write (hung disk): it holds a lock, so touching the files could hang too.
                self._closed = True
                log.warning(
                    "recorder: the writer thread did not stop within %.1f s; %d frame(s) and %d dig(s) "
                    "may not be written", timeout, len(self._frames), len(self._digs),
                )
                return
        self._write_pending_digs()
        with self._can_lock:
            self._can_log.write(self._frames, fsync=True)
            self._closed = True
            self._can_log.close()

    def __del__(self) -> None:  # pragma: no cover - best effort for a forgotten close()
        if not getattr(self, "_closed", True):
            try:
                self.close(timeout=1.0)
            except Exception:  # noqa: BLE001
                pass
