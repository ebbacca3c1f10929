"""Planner settings from ``configs/planner.toml`` (SI units, named in every key; docs/planner.md)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from .. import config

STATE_NAMES: tuple[str, ...] = ("m_p", "v_b", "omega_b", "tilt", "x_b", "z_b")
STATE_UNITS: tuple[str, ...] = ("kg", "m/s", "rad/s", "rad", "m", "m")
INPUT_NAMES: tuple[str, ...] = ("u_l", "u_r")
INPUT_UNITS: tuple[str, ...] = ("m/s^2", "rad/s^2")
SOLVERS: tuple[str, ...] = ("fatrop", "ipopt")

#: Largest horizon and solver iteration count accepted: the NLP's size and a solve's time grow with them (the paper:
#: N = 50, 150 iterations), and past these a plan takes minutes to hours on the ECU.
MAX_N = 1000
MAX_ITER = 10000

_STATE_KEYS = ("payload_kg", "v_b_m_per_s", "omega_b_rad_per_s", "tilt_rad", "x_b_m", "z_b_m")
_INPUT_KEYS = ("u_l_m_per_s2", "u_r_rad_per_s2")


@dataclass(frozen=True)
class BucketModel:
    """Bucket constants of the tip dynamics and power (eqs. 15–18) and of the blade geometry."""

    Theta: float  # rad, angle between v_b and r·ω_b
    r: float  # m, tip to soil centre of mass
    F_B: float  # N, bucket weight
    rho0: float  # rad, effective-blade angle at zero tilt
    blade_length: float  # m
    depth_eps: float  # m, smoothing of the contact depth


@dataclass(frozen=True)
class CheckTolerances:
    """What the plan check accepts: bound excess, RK4 defect (per state, SI), exit gap (m), payload shortfall (kg)."""

    bound: float
    dynamics: float
    exit: float
    payload: float


@dataclass(frozen=True)
class PlannerSettings:
    """Everything the planner uses besides soil, machine width/blade and pile; built by :func:`load`."""

    N: int
    dt: float  # s
    x_lower: tuple[float, ...]  # per state, units of STATE_UNITS
    x_upper: tuple[float, ...]
    u_lower: tuple[float, ...]  # per input, units of INPUT_UNITS
    u_upper: tuple[float, ...]
    m_min: float  # kg
    x0: tuple[float, ...]
    lam: float  # weight of the input-rate penalty
    P_ref: float  # W
    bucket: BucketModel
    solver: str
    max_iter: int
    tol: float
    check: CheckTolerances

    def __post_init__(self) -> None:
        if not (2 <= self.N <= MAX_N and self.dt > 0):
            raise ValueError(f"need N in [2, {MAX_N}] and dt > 0 s, got N={self.N}, dt={self.dt}")
        if not 1 <= self.max_iter <= MAX_ITER:
            raise ValueError(f"need max_iter in [1, {MAX_ITER}], got {self.max_iter}")
        for name, lo, hi, size in (("state", self.x_lower, self.x_upper, 6), ("input", self.u_lower, self.u_upper, 2)):
            if len(lo) != size or len(hi) != size or not np.all(np.asarray(lo) <= np.asarray(hi)):
                raise ValueError(f"{name} bounds must be {size} (low, high) pairs with low <= high")
        if len(self.x0) != 6 or not np.all(np.isfinite(self.x0)):
            raise ValueError(f"x0 must be 6 finite numbers {STATE_NAMES}, got {self.x0}")
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown solver {self.solver!r}; choose one of {', '.join(SOLVERS)}")
        numbers = {"dt": self.dt, "m_min": self.m_min, "lambda": self.lam, "P_ref": self.P_ref, "tol": self.tol,
                   **{f"bucket.{f.name}": getattr(self.bucket, f.name) for f in fields(self.bucket)},
                   **{f"check.{f.name}": getattr(self.check, f.name) for f in fields(self.check)}}
        bad = [name for name, value in numbers.items() if not np.isfinite(value)]
        if bad:  # the solver can iterate without end on NaN (NaN bounds fail the low <= high check above)
            raise ValueError(f"must be finite: {', '.join(bad)}")
        if not (self.m_min >= 0 and self.lam >= 0 and self.P_ref > 0):
            raise ValueError(f"need m_min >= 0 kg, lambda >= 0 and P_ref > 0 W, got m_min {self.m_min}, "
                             f"lambda {self.lam}, P_ref {self.P_ref}")

    @property
    def t_f(self) -> float:
        return self.N * self.dt

    def with_(self, **changes) -> "PlannerSettings":
        return replace(self, **changes)

    def as_json(self) -> dict:
        bucket = self.bucket
        return {
            "N": self.N, "dt": self.dt, "t_f": self.t_f, "m_min": self.m_min, "x0": list(self.x0),
            "x_lower": list(self.x_lower), "x_upper": list(self.x_upper),
            "u_lower": list(self.u_lower), "u_upper": list(self.u_upper),
            "lambda": self.lam, "P_ref": self.P_ref, "Theta": bucket.Theta, "r": bucket.r, "F_B": bucket.F_B,
            "rho0": bucket.rho0, "blade_length": bucket.blade_length, "depth_eps": bucket.depth_eps,
            "solver": self.solver, "max_iter": self.max_iter, "tol": self.tol,
        }


def _pair(section: dict, key: str, path: Path) -> tuple[float, float]:
    value = section.get(key)
    if not (isinstance(value, list) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value)):
        raise config.ConfigError(f"{path}: [bounds] {key} must be a [low, high] pair of numbers")
    return float(value[0]), float(value[1])


def _whole(value, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{key} must be a whole number, got {value!r}")
    return value


def load(path: str | Path | None = None) -> PlannerSettings:
    """Planner settings from a TOML file (default: the packaged ``configs/planner.toml``)."""
    path = Path(path) if path else config.config_dir() / "planner.toml"
    doc = config.load_toml(path)
    try:
        bounds = doc["bounds"]
        xs = [_pair(bounds, k, path) for k in _STATE_KEYS]
        us = [_pair(bounds, k, path) for k in _INPUT_KEYS]
        bucket, smoothing, check, solver = doc["bucket"], doc["smoothing"], doc["check"], doc["solver"]
        return PlannerSettings(
            N=_whole(doc["horizon"]["N"], "[horizon] N"), dt=float(doc["horizon"]["dt_s"]),
            x_lower=tuple(lo for lo, _ in xs), x_upper=tuple(hi for _, hi in xs),
            u_lower=tuple(lo for lo, _ in us), u_upper=tuple(hi for _, hi in us),
            m_min=float(doc["task"]["m_min_kg"]), x0=tuple(float(v) for v in doc["task"]["x0"]),
            lam=float(doc["cost"]["lambda_input_rate"]), P_ref=float(doc["cost"]["P_ref_W"]),
            bucket=BucketModel(Theta=float(bucket["Theta_rad"]), r=float(bucket["r_m"]), F_B=float(bucket["F_B_N"]),
                               rho0=float(bucket["rho0_rad"]), blade_length=float(bucket["blade_length_m"]),
                               depth_eps=float(smoothing["depth_eps_m"])),
            solver=str(solver["name"]), max_iter=_whole(solver["max_iter"], "[solver] max_iter"), tol=float(solver["tol"]),
            check=CheckTolerances(bound=float(check["bound_tol"]), dynamics=float(check["dynamics_tol"]),
                                  exit=float(check["exit_tol_m"]), payload=float(check["payload_tol_kg"])),
        )
    except KeyError as exc:
        raise config.ConfigError(f"{path}: missing key {exc}") from None
    except (TypeError, ValueError) as exc:
        if isinstance(exc, config.ConfigError):
            raise
        raise config.ConfigError(f"{path}: {exc}") from None
