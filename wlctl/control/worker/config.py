"""What a planning worker is told: :class:`WorkerConfig`, and the paths a job's plan can be turned into.

A job's ``path`` (``WorkerConfig.path``, or per job in ``submit``) is ``"optimal"`` (the planner's
plan, the default) or a comparison path of :mod:`wlctl.planning.comparison` (:func:`baseline_paths`:
``bezier_drive_curl``, ``bezier_dive``, ``linear``, ``stepwise``); :mod:`.job` says how a plan is
turned into one.

``WorkerConfig.job`` names the job function the worker process runs, as ``"module:function"``
(imported by the worker process after its set-up; default :data:`DEFAULT_JOB`, the real job).  A
job function takes ``(context, request)``: the process's :class:`~wlctl.control.worker.job.JobContext`
and the ``job`` message (:mod:`.protocol`; its ``options`` are the caller's, passed through as
they are), and returns the ``result`` message's fields (:func:`wlctl.control.worker.job.run`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # runtime imports are local: the spawned worker must set its thread limits before numpy loads
    from ...planning.settings import PlannerSettings
    from ...soil.identify import IdentifyOptions

START_METHODS: tuple[str, ...] = ("spawn", "forkserver")
#: The real job: identify + plan + baseline conversion.
DEFAULT_JOB = "wlctl.control.worker.job:run"


@dataclass(frozen=True)
class WorkerConfig:
    """What the worker needs: machine (w, b in m), pile slope alpha (rad), planner settings, identification options,
    fault limits (s), the job function (module docstring)."""

    w: float
    b: float
    alpha: float
    planner: Any = None  # PlannerSettings, or a path to a planner TOML; None = packaged configs/planner.toml
    solver: str | None = None  # None = the settings' solver
    rule: str = "min_n_gamma"
    fixed: tuple[str, ...] = ("gamma",)  # γ stays the prior's: the forces do not tell it (docs/control.md, "Weighing")
    starts: int = 1
    seed: int = 0
    refine: bool = True
    memory: float = 0.0  # λ of the MAP fit with the previous estimate as the prior (wlctl.soil.identify); 0: none
    timeout_s: float = 10.0  # a job still running this long after submit is late
    kill_after_s: float | None = 60.0  # a job still running this long is hung: kill and restart the worker
    start_method: str = "spawn"
    startup_timeout_s: float = 60.0  # process start → ready
    stop_timeout_s: float = 5.0  # stop(): wait this long for a clean exit before terminate/kill
    backoff_s: float = 0.5  # restart delay after the first failure, doubled per further failure
    backoff_max_s: float = 30.0
    nice: int = 10  # added to the worker's nice value (lower priority than the loop)
    cpus: tuple[int, ...] | None = None  # pin the worker to these cores
    blas_threads: int | None = 1  # OPENBLAS/OMP/MKL_NUM_THREADS in the worker; None = leave as is
    path: str = "optimal"  # the path jobs return: "optimal" or one of baseline_paths() (module docstring)
    job: str = DEFAULT_JOB  # the job function, "module:function" (module docstring)

    def __post_init__(self) -> None:
        object.__setattr__(self, "fixed", tuple(self.fixed))
        if self.cpus is not None:
            object.__setattr__(self, "cpus", tuple(int(c) for c in self.cpus))
        self.identify_options()  # validates rule, fixed, starts
        from ...soil.params import Environment

        Environment(w=float(self.w), b=float(self.b), alpha=float(self.alpha))  # validates w, b > 0 and alpha
        if self.start_method not in START_METHODS:
            why = " ('fork' is unsafe with CasADi and threads; see wlctl.control.worker.child)" if self.start_method == "fork" else ""
            raise ValueError(f"start_method must be one of {', '.join(START_METHODS)}, got {self.start_method!r}{why}")
        if not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {self.timeout_s}")
        if self.kill_after_s is not None and not self.kill_after_s >= self.timeout_s:
            raise ValueError(f"kill_after_s must be >= timeout_s ({self.timeout_s}), got {self.kill_after_s}")
        for name in ("startup_timeout_s", "stop_timeout_s", "backoff_max_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.backoff_s <= self.backoff_max_s:
            raise ValueError(f"need 0 <= backoff_s <= backoff_max_s, got {self.backoff_s}, {self.backoff_max_s}")
        if self.blas_threads is not None and self.blas_threads < 1:
            raise ValueError(f"blas_threads must be >= 1 or None, got {self.blas_threads}")
        check_path(self.path)
        module, _, function = self.job.partition(":")
        if not module or not function:
            raise ValueError(f"job must be 'module:function', got {self.job!r}")

    @classmethod
    def for_environment(cls, env, **kwargs) -> "WorkerConfig":
        """Config for an :class:`~wlctl.soil.params.Environment` (w, b, alpha), with the identification's settings of
        ``configs/controller.toml`` (:func:`load_identification`) unless ``kwargs`` give them."""
        return cls(w=env.w, b=env.b, alpha=env.alpha, **{**load_identification(), **kwargs})

    def identify_options(self) -> "IdentifyOptions":
        from ...soil.identify import IdentifyOptions

        return IdentifyOptions(rule=self.rule, fixed=tuple(self.fixed), starts=int(self.starts), seed=int(self.seed),
                               refine=bool(self.refine), memory=float(self.memory))

    def planner_settings(self) -> "PlannerSettings":
        from ...planning import settings as planner_settings

        if self.planner is None or isinstance(self.planner, (str, Path)):
            return planner_settings.load(self.planner)
        if isinstance(self.planner, planner_settings.PlannerSettings):
            return self.planner
        raise TypeError(f"planner must be PlannerSettings, a path or None, got {type(self.planner).__name__}")

    def process_config(self, settings: "PlannerSettings") -> dict:
        """What the worker process is started with (plain data: :func:`wlctl.control.worker.child.main`)."""
        return {
            "w": float(self.w), "b": float(self.b), "alpha": float(self.alpha), "solver": self.solver,
            "planner": asdict(settings), "rule": self.rule, "fixed": list(self.fixed),
            "starts": int(self.starts), "seed": int(self.seed), "refine": bool(self.refine), "memory": float(self.memory),
            "nice": int(self.nice), "cpus": list(self.cpus) if self.cpus is not None else None,
            "blas_threads": self.blas_threads, "job": self.job,
        }


def load_identification(path=None) -> dict:
    """``{WorkerConfig field: value}`` from the optional ``[identification]`` table of ``configs/controller.toml``
    (``memory``: λ of the MAP fit, in [0, 1]; its keys are the fields' names); {} without one.
    :class:`~wlctl.config.ConfigError` names the key."""
    from ... import config
    from ...soil import ranges

    path = path or config.config_dir() / "controller.toml"
    memory = ranges.Range(0.0, 1.0, "", "0 forgets every dig (the paper's fit), 1 remembers all (wlctl.soil.identify)")
    schema = {"memory": config.Key("number", memory, required=False)}
    return config.read_table(config.load_toml(path), path, "identification", schema, required=False)


def settings_from_plain(plain: dict) -> "PlannerSettings":
    """The :class:`~wlctl.planning.settings.PlannerSettings` of :meth:`WorkerConfig.process_config`'s ``planner``."""
    from ...planning.settings import BucketModel, CheckTolerances, PlannerSettings

    return PlannerSettings(**{**plain, "bucket": BucketModel(**plain["bucket"]), "check": CheckTolerances(**plain["check"])})


def baseline_paths() -> tuple[str, ...]:
    """Names of the comparison paths (:mod:`wlctl.planning.comparison`) a job's plan can be turned into."""
    from ...planning.comparison import BEZIER_VARIANTS

    return (*BEZIER_VARIANTS, "linear", "stepwise")


def check_path(path: str) -> None:
    """Raise ValueError unless ``path`` is "optimal" or one of :func:`baseline_paths`."""
    if path != "optimal" and path not in baseline_paths():
        raise ValueError(f"path must be 'optimal' or one of {', '.join(baseline_paths())}, got {path!r}")
