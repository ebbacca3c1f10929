"""The run directory's JSON lines (``digs.jsonl``, ``pile.jsonl``): the JSON rule, and the append that survives a crash.

JSON rule (no NaN in the file): numpy scalars and arrays, tuples, dataclasses (``SoilParams``) and
paths become their JSON equivalents; a float NaN / +inf / −inf becomes ``null`` and anything else
JSON cannot hold becomes its ``repr`` string, and each such value is listed in
``"converted": {"path.to.key": "nan" | "inf" | "-inf" | "repr"}`` (key present only if something
was converted).  The file is written with ``allow_nan=False``, so it is strict JSON.

Append (:func:`append`): one line (UTF-8, ``\\n``-terminated), flushed and fsynced, and the
directory fsynced when the file was created.  A crash in the middle of an append can leave a torn
last line: the next append first terminates it with ``\\n``, so it stays one unreadable line (skipped
by the readers, :mod:`wlctl.control.rundir`) and never corrupts the new one.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path, PurePath
from typing import Any

import numpy as np

from ..soil.params import SoilParams
from .rundir import fsync_path

#: Keys the recorder sets in every digs.jsonl line.
RESERVED_KEYS: tuple[str, ...] = ("index", "timestamp", "csv")


def _jsonable(value: Any, path: str, converted: dict[str, str]) -> Any:
    """``value`` under the JSON rule (module docstring); what is converted is added to ``converted`` by its path."""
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


def json_line(index: int, timestamp: float, csv: str | None, result: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON object of one dig (:mod:`wlctl.control.recorder`: ``digs.jsonl``; the JSON rule); never contains NaN or inf."""
    converted: dict[str, str] = {}
    out: dict[str, Any] = {"index": int(index), "timestamp": float(timestamp), "csv": csv}
    for key, value in result.items():
        key = str(key)
        if key in RESERVED_KEYS or key == "converted":
            continue
        out[key] = _jsonable(value, key, converted)
    if converted:
        out["converted"] = converted
    return out


def event_line(event: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON object of one ``pile.jsonl`` event under the JSON rule."""
    converted: dict[str, str] = {}
    line = _jsonable(event, "", converted)
    return {**line, "converted": converted} if converted else line


def append(path: Path, line: Mapping[str, Any]) -> None:
    """Append ``line`` to the JSON lines file ``path`` durably (module docstring); raises OSError on a write error."""
    data = (json.dumps(line, allow_nan=False, ensure_ascii=False) + "\n").encode("utf-8")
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
        fsync_path(path.parent)
