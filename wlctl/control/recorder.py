"""The run recorder: raw CAN traffic, every dig's record and result, and the restart estimate.

"Nothing lost" (issue 6): every frame the controller receives and sends goes into a candump log;
every dig's record CSV (the identification's input format) and its result go to disk with
``fsync``; on restart :func:`last_soil_estimate` returns the last soil estimate.

Run directory
=============

::

    RUN/
    ├── can/
    │   ├── can-000001.log   finished CAN logs, numbered in time order (gaps possible after errors)
    │   ├── can-000002.log
    │   └── can.log          the log being written; after a crash it holds the crashed run's tail
    ├── digs/
    │   ├── dig-0001.csv     dig record of dig 1 (wlctl.soil.record format, ``#`` comment header)
    │   └── dig-0002.csv
    ├── digs.jsonl           one JSON object per dig, appended
    └── pile.jsonl           the pile map's journal: dig starts and the cuts (wlctl.control.rundir)

* **CAN logs** are candump ``-L`` text (python-can's :class:`can.io.CanutilsLogWriter` through
  :class:`can.SizedRotatingLogger`), one frame per line,
  ``(1715240135.123456) can0 0CF00400#0011223344556677 R``: wall-clock timestamp in s (µs
  resolution), channel, identifier (8 hex digits: 29-bit), data, ``R`` received / ``T`` sent.
  Read them with :class:`can.LogReader`, in the order :func:`can_log_files` gives.  When
  ``can.log`` reaches ``max_log_bytes`` it is closed and renamed to the next ``can-NNNNNN.log``
  (each file finished by rotation is ``max_log_bytes`` plus at most one line); the same happens on
  :meth:`Recorder.close`, and at start-up to a ``can.log`` a crashed run left behind, so a
  restart never overwrites traffic.  python-can's writer gives a frame without a timestamp (or one
  older than the previous frame) the previous frame's timestamp; :meth:`Recorder.on_frame` stamps
  sent frames that have none with ``clock()``.
* **Dig records** ``digs/dig-NNNN.csv`` (index zero-padded to 4 digits) are written with
  :func:`wlctl.soil.record.write` and read back with :func:`wlctl.soil.record.read`; the samples
  are written as given (a NaN sample is written as ``nan``, which ``read`` rejects).  An existing
  file is never overwritten: the next free name ``dig-NNNN-2.csv``, ``-3``, … is used instead.
* **digs.jsonl**: one JSON object per line (UTF-8, ``\\n``-terminated) per dig: ``index``,
  ``timestamp`` (unix time, s), ``csv`` (path of the dig record relative to the run directory, or
  ``null`` if it could not be written), then every key of the caller's result (the recorder's
  three keys win on a clash, and a result key ``converted`` is dropped: see below).  ``theta`` is
  stored as ``{name: value}`` with the names of :data:`wlctl.soil.params.PARAM_NAMES` (SI); a
  :class:`~wlctl.soil.params.SoilParams` or an 8-vector is converted to that.  The traffic of one
  dig is the CAN log between the dig's times, if the caller puts them in the result.

JSON rule (no NaN in the file): numpy scalars and arrays, tuples, dataclasses
(``SoilParams``) and paths become their JSON equivalents; a float NaN / +inf / −inf becomes
``null`` and anything else JSON cannot hold becomes its ``repr`` string, and each such value is
listed in ``"converted": {"path.to.key": "nan" | "inf" | "-inf" | "repr"}`` (key present only if
something was converted).  The file is written with ``allow_nan=False``, so it is strict JSON.

Durability
==========

* **Digs.**  :meth:`Recorder.write_dig` first flushes the queued CAN frames to the OS and fsyncs
  the CAN log, then writes the CSV to a temporary file, fsyncs it, renames it into place and fsyncs
  ``digs/``, and only then appends the JSON line, flushes and fsyncs ``digs.jsonl`` (and fsyncs the
  run directory when it created the file).  A line in ``digs.jsonl`` therefore implies that its CSV
  and the CAN traffic up to that dig are on disk; a crash (or power loss) loses at most the dig
  being written.  A crash in the middle of the append can leave a torn last line: the next append
  first terminates it with ``\\n`` (so it stays one unreadable line and never corrupts the new
  one), and :func:`read_digs` / :func:`last_soil_estimate` skip it, count it and log a warning.
* **CAN frames.**  python-can's writer does not flush per frame by itself, but
  :class:`~can.SizedRotatingLogger` asks the file for its size before every frame
  (``TextIOWrapper.tell()``), which flushes: one ``write`` syscall per frame (strace: 1029 writes
  for 1000 frames).  Measured on this 2-core machine: 2.6 µs per frame in a tight loop (1.7 µs for
  the bare writer), and 5 frames per cycle from a 100 Hz loop cost p50 87 µs / p99 273 µs (cold
  caches after the sleep, plus the syscalls).  :meth:`Recorder.on_frame` therefore only appends
  the frame to an in-memory queue: 0.5 µs per frame in a tight loop, 5 frames per 100 Hz cycle
  p50 17–20 µs / p99 33 µs (a bare ``deque.append`` measures 11 / 20 µs the same way); a
  background thread (``background=True``) writes the queue through the logger every
  ``flush_interval_s`` and flushes it to the OS.  A
  process crash loses at most the last ``flush_interval_s`` of traffic; a power loss loses what
  was written since the last fsync (each dig, each rotation, close).  A clean :meth:`close`
  loses nothing: it writes the whole queue and the pending digs, fsyncs and renames the log.
  With ``background=False`` frames are written only by :meth:`flush_frames`, :meth:`write_dig`
  and :meth:`close`.  The queue holds at most ``max_pending_frames``; beyond that the oldest frame
  is dropped and counted in ``frames_dropped`` (only if the writer stalls for that long).
* :meth:`write_dig` blocks for its fsyncs (milliseconds, more on slow flash): call it from a worker
  or use :meth:`submit_dig`, which queues the dig for the background thread and returns at once.

Error reactions
===============

No write error (disk full, permission, I/O error, a closed file) raises out of
:meth:`on_frame`, :meth:`flush_frames`, :meth:`write_dig`, :meth:`submit_dig` or :meth:`close`;
each one adds 1 to ``write_errors``, sets ``last_error`` and is logged at warning on the 1st, 2nd,
4th, 8th, … occurrence; the process keeps running.

* CAN log: the frames of the failed batch count as dropped (``frames_dropped``: frames not
  confirmed written; a few of them may still have reached the file) and the logger is closed;
  at most every ``retry_s`` a new ``can.log`` is opened (the broken one is first renamed to the
  next number, so what it holds is kept); until then frames are dropped and counted.
* Dig CSV: the JSON line is still appended, with ``"csv": null`` (the result is not lost).
* JSON line: :meth:`write_dig` returns ``None``; the next dig is tried as usual.
* Only start-up raises: :class:`Recorder` raises :class:`OSError` if it cannot create the run
  directory or open the first CAN log.

Call :meth:`close` from the control process (e.g. after the loop noticed SIGTERM), not from inside
a signal handler: it takes the recorder's locks.  Start worker processes with the ``spawn`` or
``forkserver`` method (or before the recorder): forking while the writer thread holds a file lock
can hang the child.
"""

from __future__ import annotations

import copy
import dataclasses
import errno
import itertools
import json
import logging
import math
import os
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path, PurePath
from typing import Any

import can
import numpy as np

from wlctl.soil import record as dig_record
from wlctl.soil.params import PARAM_NAMES, SoilParams

log = logging.getLogger(__name__)

CAN_DIR = "can"
CAN_CURRENT = "can.log"
DIGS_DIR = "digs"
DIGS_JSONL = "digs.jsonl"
PILE_JSONL = "pile.jsonl"  # the pile map's journal (wlctl.control.rundir)
_CAN_NUMBERED = re.compile(r"^can-(\d+)\.log$")
_DIG_CSV = re.compile(r"^dig-(\d+)(?:-\d+)?\.csv$")
#: Keys the recorder sets in every JSON line.
RESERVED_KEYS: tuple[str, ...] = ("index", "timestamp", "csv")
_COLUMN_UNITS = {"t": "s", "d": "m", "L_t": "m", "rho": "rad", "alpha": "rad", "W_load": "N", "F_T": "N", "F_N": "N"}


# --------------------------------------------------------------------------------------------
# small durable-I/O helpers


def _fsync_path(path: Path) -> None:
    """fsync a file or directory by path (a read-only descriptor suffices on Linux)."""
    flags = os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0)
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    except OSError as exc:
        # Some file systems cannot fsync a directory; that is not data loss.
        if not (flags & os.O_DIRECTORY and exc.errno in (errno.EINVAL, errno.ENOTSUP)):
            raise
    finally:
        os.close(fd)


def _now_iso(t: float) -> str:
    return datetime.fromtimestamp(t, timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


# --------------------------------------------------------------------------------------------
# JSON-safe conversion


def _jsonable(value: Any, path: str, converted: dict[str, str]) -> Any:
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        if math.isfinite(value):
            return float(value)
        converted[path] = "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
        return None
    if isinstance(value, np.generic):
        return _jsonable(value.item(), path, converted)
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist(), path, converted)
    if isinstance(value, SoilParams):
        return _jsonable(value.as_dict(), path, converted)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v, f"{path}.{k}" if path else str(k), converted) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, f"{path}[{i}]", converted) for i, v in enumerate(value)]
    if isinstance(value, PurePath):
        return str(value)
    converted[path] = "repr"
    return repr(value)


def _theta_dict(theta: Any) -> Any:
    """``theta`` as ``{name: value}`` when it is a SoilParams or an 8-vector; otherwise unchanged."""
    if isinstance(theta, SoilParams):
        return theta.as_dict()
    if isinstance(theta, (list, tuple, np.ndarray)) and np.shape(theta) == (len(PARAM_NAMES),):
        return dict(zip(PARAM_NAMES, np.asarray(theta).tolist()))
    return theta


def json_line(index: int, timestamp: float, csv: str | None, result: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON object of one dig (module docstring, "JSON rule"); never contains NaN or inf."""
    converted: dict[str, str] = {}
    body = dict(result)
    if "theta" in body:
        body["theta"] = _theta_dict(body["theta"])
    out: dict[str, Any] = {"index": int(index), "timestamp": float(timestamp), "csv": csv}
    for key, value in body.items():
        key = str(key)
        if key in RESERVED_KEYS or key == "converted":
            continue
        out[key] = _jsonable(value, key, converted)
    if converted:
        out["converted"] = converted
    return out


# --------------------------------------------------------------------------------------------
# reading back


@dataclass
class DigLog:
    """What :func:`read_digs` found: the readable entries and the skipped lines."""

    entries: list[dict[str, Any]] = field(default_factory=list)
    #: (1-based line number, reason) of every line that is not a JSON object.
    skipped: list[tuple[int, str]] = field(default_factory=list)


def read_digs(directory: str | Path) -> DigLog:
    """Every readable line of ``directory/digs.jsonl`` (empty if the file is missing).

    Blank lines are ignored; a line that is not a JSON object (a torn line from a crash, or
    corruption) is skipped and listed in ``skipped``; this never raises for the file's content.
    """
    path = Path(directory) / DIGS_JSONL
    out = DigLog()
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return out
    lines = data.split(b"\n")
    for number, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue
        try:
            entry = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            # The last segment has no terminating newline: a line torn by a crash.
            out.skipped.append((number, "torn last line" if number == len(lines) else f"not JSON: {exc}"))
            continue
        if not isinstance(entry, dict):
            out.skipped.append((number, "not a JSON object"))
            continue
        out.entries.append(entry)
    return out


def theta_of(entry: Mapping[str, Any]) -> SoilParams | None:
    """The soil estimate of one digs.jsonl entry, or ``None`` if it has no valid ``theta``."""
    theta = entry.get("theta")
    if not isinstance(theta, Mapping):
        return None
    try:
        return SoilParams(**{name: float(theta[name]) for name in PARAM_NAMES})
    except (KeyError, TypeError, ValueError):
        return None


def last_soil_estimate(directory: str | Path) -> SoilParams | None:
    """On restart: the ``theta`` of the last readable line of ``directory/digs.jsonl`` that has a
    valid soil estimate; ``None`` if the file is missing or no line has one.

    Unreadable lines (a torn last line after a crash) are skipped, counted and logged at warning;
    lines without a valid theta (a dig whose identification failed) are passed over.
    """
    digs = read_digs(directory)
    if digs.skipped:
        log.warning(
            "%s: skipped %d unreadable line(s): %s", Path(directory) / DIGS_JSONL, len(digs.skipped),
            "; ".join(f"line {n}: {why}" for n, why in digs.skipped[:5]),
        )
    for entry in reversed(digs.entries):
        theta = theta_of(entry)
        if theta is not None:
            return theta
    return None


def can_log_files(directory: str | Path) -> list[Path]:
    """The CAN logs of a run directory in time order: ``can-NNNNNN.log`` by number, then ``can.log``."""
    can_dir = Path(directory) / CAN_DIR
    if not can_dir.is_dir():
        return []
    numbered = sorted(
        (int(m.group(1)), p) for p in can_dir.iterdir() if (m := _CAN_NUMBERED.match(p.name)) and p.is_file()
    )
    files = [p for _, p in numbered]
    if (can_dir / CAN_CURRENT).is_file():
        files.append(can_dir / CAN_CURRENT)
    return files


# --------------------------------------------------------------------------------------------
# the recorder


class Recorder:
    """Records one run into ``directory`` (module docstring: layout, formats, durability, errors).

    ``max_log_bytes``: size at which ``can/can.log`` is rotated (0: never).  ``channel``: channel
    name written for frames whose ``msg.channel`` is None.  ``background``: write queued frames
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
        self.max_log_bytes = int(max_log_bytes)
        self.channel = channel
        self.flush_interval_s = float(flush_interval_s)
        self.retry_s = float(retry_s)
        self.clock = clock

        self.frames_written = 0
        self._dropped_queue = 0  # counted by on_frame (the loop's thread)
        self._dropped_write = 0  # counted by the writer (under _can_lock)
        self.digs_written = 0
        self.write_errors = 0
        self.rotations = 0
        self.last_error: str | None = None

        self._frames: deque = deque(maxlen=max_pending_frames)
        self._max_pending = max_pending_frames
        self._digs: deque = deque()
        self._can_lock = threading.Lock()  # the CAN logger and the frame counters
        self._dig_lock = threading.Lock()  # dig files; taken before _can_lock, never after
        self._err_lock = threading.Lock()
        self._closed = False
        self._logger: can.SizedRotatingLogger | None = None
        self._retry_at = 0.0

        self.directory.mkdir(parents=True, exist_ok=True)
        self._can_dir = self.directory / CAN_DIR
        self._digs_dir = self.directory / DIGS_DIR
        self._can_dir.mkdir(exist_ok=True)
        self._digs_dir.mkdir(exist_ok=True)
        self._next_seq = 1 + max(
            (int(m.group(1)) for p in self._can_dir.iterdir() if (m := _CAN_NUMBERED.match(p.name))), default=0
        )
        self.next_index = self._scan_next_index()
        self._open_logger()  # start-up: raises OSError if the CAN log cannot be opened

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
    def frames_dropped(self) -> int:
        """Frames that did not reach the CAN log (queue overflow, write errors, after close)."""
        return self._dropped_queue + self._dropped_write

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
        return self._can_dir / CAN_CURRENT

    # ---- errors ---------------------------------------------------------------------------
    def _error(self, what: str, exc: BaseException) -> None:
        with self._err_lock:
            self.write_errors += 1
            self.last_error = f"{what}: {type(exc).__name__}: {exc}"
            n = self.write_errors
        if n & (n - 1) == 0:
            log.warning("recorder: %s (%d write errors so far)", self.last_error, n)

    # ---- CAN log --------------------------------------------------------------------------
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

    def _rotation_name(self, default_name: str) -> str:
        seq = self._next_seq
        while (self._can_dir / f"can-{seq:06d}.log").exists():
            seq += 1
        self._next_seq = seq
        return str(self._can_dir / f"can-{seq:06d}.log")

    def _rotate(self, source: str, dest: str) -> None:
        """Finish a closed log: fsync it, rename it to its number, fsync the directory."""
        src = Path(source)
        if not src.exists():
            return
        _fsync_path(src)
        os.rename(src, dest)
        self._next_seq += 1
        self.rotations += 1
        _fsync_path(self._can_dir)

    def _rotate_current(self) -> None:
        """Rename ``can.log`` (a crashed or broken run's file, or ours on close) to the next number."""
        current = self.can_log_path
        if current.exists():
            self._rotate(str(current), self._rotation_name(str(current)))

    def _open_logger(self) -> None:
        self._rotate_current()
        logger = can.SizedRotatingLogger(str(self.can_log_path), max_bytes=self.max_log_bytes, channel=self.channel)
        logger.namer = self._rotation_name
        logger.rotator = self._rotate
        self._logger = logger
        _fsync_path(self._can_dir)

    def _drop_logger(self) -> None:
        logger, self._logger = self._logger, None
        self._retry_at = time.monotonic() + self.retry_s
        if logger is not None:
            try:
                logger.stop()
            except Exception:  # noqa: BLE001 - a broken file may fail to flush on close; it is closed anyway
                pass

    def flush_frames(self, fsync: bool = False) -> int:
        """Write the queued frames to the CAN log and flush it to the OS (``fsync``: and to disk).

        Returns the number of frames written; never raises (errors: module docstring).
        """
        with self._can_lock:
            return self._flush_frames_locked(fsync)

    def _flush_frames_locked(self, fsync: bool) -> int:
        frames = self._frames
        if self._logger is None and frames and not self._closed and time.monotonic() >= self._retry_at:
            try:
                self._open_logger()
            except Exception as exc:  # noqa: BLE001
                self._error("cannot reopen the CAN log", exc)
                self._retry_at = time.monotonic() + self.retry_s
        logger = self._logger
        written = 0
        while True:
            try:
                msg, tx, stamp = frames.popleft()
            except IndexError:
                break
            if logger is None:
                self._dropped_write += 1
                continue
            if tx == msg.is_rx or stamp is not None:
                msg = copy.copy(msg)
                msg.is_rx = not tx
                if stamp is not None:
                    msg.timestamp = stamp
            try:
                logger.on_message_received(msg)
            except Exception as exc:  # noqa: BLE001 - OSError, or ValueError on a file a failed rotation closed
                self._error(f"writing the CAN log {self.can_log_path}", exc)
                self._dropped_write += written + 1  # the batch's buffered frames are not confirmed
                written = 0
                self._drop_logger()
                logger = None
                continue
            written += 1
        if logger is not None:
            try:
                logger.writer.file.flush()
                if fsync:
                    os.fsync(logger.writer.file.fileno())
            except Exception as exc:  # noqa: BLE001
                self._error(f"flushing the CAN log {self.can_log_path}", exc)
                self._dropped_write += written
                written = 0
                self._drop_logger()
        self.frames_written += written  # confirmed: in the OS (and on disk with fsync)
        return written

    # ---- digs -----------------------------------------------------------------------------
    def _scan_next_index(self) -> int:
        last = max((int(m.group(1)) for p in self._digs_dir.iterdir() if (m := _DIG_CSV.match(p.name))), default=0)
        for entry in read_digs(self.directory).entries:
            if isinstance(entry.get("index"), int):
                last = max(last, entry["index"])
        return last + 1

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
            "units: " + ", ".join(f"{c} {_COLUMN_UNITS.get(c, '?')}" for c in dig_record.COLUMNS),
        ))
        try:
            dig_record.write(rec, tmp, comment=comment)
            _fsync_path(tmp)
            os.rename(tmp, path)
            _fsync_path(self._digs_dir)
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
        data = (json.dumps(line, allow_nan=False, ensure_ascii=False) + "\n").encode("utf-8")
        try:
            created = not path.exists()
            with open(path, "a+b") as fh:
                size = fh.seek(0, os.SEEK_END)
                if size:
                    fh.seek(size - 1)
                    if fh.read(1) != b"\n":
                        data = b"\n" + data  # terminate a torn line left by a crash
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            if created:
                _fsync_path(self.directory)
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
            line = json_line(index, now, csv, result)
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
            line = json_line(index, float(self.clock()), None, {"theta": None, "identification": "lost", "lost": why})
            if not self._append_line(line):
                return None
            self.next_index = max(self.next_index, index + 1)
            return line

    def submit_pile_event(self, event: Mapping[str, Any]) -> None:
        """Queue one event of the pile map's journal (``pile.jsonl``: :mod:`wlctl.control.rundir`), written in order
        with the digs and fsynced; returns at once (without a background thread: written now)."""
        item = (None, None, {**event, "timestamp": float(self.clock())})
        if self._thread is None or self._closed:
            self._write_item(item)
            return
        self._digs.append(item)
        self._wake.set()

    def _write_item(self, item) -> None:
        index, record, doc = item
        if index is not None:
            self._write_dig(index, record, doc)
            return
        with self._dig_lock:
            converted: dict[str, str] = {}
            line = _jsonable(doc, "", converted)
            self._append_line({**line, "converted": converted} if converted else line, PILE_JSONL)

    def submit_dig(self, index: int, record: dig_record.DigRecord, result: Mapping[str, Any]) -> None:
        """Queue dig ``index`` for the background thread and return at once (for the control loop).

        Without a background thread (or after :meth:`close`) it is written now, as :meth:`write_dig`.
        ``result`` is copied (shallowly) now; do not modify its values afterwards.
        """
        item = (int(index), record, dict(result))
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
            self._flush_frames_locked(fsync=True)
            self._closed = True
            logger, self._logger = self._logger, None
            if logger is not None:
                try:
                    logger.stop()
                    self._rotate_current()
                except Exception as exc:  # noqa: BLE001
                    self._error(f"closing the CAN log {self.can_log_path}", exc)

    def __del__(self) -> None:  # pragma: no cover - best effort for a forgotten close()
        if not getattr(self, "_closed", True):
            try:
                self.close(timeout=1.0)
            except Exception:  # noqa: BLE001
                pass
