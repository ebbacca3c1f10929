"""The planning job as a pure function: a dig's record and the prior soil in, the identified soil and the next plan out.

:func:`run` (the worker's default job, :data:`~wlctl.control.worker.config.DEFAULT_JOB`) takes the
worker process's :class:`JobContext` (built once per process) and a ``job`` message's fields
(:mod:`.protocol`) and returns the ``result`` message's fields but ``type`` and ``job_id``.  It needs no
process: a test can call it with a context of its own.

Per job it runs :func:`~wlctl.soil.identify.identify` on the record from the prior, plans the next dig
for the identified soil (:meth:`~wlctl.planning.planner.Planner.plan`, warm-started), and for a
comparison ``path`` turns the optimal plan into that path (same start, exit and enclosed area,
:func:`~wlctl.planning.comparison.comparison_paths`) and its states
(:func:`~wlctl.planning.comparison.path_states`, 501 samples over the plan's horizon), returned as
the plan's t, x (u = None): a baseline for the controller to dig instead.  If the planner found no
optimal plan, its fallback is returned unconverted (``success`` False); if the conversion fails, the
result has ``error`` ("baseline NAME: …") and no plan, θ is kept.  A job without a record is a re-plan inside the
dig (:func:`_replan`): PLAN only, from the dig's state over the time left.

This module imports numpy at the top: the worker process imports it after its set-up (:mod:`.child`).
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...planning.comparison import comparison_paths, path_states
from ...soil.identify import IdentifyOptions, Prior, identify
from ...soil.params import SoilParams
from ...soil.record import DigRecord


@dataclass(frozen=True)
class JobContext:
    """What every job of one worker process runs with: the planner (built once, ~0.5 s), the identification
    options, and the machine's blade width ``w`` and edge thickness ``b`` (m)."""

    planner: Any  # wlctl.planning.planner.Planner, or anything with its plan() and returning its Plan
    options: IdentifyOptions
    w: float
    b: float


def baseline_states(plan, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(t s [K], states [K, 6]) of the comparison path ``name`` matched to ``plan`` (same start, exit and area)."""
    skipped: list = []
    paths = comparison_paths(plan.t, plan.x, plan.scenario, plan.settings, skipped=skipped)
    match = next((c for c in paths if c["name"] == name), None)
    if match is None:
        raise ValueError(next((s["reason"] for s in skipped if s["name"] == name), f"no comparison path {name!r}"))
    return match["t"], path_states(match["t"], match["x_b"], match["z_b"], plan.scenario, plan.settings)


def _timed(out: dict, key: str, call: Callable, *args, **kwargs):
    """``call(*args, **kwargs)``, its wall time (s) put in ``out[key]`` whether or not it raises."""
    t0 = time.perf_counter()
    try:
        return call(*args, **kwargs)
    finally:
        out[key] = time.perf_counter() - t0


def run(context: JobContext, request: Mapping[str, Any], *,
        to_baseline: Callable[[Any, str], tuple[np.ndarray, np.ndarray]] = baseline_states) -> dict:
    """Identify, plan and convert one job (module docstring); never raises.

    ``request``: the ``job`` message (record, prior, information, alpha, x0, m_min, path; a re-plan inside the dig
    when record is None: :func:`_replan`); with the prior's information and the options' ``memory`` > 0 the
    identification is the MAP fit (stage 5).  Returns theta, identification, plan, identify_s, plan_s (s), error and
    traceback: a failure is ``error`` "identify: …", "plan: …" or
    "baseline NAME: …" with its traceback, and what the stages before it found is kept.  ``to_baseline``
    turns a successful plan into the comparison path of that name (t, x).
    """
    out = {"theta": None, "identification": None, "plan": None, "identify_s": None, "plan_s": None, "error": None,
           "traceback": None}
    if request.get("record") is None:
        return _replan(context, request, out)
    stage = "identify"
    try:
        record, prior = DigRecord(**request["record"]), SoilParams.from_dict(request["prior"])
        information = request.get("information")
        gaussian = (Prior(prior, np.array(information, dtype=float))
                    if information is not None and context.options.memory > 0 else None)
        ident = _timed(out, "identify_s", identify, record, context.w, context.b, prior, context.options, gaussian)
        out["theta"], out["identification"] = ident.theta.as_dict(), ident.as_json()
        stage = "plan"
        plan = _timed(out, "plan_s", context.planner.plan, ident.theta, request["alpha"],
                      x0=request.get("x0"), m_min=request.get("m_min"))
        path = request.get("path", "optimal")
        t, x, u = plan.t, plan.x, plan.u
        if path != "optimal" and plan.success:  # a fallback stays as it is: not ok, the loop keeps its plan
            stage = f"baseline {path}"
            (t, x), u = to_baseline(plan, path), None
        else:
            path = "optimal"
        out["plan"] = _plan_message(plan, t, x, u, path)
    except Exception as exc:  # noqa: BLE001 - every failure of a job goes back as its error
        out["error"] = f"{stage}: {type(exc).__name__}: {exc}"
        out["traceback"] = traceback.format_exc()
    return out


def _replan(context: JobContext, request: Mapping[str, Any], out: dict) -> dict:
    """A re-plan inside the dig (``record`` None): the optimal plan for the soil ``prior`` from ``x0`` (clipped into
    the planner's state bounds: an estimate a little outside them would make the NLP infeasible) over ``horizon_s``,
    to the payload ``m_min``, warm-started from the worker's last re-plan or, with ``warm_from`` "dig", from its last
    dig plan (:meth:`~wlctl.planning.planner.Planner.plan`); no identification, θ None."""
    try:
        settings = context.planner.settings
        x0 = np.clip(np.asarray(request["x0"], dtype=float), settings.x_lower, settings.x_upper)
        plan = _timed(out, "plan_s", context.planner.plan, SoilParams.from_dict(request["prior"]), request["alpha"],
                      x0=x0, m_min=request.get("m_min"), horizon_s=request.get("horizon_s"), warm_slot="replan",
                      start_slot=request.get("warm_from"))
        out["plan"] = _plan_message(plan, plan.t, plan.x, plan.u, "optimal")
    except Exception as exc:  # noqa: BLE001 - every failure of a job goes back as its error
        out["error"] = f"replan: {type(exc).__name__}: {exc}"
        out["traceback"] = traceback.format_exc()
    return out


def _plan_message(plan, t, x, u, path: str) -> dict:
    """The ``plan`` field of the result message (:mod:`.protocol`): the path's t, x (u None for a comparison path)
    as float arrays, and the optimal plan's JSON, status and success."""
    return {"t": np.array(t, dtype=float), "x": np.array(x, dtype=float),
            "u": None if u is None else np.array(u, dtype=float), "json": plan.as_json(),
            "status": str(plan.status), "success": bool(plan.success), "path": path}
