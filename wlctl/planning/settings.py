"""Planner settings from ``configs/planner.toml`` (SI units, named in every key; docs/planner.md)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from .. import config
from ..machine.model import load_loader

STATE_NAMES: tuple[str, ...] = ("m_p", "v_b", "omega_b", "tilt", "x_b", "z_b")
STATE_UNITS: tuple[str, ...] = ("kg", "m/s", "rad/s", "rad", "m", "m")
INPUT_NAMES: tuple[str, ...] = ("u_l", "u_r")
INPUT_UNITS: tuple[str, ...] = ("m/s^2", "rad/s^2")
SOLVERS: tuple[str, ...] = ("fatrop", "ipopt")
#: The NLP's cost kinds (:mod:`wlctl.planning.nlp`): the paper's Σ (P_r/P_ref)², and the excavation energy ∫ P_r dt / E_ref.
COSTS: tuple[str, ...] = ("power2", "energy")

#: Largest horizon and solver iteration count accepted: the NLP's size and a solve's time grow with them (the paper:
#: N = 50, 150 iterations), and past these a plan takes minutes to hours on the ECU.
MAX_N = 1000
MAX_ITER = 10000

_STATE_KEYS = ("payload_kg", "v_b_m_per_s", "omega_b_rad_per_s", "tilt_rad", "x_b_m", "z_b_m")
_INPUT_KEYS = ("u_l_m_per_s2", "u_r_rad_per_s2")


@dataclass(frozen=True)
class BucketModel:
    """Bucket constants of the tip dynamics and power (eqs. 15–18) and of the blade geometry (ρ₀ and the blade
    length: the machine's, :class:`~wlctl.machine.model.LoaderModel`)."""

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
    cost: str  # the NLP's cost, one of COSTS (docs/planner.md, "The two costs")
    lam: float  # weight of the input-rate penalty (both costs)
    P_ref: float  # W, power scale of the "power2" cost
    E_ref: float  # J, energy scale of the "energy" cost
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
        if self.cost not in COSTS:
            raise ValueError(f"unknown cost {self.cost!r}; choose one of {', '.join(COSTS)}")
        numbers = {"dt": self.dt, "m_min": self.m_min, "lambda": self.lam, "P_ref": self.P_ref, "E_ref": self.E_ref,
                   "tol": self.tol,
                   **{f"bucket.{f.name}": getattr(self.bucket, f.name) for f in fields(self.bucket)},
                   **{f"check.{f.name}": getattr(self.check, f.name) for f in fields(self.check)}}
        bad = [name for name, value in numbers.items() if not np.isfinite(value)]
        if bad:  # the solver can iterate without end on NaN (NaN bounds fail the low <= high check above)
            raise ValueError(f"must be finite: {', '.join(bad)}")
        if not (self.m_min >= 0 and self.lam >= 0 and self.P_ref > 0 and self.E_ref > 0):
            raise ValueError(f"need m_min >= 0 kg, lambda >= 0, P_ref > 0 W and E_ref > 0 J, got m_min {self.m_min}, "
                             f"lambda {self.lam}, P_ref {self.P_ref}, E_ref {self.E_ref}")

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
            "cost": self.cost, "lambda": self.lam, "P_ref": self.P_ref, "E_ref": self.E_ref, "Theta": bucket.Theta, "r": bucket.r, "F_B": bucket.F_B,
            "rho0": bucket.rho0, "blade_length": bucket.blade_length, "depth_eps": bucket.depth_eps,
            "solver": self.solver, "max_iter": self.max_iter, "tol": self.tol,
        }


#: The tables of planner.toml (but ``[bounds]``, a [low, high] pair per state and input) and how each key is read.
_TABLES: dict[str, dict[str, config.Key]] = {
    "horizon": {"N": config.WHOLE, "dt_s": config.NUMBER},
    "task": {"m_min_kg": config.NUMBER, "x0": config.numbers(6, f"[{', '.join(STATE_NAMES)}]")},
    "cost": {"kind": config.TEXT, "lambda_input_rate": config.NUMBER, "P_ref_W": config.NUMBER, "E_ref_J": config.NUMBER},
    "bucket": {"Theta_rad": config.NUMBER, "r_m": config.NUMBER, "F_B_N": config.NUMBER},
    "smoothing": {"depth_eps_m": config.NUMBER},
    "solver": {"name": config.TEXT, "max_iter": config.WHOLE, "tol": config.NUMBER},
    "check": {"bound_tol": config.NUMBER, "dynamics_tol": config.NUMBER, "exit_tol_m": config.NUMBER,
              "payload_tol_kg": config.NUMBER},
}


def load(path: str | Path | None = None, cost: str | None = None) -> PlannerSettings:
    """Planner settings from a TOML file (default: the packaged ``configs/planner.toml``), with the NLP's ``cost``
    (one of COSTS) instead of the file's ``[cost] kind`` if given; the bucket's effective-blade chord (ρ₀, blade
    length) is the machine's, ``configs/loader.toml`` ``[bucket]``."""
    path = Path(path) if path else config.config_dir() / "planner.toml"
    machine = load_loader()
    doc = config.load_toml(path)
    t = {table: config.read_table(doc, path, table, keys) for table, keys in _TABLES.items()}
    bounds = config.read_table(doc, path, "bounds", dict.fromkeys((*_STATE_KEYS, *_INPUT_KEYS),
                                                                  config.numbers(2, "[low, high]")))
    xs, us = [bounds[k] for k in _STATE_KEYS], [bounds[k] for k in _INPUT_KEYS]
    bucket, solver, check = t["bucket"], t["solver"], t["check"]
    with config.checked(path):
        settings = PlannerSettings(
            N=t["horizon"]["N"], dt=t["horizon"]["dt_s"],
            x_lower=tuple(lo for lo, _ in xs), x_upper=tuple(hi for _, hi in xs),
            u_lower=tuple(lo for lo, _ in us), u_upper=tuple(hi for _, hi in us),
            m_min=t["task"]["m_min_kg"], x0=t["task"]["x0"],
            cost=t["cost"]["kind"], lam=t["cost"]["lambda_input_rate"], P_ref=t["cost"]["P_ref_W"],
            E_ref=t["cost"]["E_ref_J"],
            bucket=BucketModel(Theta=bucket["Theta_rad"], r=bucket["r_m"], F_B=bucket["F_B_N"], rho0=machine.rho0,
                               blade_length=machine.blade_length, depth_eps=t["smoothing"]["depth_eps_m"]),
            solver=solver["name"], max_iter=solver["max_iter"], tol=solver["tol"],
            check=CheckTolerances(bound=check["bound_tol"], dynamics=check["dynamics_tol"], exit=check["exit_tol_m"],
                                  payload=check["payload_tol_kg"]),
        )
    return settings if cost is None else settings.with_(cost=cost)
