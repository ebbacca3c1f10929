"""The run's CAN log: every frame received and sent, as rotating candump files in ``RUN/can/``.

Format
======

candump ``-L`` text (python-can's :class:`can.io.CanutilsLogWriter` through
:class:`can.SizedRotatingLogger`), one frame per line,
``(1715240135.123456) can0 0CF00400#0011223344556677 R``: wall-clock timestamp in s (µs
resolution), interface, identifier (8 hex digits: 29-bit), data, ``R`` received / ``T`` sent.
The interface is the log's one name for every frame, received or sent, and a valid Linux interface
name (:func:`log_interface`), so can-utils' ``canplayer`` plays the log (``canplayer vcan0=can0 -I``).
Read the files with :class:`can.LogReader`, in the order :func:`~wlctl.control.rundir.can_log_files`
gives.  When ``can.log`` reaches ``max_log_bytes`` it is closed and renamed to the next
``can-NNNNNN.log`` (each file finished by rotation is ``max_log_bytes`` plus at most one line); the
same happens on :meth:`CanLog.close`, and at start-up to a ``can.log`` a crashed run left behind, so
a restart never overwrites traffic.  python-can's writer gives a frame without a timestamp (or one
older than the previous frame) the previous frame's timestamp; the recorder stamps sent frames that
have none (:meth:`wlctl.control.recorder.Recorder.on_frame`).

Writing
=======

python-can's writer does not flush per frame by itself, but :class:`~can.SizedRotatingLogger` asks
the file for its size before every frame (``TextIOWrapper.tell()``), which flushes: one ``write``
syscall per frame (strace: 1029 writes for 1000 frames).  Measured on this 2-core machine: 2.6 µs
per frame in a tight loop (1.7 µs for the bare writer), and 5 frames per cycle from a 100 Hz loop
cost p50 87 µs / p99 273 µs (cold caches after the sleep, plus the syscalls): too much for the
loop's thread, so the recorder queues the frames and writes them here in batches
(:meth:`CanLog.write`) from its own thread.  Every batch is flushed to the OS; with ``fsync`` also
to disk (each dig, each rotation, close).

Errors
======

No write error raises out of :meth:`CanLog.write` or :meth:`CanLog.close`: each one is reported
(``report(what, exc)``: the recorder counts it in ``write_errors``).  The frames of the failed
batch count as dropped (:attr:`CanLog.dropped`: frames not confirmed written; a few of them may
still have reached the file) and the logger is closed; at most every ``retry_s`` a new ``can.log``
is opened (the broken one is first renamed to the next number, so what it holds is kept); until
then frames are dropped and counted.  Only start-up raises: :class:`CanLog` raises
:class:`OSError` if it cannot open the first CAN log.
"""

from __future__ import annotations

import copy
import os
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path

import can

from .rundir import CAN_CURRENT, CAN_DIR, fsync_path, last_can_log_number


#: The interface name a log gets when its bus channel is not a Linux interface name (python-can's virtual bus).
FALLBACK_INTERFACE = "can0"
_IFNAMSIZ = 16  # Linux: interface names are at most 15 characters


def log_interface(channel: str) -> str:
    """The interface name written in the CAN log for a bus ``channel``: the channel itself when it is a valid Linux
    interface name (1–15 characters, none of them ``/``, ``:`` or white space, not ``.`` or ``..``), else
    :data:`FALLBACK_INTERFACE` (a virtual bus's channel, e.g. ``demo-<uuid>``, 41 characters)."""
    valid = (0 < len(channel) < _IFNAMSIZ and channel not in (".", "..")
             and not any(c in "/:" or c.isspace() for c in channel))
    return channel if valid else FALLBACK_INTERFACE


class CanLog:
    """The rotating CAN log in ``directory/can/`` (module docstring).  Not thread-safe: its owner serialises calls.

    ``max_log_bytes``: size at which ``can.log`` is rotated (0: never).  ``channel``: the bus channel; the log names
    every frame's interface :func:`log_interface` of it, whatever the frame's ``msg.channel``.  ``retry_s``: least time (s) between attempts to reopen the log after an
    error.  ``report(what, exc)``: called for every write error.

    Counters: ``frames_written`` (confirmed: in the OS, and on disk after an fsync), ``dropped`` (not confirmed
    written), ``rotations`` (logs finished and renamed: at the size limit, at close, and a crashed run's leftover
    at start-up).
    """

    def __init__(self, directory: str | Path, max_log_bytes: int, channel: str, retry_s: float,
                 report: Callable[[str, BaseException], None]):
        self.directory = Path(directory) / CAN_DIR
        self.max_log_bytes = int(max_log_bytes)
        self.channel = log_interface(channel)
        self.retry_s = float(retry_s)
        self._report = report
        self.frames_written = 0
        self.dropped = 0
        self.rotations = 0
        self._logger: can.SizedRotatingLogger | None = None
        self._retry_at = 0.0
        self._closed = False
        self.directory.mkdir(exist_ok=True)
        self._next_seq = 1 + last_can_log_number(self.directory.parent)
        self._open_logger()  # start-up: raises OSError if the CAN log cannot be opened

    @property
    def path(self) -> Path:
        """The CAN log being written (``can/can.log``)."""
        return self.directory / CAN_CURRENT

    def write(self, frames: deque, fsync: bool = False, reopen: bool = True) -> int:
        """Write and remove every ``(msg, tx, timestamp)`` of ``frames``, flush the log to the OS (``fsync``: and to
        disk).  ``reopen``: after an error, open a new log if ``retry_s`` has passed.  Returns the frames written."""
        if self._logger is None and frames and reopen and not self._closed and time.monotonic() >= self._retry_at:
            try:
                self._open_logger()
            except Exception as exc:  # noqa: BLE001
                self._report("cannot reopen the CAN log", exc)
                self._retry_at = time.monotonic() + self.retry_s
        written = self._write_frames(frames)
        if self._logger is not None:
            written = self._flush(written, fsync)
        self.frames_written += written  # confirmed: in the OS (and on disk with fsync)
        return written

    def close(self) -> None:
        """Close the log and rename it to its number (never raises: errors are reported).  Write first."""
        self._closed = True
        logger, self._logger = self._logger, None
        if logger is not None:
            try:
                logger.stop()
                self._rotate_current()
            except Exception as exc:  # noqa: BLE001
                self._report(f"closing the CAN log {self.path}", exc)

    # ---- internals ----------------------------------------------------------------------------
    def _write_frames(self, frames: deque) -> int:
        """Pop and write the frames; the count written since the last failure (a failure drops the log)."""
        logger = self._logger
        written = 0
        while True:
            try:
                msg, tx, stamp = frames.popleft()
            except IndexError:
                break
            if logger is None:
                self.dropped += 1
                continue
            if tx == msg.is_rx or stamp is not None or msg.channel is not None:
                msg = copy.copy(msg)
                msg.is_rx = not tx
                msg.channel = None  # the writer then names the log's interface, self.channel
                if stamp is not None:
                    msg.timestamp = stamp
            try:
                logger.on_message_received(msg)
            except Exception as exc:  # noqa: BLE001 - OSError, or ValueError on a file a failed rotation closed
                self._report(f"writing the CAN log {self.path}", exc)
                self.dropped += written + 1  # the batch's buffered frames are not confirmed
                written = 0
                self._drop_logger()
                logger = None
                continue
            written += 1
        return written

    def _flush(self, written: int, fsync: bool) -> int:
        """Flush (and fsync) the batch of ``written`` frames; what is confirmed (0 if it failed: the log is dropped)."""
        try:
            self._logger.writer.file.flush()
            if fsync:
                os.fsync(self._logger.writer.file.fileno())
        except Exception as exc:  # noqa: BLE001
            self._report(f"flushing the CAN log {self.path}", exc)
            self.dropped += written
            self._drop_logger()
            return 0
        return written

    def _rotation_name(self, default_name: str) -> str:
        seq = self._next_seq
        while (self.directory / f"can-{seq:06d}.log").exists():
            seq += 1
        self._next_seq = seq
        return str(self.directory / f"can-{seq:06d}.log")

    def _rotate(self, source: str, dest: str) -> None:
        """Finish a closed log: fsync it, rename it to its number, fsync the directory."""
        src = Path(source)
        if not src.exists():
            return
        fsync_path(src)
        os.rename(src, dest)
        self._next_seq += 1
        self.rotations += 1
        fsync_path(self.directory)

    def _rotate_current(self) -> None:
        """Rename ``can.log`` (a crashed or broken run's file, or ours on close) to the next number."""
        current = self.path
        if current.exists():
            self._rotate(str(current), self._rotation_name(str(current)))

    def _open_logger(self) -> None:
        self._rotate_current()
        logger = can.SizedRotatingLogger(str(self.path), max_bytes=self.max_log_bytes, channel=self.channel)
        logger.namer = self._rotation_name
        logger.rotator = self._rotate
        self._logger = logger
        fsync_path(self.directory)

    def _drop_logger(self) -> None:
        logger, self._logger = self._logger, None
        self._retry_at = time.monotonic() + self.retry_s
        if logger is not None:
            try:
                logger.stop()
            except Exception:  # noqa: BLE001 - a broken file may fail to flush on close; it is closed anyway
                pass
