"""TOML configuration: soil files (``configs/soils/*.toml``) with units in every key.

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
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); TOML files are UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None


def _table(doc: dict, table: str, keys: dict[str, str], path: Path, limits=None) -> dict[str, float]:
    """``{name: value}`` of ``[table]``, whose keys are exactly ``keys`` (name → config key): finite numbers, each
    within ``limits[name]`` where given (a :class:`~wlctl.soil.ranges.Range`); :class:`ConfigError` names the key."""
    section = doc.get(table)
    if not isinstance(section, dict):
        raise ConfigError(f"{path}: missing [{table}] table")
    unknown = sorted(set(section) - set(keys.values()))
    if unknown:
        raise ConfigError(f"{path}: [{table}] has unknown key(s) {', '.join(unknown)}; expected {', '.join(keys.values())}")
    values = {}
    for name, key in keys.items():
        if key not in section:
            raise ConfigError(f"{path}: [{table}] is missing {key}")
        limit = (limits or {}).get(name, ranges.FINITE)
        problem = limit.problem(section[key])
        if problem is not None:
            raise ConfigError(f"{path}: [{table}] {key} {problem}")
        values[name] = float(section[key])
    return values


def load_soil(name_or_path: str | Path) -> tuple[SoilParams, Environment | None]:
    """Soil parameters (SI) and the environment, if the file has one."""
    path = soil_path(name_or_path)
    doc = load_toml(path)
    try:
        soil = SoilParams(**_table(doc, "soil", SOIL_KEYS, path, ranges.RANGES))
        env = Environment(**_table(doc, "environment", ENVIRONMENT_KEYS, path, ranges.RANGES)) if "environment" in doc else None
    except ValueError as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{path}: {exc}") from None
    return soil, env


def default_environment() -> Environment:
    """The paper's environment (w, b, α) from ``configs/soils/paper.toml``."""
    _, env = load_soil("paper")
    assert env is not None
    return env
