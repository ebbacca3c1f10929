"""The run directory: its layout, reading it back, and what a restarted controller resumes from.

Layout
======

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
    └── pile.jsonl           the pile map's journal: dig starts, the cuts, the weighings (below)

The CAN logs (candump ``-L`` text) are written by :mod:`wlctl.control.canlog` and read with
:class:`can.LogReader` in the order :func:`can_log_files` gives; the dig records, ``digs.jsonl`` and
``pile.jsonl`` are written by :class:`~wlctl.control.recorder.Recorder` (formats in
:mod:`wlctl.control.recorder`) and read back with :func:`wlctl.soil.record.read`, :func:`read_digs`
and :func:`read_pile_journal`.  A line of ``digs.jsonl`` or ``pile.jsonl`` that is not a JSON object
(a torn last line after a crash, or corruption) is skipped, counted and logged at warning.

Restart
=======

``wlctl run --run-dir RUN`` restarted on the directory of a previous process (systemd's
``Restart=on-failure``) resumes from what that process recorded (:func:`resume`):

* the **soil estimate**: the last valid ``theta`` in ``digs.jsonl``
  (:func:`last_soil_estimate`);
* the **dig numbering**: the next dig is numbered after the last one recorded
  (:attr:`~wlctl.control.recorder.Recorder.next_index`);
* the **pile map**: the linear pile of slope α with every cut of ``pile.jsonl`` applied again, in
  order (:func:`rebuild_pile`), so the first dig after the restart meets the pile as the previous
  process left it, not the untouched pile;
* the **fill factors**: the ``fill_factor`` of every ``weighed`` line, in order
  (:func:`fill_factors`), so that the payload feedback (:mod:`wlctl.control.filling`) goes on as the previous
  process left it;
* a **lost dig**: a dig the previous process started but never recorded (it stopped during the dig,
  or before the dig's result line was written) gets a ``digs.jsonl`` line with ``"identification":
  "lost"``, ``theta`` null, ``csv`` null and ``lost`` saying why, and the next dig is numbered after it.

``pile.jsonl`` (the pile map's journal, written by the controller through the recorder, fsynced per
line, one JSON object per line):

=================  ==========================================================================
``event``          fields
=================  ==========================================================================
``dig_started``    ``dig``: the number the dig will have, ``timestamp`` (unix s)
``cut``            ``dig``, ``complete`` (true: the dig finished; false: a fault cut it short, its
                   record was dropped), ``x_m``, ``z_m``: the estimated tip path the map was cut
                   along (pile frame, m), ``timestamp``
``weighed``        ``dig``, ``payload_kg``: the bucket weighed at the end of CARRY, ``area_m2``: the
                   area the dig swept below the map, ``density_kg_per_m3``: their bulk density or
                   null (:mod:`wlctl.control.weighing`), ``placed_payload_kg``, ``fill_factor``: the
                   payload the plan swept on the map where it was placed and their ratio κ or null
                   (:mod:`wlctl.control.filling`), ``timestamp``; a restart reads the fill factors
=================  ==========================================================================

A torn or unreadable line (a crash during the append) is skipped and logged, as in ``digs.jsonl``.
A cut lost that way, or the part of a dig dug before the process died, is missing from the rebuilt map
(the machine's own truth is not on the bus): the next dig's record then measures depth against a map
that is too high there, which the estimate's tracking copes with as with any map error.
"""

from __future__ import annotations

import errno
import json
import logging
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..soil.params import SoilParams
from ..soil.surface import Pile

if TYPE_CHECKING:
    from .recorder import Recorder

log = logging.getLogger(__name__)

CAN_DIR = "can"
CAN_CURRENT = "can.log"
DIGS_DIR = "digs"
DIGS_JSONL = "digs.jsonl"
PILE_JSONL = "pile.jsonl"
CAN_NUMBERED = re.compile(r"^can-(\d+)\.log$")  # a finished CAN log: its number
DIG_CSV = re.compile(r"^dig-(\d+)(?:-\d+)?\.csv$")  # a dig record: its dig's index


def fsync_path(path: Path) -> None:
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
    return _read_json_lines(Path(directory) / DIGS_JSONL)


def _read_json_lines(path: Path) -> DigLog:
    """The JSON objects of the lines of ``path`` and the lines skipped (:func:`read_digs`)."""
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
        return SoilParams.from_dict(theta)
    except (TypeError, ValueError):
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
        (int(m.group(1)), p) for p in can_dir.iterdir() if (m := CAN_NUMBERED.match(p.name)) and p.is_file()
    )
    files = [p for _, p in numbered]
    if (can_dir / CAN_CURRENT).is_file():
        files.append(can_dir / CAN_CURRENT)
    return files


def last_can_log_number(directory: str | Path) -> int:
    """The highest number of a finished CAN log ``can/can-NNNNNN.log`` (0: none)."""
    can_dir = Path(directory) / CAN_DIR
    return max((int(m.group(1)) for p in can_dir.iterdir() if (m := CAN_NUMBERED.match(p.name))), default=0)


def last_dig_index(directory: str | Path) -> int:
    """The highest dig index in ``digs/`` file names and in ``digs.jsonl`` (0: none)."""
    digs_dir = Path(directory) / DIGS_DIR
    last = max((int(m.group(1)) for p in digs_dir.iterdir() if (m := DIG_CSV.match(p.name))), default=0)
    for entry in read_digs(directory).entries:
        if isinstance(entry.get("index"), int):
            last = max(last, entry["index"])
    return last


# --------------------------------------------------------------------------------------------
# restart


@dataclass(frozen=True)
class Resume:
    """A restarted controller's starting point (module docstring)."""

    soil: SoilParams | None  # the last soil estimate recorded (None: none)
    digs_before: int  # digs numbered so far: the next dig is digs_before + 1
    pile: Pile  # the pile map as the previous process left it
    cuts: int  # cuts replayed onto the map
    lost: int | None  # the dig marked lost, if any
    fill_factors: tuple[float, ...] = ()  # the weighed digs' fill factors κ, in order (fill_factors)


def read_pile_journal(directory: str | Path) -> list[dict]:
    """The readable events of ``directory/pile.jsonl`` in order (empty if there is none)."""
    path = Path(directory) / PILE_JSONL
    lines = _read_json_lines(path)
    events = [event for event in lines.entries if event.get("event") in ("dig_started", "cut", "weighed")]
    skipped = len(lines.skipped) + len(lines.entries) - len(events)
    if skipped:
        log.warning("%s: skipped %d unreadable line(s)", path, skipped)
    return events


def rebuild_pile(events: list[dict], alpha: float) -> tuple[Pile, int]:
    """The linear pile of slope ``alpha`` (rad, toe at 0) cut along every ``cut`` event, in order; and the cut count."""
    pile, cuts = Pile(alpha=alpha), 0
    for event in events:
        if event["event"] == "cut" and len(event.get("x_m") or ()) >= 2:
            pile.cut(event["x_m"], event["z_m"])
            cuts += 1
    return pile, cuts


def fill_factors(events: list[dict]) -> tuple[float, ...]:
    """The ``fill_factor`` of every ``weighed`` event, in order: finite and > 0 (a dig not weighed has null)."""
    factors = (event.get("fill_factor") for event in events if event["event"] == "weighed")
    return tuple(float(k) for k in factors if isinstance(k, (int, float)) and math.isfinite(k) and k > 0)


def _unrecorded_dig(events: list[dict], last_recorded: int) -> int | None:
    """The dig the journal shows started (and, if cut, finished) but ``digs.jsonl`` does not hold, or None."""
    for event in reversed([e for e in events if e["event"] != "weighed"]):
        dig = int(event.get("dig", 0))
        if dig <= last_recorded:
            return None
        if event["event"] == "dig_started" or event.get("complete"):
            return dig
        return None  # a dig a fault cut short: dropped on purpose (its fault is in the log), not lost
    return None


def resume(directory: str | Path, recorder: Recorder, alpha: float) -> Resume:
    """The starting point of a controller restarted on ``directory`` (module docstring); a lost dig is
    recorded through ``recorder`` (the directory's recorder, already open)."""
    events = read_pile_journal(directory)
    pile, cuts = rebuild_pile(events, alpha)
    last = recorder.next_index - 1
    lost = _unrecorded_dig(events, last)
    if lost is not None:
        recorder.write_lost_dig(lost, "the controller process stopped during this dig or before its record was written")
        log.warning("dig %d of the previous process was not recorded: marked lost in %s", lost, directory)
    return Resume(last_soil_estimate(directory), recorder.next_index - 1, pile, cuts, lost, fill_factors(events))
