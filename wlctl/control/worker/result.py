"""What a planning job hands back: a :class:`Result`, made from the worker's ``result`` message or for a lost job."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # runtime imports are local: the spawned worker must set its thread limits before numpy loads
    import numpy as np

    from ...soil.params import SoilParams


@dataclass(frozen=True, eq=False)
class Result:
    """One job's outcome, handed back whole.  ``ok`` = no error and an optimal plan."""

    job_id: int | str
    theta: "SoilParams | None"  # identified soil (None if identification failed)
    identification: dict | None  # IdentificationResult.as_json()
    t: "np.ndarray | None"  # plan time, s [N+1]
    x: "np.ndarray | None"  # plan states [N+1, 6]
    u: "np.ndarray | None"  # plan inputs [N, 2]
    plan: dict | None  # Plan.as_json()
    plan_status: str | None
    plan_success: bool
    identify_s: float | None  # worker wall time of identify
    plan_s: float | None  # worker wall time of Planner.plan
    total_s: float  # submit → handed back by poll (parent clock)
    late: bool  # came back after timeout_s
    error: str | None
    traceback: str | None = None
    path: str | None = None  # the path t, x follow: "optimal" or a comparison path name (None: no plan)

    @property
    def ok(self) -> bool:
        return self.error is None and self.plan_success


def from_message(job_id: int | str, message: dict, total_s: float, late: bool) -> Result:
    """The :class:`Result` of a ``result`` message (:mod:`.protocol`): θ as SoilParams (an invalid θ is an error
    "identify: invalid soil estimate: …" unless the job already had one)."""
    error = message.get("error")
    theta = None
    if message.get("theta") is not None:
        from ...soil.params import SoilParams

        try:
            theta = SoilParams.from_dict(message["theta"])
        except (TypeError, ValueError) as exc:
            error = error or f"identify: invalid soil estimate: {exc}"
    plan = message.get("plan")
    return Result(
        job_id=job_id, theta=theta, identification=message.get("identification"),
        t=plan["t"] if plan else None, x=plan["x"] if plan else None, u=plan["u"] if plan else None,
        plan=plan["json"] if plan else None, plan_status=plan["status"] if plan else None,
        plan_success=bool(plan["success"]) if plan else False,
        identify_s=message.get("identify_s"), plan_s=message.get("plan_s"), total_s=total_s, late=late,
        error=error, traceback=message.get("traceback"), path=plan["path"] if plan else None,
    )


def lost(job_id: int | str, total_s: float, late: bool, why: str) -> Result:
    """The :class:`Result` of a job that came back without a result (its worker died, hung or was stopped)."""
    return Result(job_id=job_id, theta=None, identification=None, t=None, x=None, u=None, plan=None, plan_status=None,
                  plan_success=False, identify_s=None, plan_s=None, total_s=total_s, late=late, error=why)
