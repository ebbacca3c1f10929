"""Dig record: the per-sample CSV that the controller writes for every dig and identification reads.

Columns (header row, any order; more columns are allowed and ignored; ``#`` lines are comments):

========  ====  =================================================
t         s     sample time
d         m     penetration depth (vertical, tip below surface)
L_t       m     blade length in contact with soil
rho       rad   rake angle of the effective blade, in [0.01, π − 0.01]
alpha     rad   pile slope at the tip, in [0, π/2)
W_load    N     weight of the soil already in the bucket
F_T, F_N  N     measured tangential / normal tip force (T–N frame)
========  ====  =================================================

Every value must be finite and within its column's physical range (:data:`wlctl.soil.ranges.RANGES`, docs/model.md
"Input ranges"); a UTF-8 byte-order mark before the header is accepted.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .forces import SAMPLE_FIELDS
from .ranges import RANGES

#: The dig record's columns in file order: time, the model inputs (:data:`~wlctl.soil.forces.SAMPLE_FIELDS`), the
#: measured forces.  With :data:`UNITS`, the one definition of the columns (the worker, the recorder and the loop's
#: dig buffer use it).
COLUMNS: tuple[str, ...] = ("t", *SAMPLE_FIELDS, "F_T", "F_N")
#: The SI unit of every column (the module docstring's table), in :data:`COLUMNS` order.
UNITS: Mapping[str, str] = MappingProxyType(
    {"t": "s", "d": "m", "L_t": "m", "rho": "rad", "alpha": "rad", "W_load": "N", "F_T": "N", "F_N": "N"})
MIN_ROWS = 10


class RecordError(ValueError):
    """A dig record that cannot be used; the message names the file, row and column."""


@dataclass(frozen=True)
class DigRecord:
    """One dig's samples as float arrays of equal length (units in the module docstring)."""

    t: np.ndarray
    d: np.ndarray
    L_t: np.ndarray
    rho: np.ndarray
    alpha: np.ndarray
    W_load: np.ndarray
    F_T: np.ndarray
    F_N: np.ndarray

    def __post_init__(self) -> None:
        lengths = {name: np.shape(getattr(self, name)) for name in COLUMNS}
        if len(set(lengths.values())) != 1 or len(next(iter(lengths.values()))) != 1:
            raise RecordError(f"dig record columns must be 1-D arrays of equal length, got {lengths}")

    def __len__(self) -> int:
        return len(self.t)

    @property
    def sample(self) -> dict[str, np.ndarray]:
        """The model inputs (:data:`~wlctl.soil.forces.SAMPLE_FIELDS`) as a dict of arrays."""
        return {name: getattr(self, name) for name in SAMPLE_FIELDS}

    def with_forces(self, f_t, f_n) -> "DigRecord":
        return DigRecord(**{**{n: getattr(self, n) for n in COLUMNS}, "F_T": np.asarray(f_t, float), "F_N": np.asarray(f_n, float)})


def _fail(source: str, line: int | None, column: str | None, why: str) -> RecordError:
    where = source
    if line is not None:
        where += f", line {line}"
    if column is not None:
        where += f", column {column!r}"
    return RecordError(f"{where}: {why}")


def parse(text: str, source: str = "<record>") -> DigRecord:
    """Parse and validate dig-record CSV text; raise :class:`RecordError` naming line and column."""
    text = text.removeprefix("\ufeff")  # a UTF-8 byte-order mark (spreadsheet exports) is not part of the header
    lines = [(i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise _fail(source, None, None, "no header row")
    header_line, header = lines[0]
    names = [h.strip() for h in next(csv.reader([header]))]
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        hint = "; it is not comma-separated" if "," not in header and any(c in header for c in ";\t") else ""
        raise _fail(source, header_line, missing[0], f"missing column(s) {', '.join(missing)} in header{hint}")
    index = {c: names.index(c) for c in COLUMNS}
    rows = lines[1:]
    if len(rows) < MIN_ROWS:
        raise _fail(source, None, None, f"{len(rows)} data row(s); at least {MIN_ROWS} are needed")
    data = np.empty((len(rows), len(COLUMNS)))
    for r, (line_no, line) in enumerate(rows):
        cells = next(csv.reader([line]))
        if len(cells) != len(names):
            raise _fail(source, line_no, None, f"{len(cells)} cells, header has {len(names)}")
        for j, column in enumerate(COLUMNS):
            cell = cells[index[column]].strip()
            try:
                value = float(cell)
            except ValueError:
                raise _fail(source, line_no, column, f"not a number: {cell!r}") from None
            if not np.isfinite(value):
                raise _fail(source, line_no, column, f"not finite: {cell!r}")
            problem = RANGES[column].problem(value)
            if problem is not None:
                raise _fail(source, line_no, column, problem)
            data[r, j] = value
    if np.any(np.diff(data[:, 0]) <= 0):
        bad = int(np.flatnonzero(np.diff(data[:, 0]) <= 0)[0]) + 1
        raise _fail(source, rows[bad][0], "t", "time must increase strictly")
    return DigRecord(**{c: data[:, j].copy() for j, c in enumerate(COLUMNS)})


def read(path: str | Path) -> DigRecord:
    """Read and validate a dig-record CSV file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise RecordError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise RecordError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); a dig record is UTF-8 CSV") from None
    return parse(text, str(path))


def to_csv(record: DigRecord, comment: str | None = None) -> str:
    out = io.StringIO()
    if comment:
        for line in comment.splitlines():
            out.write(f"# {line}\n")
    out.write(",".join(COLUMNS) + "\n")
    for row in np.column_stack([getattr(record, c) for c in COLUMNS]):
        out.write(",".join(repr(float(v)) for v in row) + "\n")
    return out.getvalue()


def write(record: DigRecord, path: str | Path, comment: str | None = None) -> None:
    Path(path).write_text(to_csv(record, comment))
