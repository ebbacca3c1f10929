"""A recorded CAN log read back for a replay (:func:`read_log`): its frames in order, and what was skipped and why.

Any log python-can reads (candump ``.log``, ``.asc``, ``.blf``, …, by suffix) through
:class:`can.LogReader`; a run directory of ``wlctl run --run-dir`` stands for its
CAN logs in time order (:func:`~wlctl.control.rundir.can_log_files`).  A candump ``.log`` is read a
line at a time, each line through python-can's own parser, so one bad line is skipped, reported
(``unparsable``, line number, the parser's message) and the rest read; a last line without its
newline is reported as ``truncated``.  Other formats are read until their reader fails
(``unreadable``: the frame index and the error; the frames before it are kept); a ``.blf`` shorter than
its header records, and an ``.asc`` without its closing ``End TriggerBlock``, are reported as
``truncated`` (python-can's readers stop at the cut silently).  An empty file is reported as ``empty``, and
a file whose suffix names no format python-can reads is refused (``ValueError``).  A frame whose
timestamp goes back by more than ``REORDER_TOLERANCE_S`` from the newest one of its direction
read so far is skipped (``out_of_order``): reordered traffic would feed the filters a false
history.  Received and sent frames are checked apart: a recorded run stamps received frames with
the kernel's receive time and sent ones with the controller's cycle time, and the log holds them in
the order the controller read and sent them, so a frame that arrived during a cycle's compute is
logged after that cycle's command with an earlier stamp, and that is its true place.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import can
from can.io.player import MESSAGE_READERS

from ..soil.params import SoilParams
from .rundir import can_log_files, read_digs, theta_of

#: s: a frame older than the newest one read by more than this is out of order (skipped).
REORDER_TOLERANCE_S = 0.001
#: How many skipped lines / frames the report lists one by one (all are counted).
REPORT_ITEMS = 20


@dataclass
class LogReport:
    """What reading the log found: frames read per file, and what was skipped, by reason."""

    files: list[str] = field(default_factory=list)
    frames: int = 0
    inputs: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    details: list[str] = field(default_factory=list)

    def skip(self, reason: str, where: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1
        if len(self.details) < REPORT_ITEMS:
            self.details.append(f"{where}: {reason}")


def log_paths(source: str | Path) -> list[Path]:
    """The log files of ``source``: a run directory's CAN logs in order, or the file itself."""
    path = Path(source)
    if path.is_dir():
        files = can_log_files(path)
        if not files:
            raise FileNotFoundError(f"{path}: no CAN log (can/can-*.log, can/can.log) in this run directory")
        return files
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such log file or run directory")
    readable = {*MESSAGE_READERS, *(f"{suffix}.gz" for suffix in MESSAGE_READERS)}
    suffix = "".join(path.suffixes[-2:]) if path.suffix == ".gz" else path.suffix
    if suffix.lower() not in readable:
        raise ValueError(f"{path}: not a CAN log python-can reads (the suffix picks the format: "
                         f"{', '.join(sorted(MESSAGE_READERS))}, also gzipped)")
    return [path]


def _read_candump(path: Path, report: LogReport):
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = text.split("\n")
    last = len(lines) - 1  # text ending in "\n" leaves an empty last piece
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        if number - 1 == last:
            report.skip("truncated", f"{path.name}:{number} (no newline at the end of the file)")
            continue
        try:
            messages = list(can.CanutilsLogReader(io.StringIO(line)))
        except (ValueError, IndexError) as exc:
            report.skip("unparsable", f"{path.name}:{number} {exc}")
            continue
        yield from messages


def _read_other(path: Path, report: LogReport):
    count = 0
    try:
        with can.LogReader(path) as reader:
            for count, msg in enumerate(reader, start=1):
                yield msg
    except Exception as exc:  # noqa: BLE001 - any reader failure: keep what came before, say where it stopped
        report.skip("unreadable", f"{path.name}: after frame {count}: {type(exc).__name__}: {exc}")
        return
    cut = _truncation(path, reader, count)
    if cut is not None:
        report.skip("truncated", f"{path.name}: {cut}")


def _truncation(path: Path, reader, count: int) -> str | None:
    """How a log that python-can read to its end without complaint is cut short, or None (python-can's readers stop
    at the cut silently): a ``.blf`` shorter than its header records, an ``.asc`` without its closing line."""
    size, suffix = path.stat().st_size, path.suffix.lower()  # not for a gzipped log: size is the compressed one
    if suffix == ".blf" and reader.file_size > size:
        return f"{size} of the {reader.file_size} bytes its header records; {count} of its {reader.object_count} frames read"
    if suffix == ".asc":
        with open(path, "rb") as fh:
            fh.seek(max(size - 64, 0))
            if not fh.read().rstrip().endswith(b"End TriggerBlock"):
                return f"no 'End TriggerBlock' at its end ({count} frames read; the last line may be cut)"
    return None


def recorded_start_estimate(source) -> SoilParams | None:
    """The soil estimate a recorded run started from: the ``soil`` its first dig used (digs.jsonl of a run
    directory; None for a log file or a run without digs)."""
    path = Path(source)
    if not path.is_dir():
        return None
    for entry in read_digs(path).entries:
        return theta_of({"theta": entry.get("soil")})
    return None


def read_log(paths: list[Path]) -> tuple[list[can.Message], LogReport]:
    """Every frame of the logs in order, bad and reordered ones skipped and reported (module docstring)."""
    report = LogReport(files=[str(p) for p in paths])
    frames: list[can.Message] = []
    newest = {True: -math.inf, False: -math.inf}  # received (kernel clock), sent (the controller's clock)
    for path in paths:
        if path.stat().st_size == 0:
            report.skip("empty", f"{path.name}: 0 bytes")
            continue
        reader = _read_candump if path.suffix == ".log" else _read_other
        for msg in reader(path, report):
            report.frames += 1
            if not math.isfinite(msg.timestamp):
                report.skip("bad_timestamp", f"{path.name}: frame {report.frames}")
                continue
            if msg.timestamp < newest[msg.is_rx] - REORDER_TOLERANCE_S:
                report.skip("out_of_order", f"{path.name}: frame {report.frames} at {msg.timestamp:.6f} s "
                                            f"after {newest[msg.is_rx]:.6f} s")
                continue
            newest[msg.is_rx] = max(newest[msg.is_rx], msg.timestamp)
            frames.append(msg)
    return frames, report
