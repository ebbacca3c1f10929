"""What a run directory tells a restarted controller: its soil estimate, its dig numbering and its pile map.

``wlctl run --run-dir RUN`` restarted on the directory of a previous process (systemd's
``Restart=on-failure``) resumes from what that process recorded (:func:`resume`):

* the **soil estimate**: the last valid ``theta`` in ``digs.jsonl``
  (:func:`~wlctl.control.recorder.last_soil_estimate`);
* the **dig numbering**: the next dig is numbered after the last one recorded
  (:attr:`~wlctl.control.recorder.Recorder.next_index`);
* the **pile map**: the linear pile of slope α with every cut of ``pile.jsonl`` applied again, in
  order (:func:`rebuild_pile`), so the first dig after the restart meets the pile as the previous
  process left it, not the untouched pile;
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
=================  ==========================================================================

A torn or unreadable line (a crash during the append) is skipped and logged, as in ``digs.jsonl``.
A cut lost that way, or the part of a dig dug before the process died, is missing from the rebuilt map
(the machine's own truth is not on the bus): the next dig's record then measures depth against a map
that is too high there, which the estimate's tracking copes with as with any map error.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

from ..soil.params import SoilParams
from ..soil.surface import Pile
from .recorder import PILE_JSONL, Recorder, last_soil_estimate

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Resume:
    """A restarted controller's starting point (module docstring)."""

    soil: SoilParams | None  # the last soil estimate recorded (None: none)
    digs_before: int  # digs numbered so far: the next dig is digs_before + 1
    pile: Pile  # the pile map as the previous process left it
    cuts: int  # cuts replayed onto the map
    lost: int | None  # the dig marked lost, if any


def read_pile_journal(directory: str | Path) -> list[dict]:
    """The readable events of ``directory/pile.jsonl`` in order (empty if there is none)."""
    path = Path(directory) / PILE_JSONL
    try:
        lines = path.read_bytes().split(b"\n")
    except FileNotFoundError:
        return []
    events, skipped = [], 0
    for raw in lines:
        if not raw.strip():
            continue
        try:
            event = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            skipped += 1
            continue
        if isinstance(event, dict) and event.get("event") in ("dig_started", "cut"):
            events.append(event)
        else:
            skipped += 1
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


def _unrecorded_dig(events: list[dict], last_recorded: int) -> int | None:
    """The dig the journal shows started (and, if cut, finished) but ``digs.jsonl`` does not hold, or None."""
    for event in reversed(events):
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
    return Resume(last_soil_estimate(directory), recorder.next_index - 1, pile, cuts, lost)
