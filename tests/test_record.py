"""Dig-record CSV: round trip, tolerated extras, and rejection messages that name line and column."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wlctl.soil.forces import RHO_MIN
from wlctl.soil.record import COLUMNS, MIN_ROWS, UNITS, DigRecord, RecordError, parse, read, to_csv, write

SETTINGS = settings(deadline=None, max_examples=100)


def rows(n=12):
    """n valid rows as dicts (column -> text)."""
    out = []
    for i in range(n):
        values = {"t": 0.01 * i, "d": 0.02 * i, "L_t": 0.03 * i, "rho": 1.0 - 0.01 * i, "alpha": 0.785,
                  "W_load": 10.0 * i, "F_T": 1e3 + i, "F_N": -50.0 + i}
        out.append({k: repr(v) for k, v in values.items()})
    return out


def csv_text(table, columns=COLUMNS, preamble=()):
    """CSV text with the header ``columns``; ``preamble`` lines (comments, blanks) go first."""
    lines = [*preamble, ",".join(columns)]
    lines += [",".join(row.get(c, "x") for c in columns) for row in table]
    return "\n".join(lines) + "\n"


def assert_rejected(text, line, column, why):
    with pytest.raises(RecordError) as info:
        parse(text, "dig.csv")
    message = str(info.value)
    where = f"dig.csv, line {line}" + (f", column {column!r}" if column else "")
    assert message.startswith(where + ":"), message
    assert re.search(why, message), message


def record_strategy():
    finite = st.floats(-1e6, 1e6, allow_nan=False)
    nonneg = st.floats(0.0, 10.0)  # d, L_t within their physical range (wlctl.soil.ranges)

    @st.composite
    def build(draw):
        n = draw(st.integers(MIN_ROWS, 30))
        steps = draw(st.lists(st.floats(1e-6, 10.0), min_size=n, max_size=n))
        column = lambda s: np.array(draw(st.lists(s, min_size=n, max_size=n)), dtype=float)  # noqa: E731
        return DigRecord(
            t=draw(st.floats(-100.0, 100.0)) + np.cumsum(steps), d=column(nonneg), L_t=column(nonneg),
            rho=column(st.floats(RHO_MIN, np.pi - RHO_MIN)), alpha=column(st.floats(0.0, 1.57)), W_load=column(nonneg),
            F_T=column(finite), F_N=column(finite),
        )

    return build()


def assert_same(a: DigRecord, b: DigRecord):
    for c in COLUMNS:
        np.testing.assert_array_equal(getattr(a, c), getattr(b, c), err_msg=c)


# --------------------------------------------------------------------------- accepted files


@SETTINGS
@given(record=record_strategy())
def test_round_trip_through_text_is_exact(record):
    parsed = parse(to_csv(record, comment="synthetic dig\nsecond line"))
    assert_same(parsed, record)
    assert len(parsed) == len(record)
    assert all(getattr(parsed, c).dtype == float for c in COLUMNS)


def test_round_trip_through_a_file(tmp_path):
    record = parse(csv_text(rows(15)))
    path = tmp_path / "dig.csv"
    write(record, path, comment="from the test suite")
    assert path.read_text().startswith("# from the test suite\n")
    assert_same(read(path), record)
    assert_same(read(str(path)), record)


def test_values_land_in_their_columns():
    record = parse(csv_text(rows(12)))
    np.testing.assert_array_equal(record.t, 0.01 * np.arange(12))
    np.testing.assert_array_equal(record.F_N, -50.0 + np.arange(12))
    assert set(record.sample) == {"d", "L_t", "rho", "alpha", "W_load"}
    np.testing.assert_array_equal(record.sample["W_load"], 10.0 * np.arange(12))


def test_extra_columns_and_any_column_order_are_accepted():
    table = rows(12)
    for i, row in enumerate(table):
        row.update(note=f"row{i}", F_T_raw="garbage", zz="")
    columns = ("zz", "F_N", "note", *reversed(COLUMNS[:-1]), "F_T_raw")
    assert_same(parse(csv_text(table, columns)), parse(csv_text(rows(12))))


def test_comment_and_blank_lines_are_ignored():
    plain = csv_text(rows(12)).splitlines()
    noisy = ["# dig 17, soil: paper", "", "   # indented comment", plain[0], "#", *plain[1:6], "   ", "# mid-file", *plain[6:]]
    assert_same(parse("\n".join(noisy)), parse("\n".join(plain)))


def test_whitespace_around_cells_and_names_is_tolerated():
    text = csv_text(rows(12)).replace(",", " , ")
    assert_same(parse(text), parse(csv_text(rows(12))))


def test_exactly_min_rows_is_enough():
    assert len(parse(csv_text(rows(MIN_ROWS)))) == MIN_ROWS == 10


# --------------------------------------------------------------------------- rejected files


@pytest.mark.parametrize("missing", COLUMNS)
def test_missing_column_names_the_header_line_and_column(missing):
    columns = [c for c in COLUMNS if c != missing]
    assert_rejected(csv_text(rows(12), columns, preamble=("# header on line 3", "")), 3, missing, "missing column")


@SETTINGS
@given(
    row=st.integers(0, 11),
    column=st.sampled_from(COLUMNS),
    token=st.sampled_from(["nan", "NaN", "inf", "-inf", "Infinity", "abc", "", "1.0.0", "0x10", "1e", "--1"]),
    comments=st.integers(0, 3),
)
def test_bad_cell_names_its_line_and_column(row, column, token, comments):
    table = rows(12)
    table[row][column] = token
    text = csv_text(table, preamble=["# comment"] * comments)
    line = comments + 2 + row  # header on line comments + 1
    finite_number = token in ("nan", "NaN", "inf", "-inf", "Infinity")
    assert_rejected(text, line, column, "not finite" if finite_number else "not a number")


@pytest.mark.parametrize("n", [0, 1, MIN_ROWS - 1])
def test_too_few_rows(n):
    with pytest.raises(RecordError, match=rf"dig.csv: {n} data row\(s\); at least {MIN_ROWS} are needed"):
        parse(csv_text(rows(n)), "dig.csv")


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n"])
def test_no_header(text):
    with pytest.raises(RecordError, match="no header row"):
        parse(text, "dig.csv")


@pytest.mark.parametrize(
    ("column", "value", "why"),
    [
        ("t", "1e11", r"must lie in \[-1e\+10, 1e\+10\] s, got 100000000000.0"),
        ("d", "-0.001", r"must lie in \[0, 10\] m, got -0.001"),
        ("d", "1e6", r"must lie in \[0, 10\] m, got 1000000.0"),
        ("L_t", "-1", r"must lie in \[0, 10\] m"),
        ("W_load", "-5e3", r"must lie in \[0, 1e\+07\] N"),
        ("W_load", "2e7", r"must lie in \[0, 1e\+07\] N"),
        ("rho", "0", r"\[0.01, 3.13159\] rad"),
        ("rho", "3.2", r"\[0.01, 3.13159\] rad"),
        ("rho", "57", r"\[0.01, 3.13159\] rad, got 57.0 \(an angle in degrees\?"),
        ("alpha", "-0.1", r"\[0, 1.5708\) rad"),
        ("alpha", "1.5708", r"\[0, 1.5708\) rad"),
        ("F_T", "1e12", r"\[-1e\+07, 1e\+07\] N"),
        ("F_N", "-1.5e7", r"\[-1e\+07, 1e\+07\] N"),
    ],
)
def test_out_of_range_value_names_its_line_and_column(column, value, why):
    table = rows(12)
    table[4][column] = value
    assert_rejected(csv_text(table), 6, column, why)


@pytest.mark.parametrize("same", [True, False])
def test_non_increasing_time_names_the_offending_line(same):
    table = rows(12)
    table[4]["t"] = table[3]["t"] if same else "0.02"  # equal to / below the previous row's t
    assert_rejected(csv_text(table, preamble=("# c",)), 7, "t", "time must increase strictly")


def test_wrong_number_of_cells_names_the_line():
    text = csv_text(rows(12)).splitlines()
    text[5] += ",1.0"
    assert_rejected("\n".join(text), 6, None, "9 cells, header has 8")


def test_a_utf8_byte_order_mark_before_the_header_is_accepted(tmp_path):
    text = csv_text(rows(12))
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    assert_same(read(path), parse(text))


def test_a_file_that_is_not_utf8_is_rejected_naming_the_file(tmp_path):
    path = tmp_path / "latin1.csv"
    path.write_bytes("# caf\u00e9\n".encode("latin-1") + csv_text(rows(12)).encode())
    with pytest.raises(RecordError, match=rf"^{re.escape(str(path))}: not UTF-8 text \(byte 5"):
        read(path)


def test_unreadable_file(tmp_path):
    with pytest.raises(RecordError, match="cannot read"):
        read(tmp_path / "missing.csv")


def test_record_columns_must_have_equal_length():
    good = parse(csv_text(rows(12)))
    fields = {c: getattr(good, c) for c in COLUMNS}
    with pytest.raises(RecordError, match="equal length"):
        DigRecord(**{**fields, "F_N": fields["F_N"][:-1]})
    with pytest.raises(RecordError):
        DigRecord(**{**fields, "d": np.zeros((12, 1))})


def test_with_forces_replaces_only_the_force_channels():
    good = parse(csv_text(rows(12)))
    new = good.with_forces(np.ones(12), np.full(12, 2.0))
    np.testing.assert_array_equal(new.F_T, 1.0)
    np.testing.assert_array_equal(new.F_N, 2.0)
    for c in COLUMNS[:-2]:
        np.testing.assert_array_equal(getattr(new, c), getattr(good, c))


def test_every_column_has_its_si_unit():
    """The units of the paper's dig samples (time s, depth and contact length m, angles rad, forces and the
    surcharge weight N: a W_load in kg would be a factor g off), for every column in file order."""
    assert tuple(UNITS) == COLUMNS
    assert dict(UNITS) == {"t": "s", "d": "m", "L_t": "m", "rho": "rad", "alpha": "rad", "W_load": "N", "F_T": "N",
                           "F_N": "N"}
