"""TOML configuration: the one table reader of every config file, and the soil files (``configs/soils/*.toml``).

Every config (``configs/*.toml``, soil and truth-soil files) has units in its keys and is read table by table with
:func:`read_table`: a schema of :class:`Key` per table (kind, physical range where :mod:`wlctl.soil.ranges` has one,
required or not); a missing, unknown, mistyped or out-of-range key is a :class:`ConfigError` naming the file, the
table and the key.  :func:`checked` does the same for what a settings object refuses after reading.

A soil file holds a ``[soil]`` table (θ, SI) and an optional ``[environment]`` table (w, b, α)::

    [soil]
    gamma_kg_per_m3 = 1850.0
    C_Pa = 518.0
    C_a_Pa = 53.8
    phi_rad = 0.075
    delta_rad = 0.609
    k_c_N_per_m_n_plus_1 = 1930.0
    k_phi_N_per_m_n_plus_2 = 190.0
    n = 0.94

    [environment]
    w_m = 1.69
    b_m = 0.03
    alpha_rad = 0.785

A soil is named by a path or by the stem of a file in the packaged ``configs/soils``.  Every value must lie in its
physical range (:mod:`wlctl.soil.ranges`, docs/model.md "Input ranges").
"""

from __future__ import annotations

import tomllib
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from .soil import ranges
from .soil.params import Environment, SoilParams

#: Config key of each soil parameter.
SOIL_KEYS: dict[str, str] = {
    "gamma": "gamma_kg_per_m3",
    "C": "C_Pa",
    "C_a": "C_a_Pa",
    "phi": "phi_rad",
    "delta": "delta_rad",
    "k_c": "k_c_N_per_m_n_plus_1",
    "k_phi": "k_phi_N_per_m_n_plus_2",
    "n": "n",
}
ENVIRONMENT_KEYS: dict[str, str] = {"w": "w_m", "b": "b_m", "alpha": "alpha_rad"}


class ConfigError(ValueError):
    """A configuration file that is missing, malformed or has out-of-range values."""


def config_dir() -> Path:
    """The packaged configs (wheel install) or the checkout's ``configs/`` (editable install)."""
    packaged = Path(__file__).parent / "configs"
    return packaged if packaged.is_dir() else Path(__file__).resolve().parents[1] / "configs"


def soil_path(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return path
    candidate = config_dir() / "soils" / f"{name_or_path}.toml"
    if not candidate.exists():
        known = sorted(p.stem for p in (config_dir() / "soils").glob("*.toml"))
        raise ConfigError(f"unknown soil {str(name_or_path)!r}; known: {', '.join(known)}")
    return candidate


def load_toml(path: Path) -> dict:
    """The parsed TOML file; :class:`ConfigError` if it cannot be read, is not UTF-8 or not TOML."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); TOML files are UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None


#: Each :class:`Key` kind but ``number`` and ``numbers``: what its value must be (as messages say it) and the test.
_KINDS = {
    "whole": ("a whole number", lambda v: isinstance(v, int) and not isinstance(v, bool)),
    "flag": ("true or false", lambda v: isinstance(v, bool)),
    "text": ("a non-empty string", lambda v: isinstance(v, str) and v != ""),
    "table": ("a table", lambda v: isinstance(v, dict)),
}


@dataclass(frozen=True)
class Key:
    """How :func:`read_table` reads one key: its kind, the accepted range of a number, whether it may be absent.

    ``kind`` is ``"number"`` (a finite int or float, read as a float), ``"whole"`` (a TOML integer, read as an int),
    ``"flag"`` (true or false), ``"text"`` (a non-empty string), ``"numbers"`` (a list of ``length`` finite numbers,
    read as a tuple of floats; ``names`` says what they are in messages, e.g. ``"[x, z]"``) or ``"table"`` (a
    sub-table, read as its dict).  A number must lie in ``range`` (a :class:`~wlctl.soil.ranges.Range`, with its
    unit; any finite number by default).
    """

    kind: str = "number"
    range: ranges.Range = ranges.FINITE
    length: int = 0
    names: str = ""
    required: bool = True

    def read(self, value):
        """``value`` as this key's type; ``ValueError("must be ..., got ...")`` if it is not one."""
        if self.kind == "number":
            problem = self.range.problem(value)
            if problem is not None:
                raise ValueError(problem)
            return float(value)
        if self.kind == "numbers":
            if not (isinstance(value, list) and len(value) == self.length
                    and all(ranges.FINITE.problem(v) is None for v in value)):
                raise ValueError(f"must be a list of {self.length} finite numbers {self.names}".rstrip()
                                 + f", got {value!r}")
            return tuple(float(v) for v in value)
        what, ok = _KINDS[self.kind]
        if not ok(value):
            raise ValueError(f"must be {what}, got {value!r}")
        return value

    @classmethod
    def like(cls, default, required: bool = True) -> "Key":
        """The key that reads a value of the type of ``default`` (bool, int, str, a tuple of numbers, else a number)."""
        if isinstance(default, tuple):
            return cls("numbers", length=len(default), required=required)
        kind = ("flag" if isinstance(default, bool) else "whole" if isinstance(default, int)
                else "text" if isinstance(default, str) else "number")
        return cls(kind, required=required)


NUMBER, WHOLE, FLAG, TEXT, TABLE = Key(), Key("whole"), Key("flag"), Key("text"), Key("table")


def numbers(length: int, names: str = "") -> Key:
    """A list of ``length`` finite numbers (``names``: what they are, in messages)."""
    return Key("numbers", length=length, names=names)


def _where(path: Path, table: str) -> str:
    return f"{path}: [{table}]" if table else f"{path}:"


def read_table(doc: dict, path: Path, table: str, schema: dict[str, Key], required: bool = True) -> dict:
    """``{key: value}`` of ``[table]`` of the parsed TOML ``doc`` of ``path``, each key read by its :class:`Key`.

    ``table`` is dotted for a sub-table (``"actuators.boom"``) and ``""`` for the file's top level (whose tables are
    then keys of kind ``"table"``).  The table's keys must be those of ``schema``; one not ``required`` may be absent
    (it is left out), and so may the table if not ``required`` (``{}``).  Anything else is a :class:`ConfigError`
    naming the file, the table and the key, and what was expected (type, unit and range).
    """
    section = doc
    for part in table.split(".") if table else ():
        section = section.get(part) if isinstance(section, dict) else None
    if section is None and not required:
        return {}
    if not isinstance(section, dict):
        raise ConfigError(f"{path}: missing [{table}] table")
    where = _where(path, table)
    unknown = sorted(set(section) - set(schema))
    if unknown:
        what = "has unknown key(s)" if table else "unknown table(s)/key(s)"
        raise ConfigError(f"{where} {what} {', '.join(unknown)}; expected {', '.join(schema)}")
    values = {}
    for key, spec in schema.items():
        if key in section:
            try:
                values[key] = spec.read(section[key])
            except ValueError as exc:
                raise ConfigError(f"{where} {key} {exc}") from None
        elif spec.required:
            missing = f"[{key}] table" if spec.kind == "table" else key
            raise ConfigError(f"{where} is missing {missing}" if table else f"{where} missing {missing}")
    return values


def read_quantities(doc: dict, path: Path, table: str, keys: dict[str, str]) -> dict[str, float]:
    """``{name: value}`` of ``[table]``, whose keys are exactly ``keys`` (name → config key), each within its
    physical range ``RANGES[name]`` (:mod:`wlctl.soil.ranges`)."""
    values = read_table(doc, path, table, {key: Key(range=ranges.RANGES[name]) for name, key in keys.items()})
    return {name: values[key] for name, key in keys.items()}


@contextmanager
def checked(path: Path, table: str = ""):
    """Turn a ``ValueError`` raised inside (a settings object refusing the values read) into a
    :class:`ConfigError` naming the file and the table."""
    try:
        yield
    except ConfigError:
        raise
    except ValueError as exc:
        raise ConfigError(f"{_where(path, table)} {exc}") from None


def load_soil(name_or_path: str | Path) -> tuple[SoilParams, Environment | None]:
    """Soil parameters (SI) and the environment, if the file has one."""
    path = soil_path(name_or_path)
    doc = load_toml(path)
    with checked(path):
        soil = SoilParams(**read_quantities(doc, path, "soil", SOIL_KEYS))
        env = Environment(**read_quantities(doc, path, "environment", ENVIRONMENT_KEYS)) if "environment" in doc else None
    return soil, env


def default_environment() -> Environment:
    """The paper's environment (w, b, α) from ``configs/soils/paper.toml``."""
    _, env = load_soil("paper")
    assert env is not None
    return env
