"""Planning-worker job functions that misbehave on purpose, for the worker's fault tests.

A worker made with ``WorkerConfig(..., job=MISBEHAVING)`` imports this module in its spawned process: pytest puts
``tests/`` on ``sys.path`` (rootdir-relative import of the test modules) and ``spawn`` hands the parent's
``sys.path`` to the child.  Each job does what its ``submit(..., options=...)`` say, then (if it is still running)
the real job, :func:`wlctl.control.worker.job.run`; without options it is the real job:

==================================  =========================================================================
options                             the job
==================================  =========================================================================
``{"sleep_s": S}``                  sleeps S seconds before identifying (a slow, late or hung job)
``{"exit_code": C}``                ``os._exit(C)`` before identifying (a crash)
``{"raise_in": "plan"}``            raises RuntimeError in the plan stage, after identification
``{"raise_in": "baseline"}``        raises RuntimeError in the conversion to a comparison path, after planning
==================================  =========================================================================
"""

import dataclasses
import os
import time

from wlctl.control.worker import job

MISBEHAVING = f"{__name__}:misbehaving"


class _RaisingPlanner:
    def plan(self, *args, **kwargs):
        raise RuntimeError("injected failure in plan (test job)")


def _raise_in_baseline(plan, name):
    raise RuntimeError("injected failure in the baseline conversion (test job)")


def misbehaving(context: job.JobContext, request: dict) -> dict:
    """The job of the module docstring's table, as ``request["options"]`` say."""
    options = request.get("options") or {}
    if "sleep_s" in options:
        time.sleep(options["sleep_s"])
    if "exit_code" in options:
        os._exit(options["exit_code"])
    raise_in = options.get("raise_in")
    if raise_in == "plan":
        return job.run(dataclasses.replace(context, planner=_RaisingPlanner()), request)
    if raise_in == "baseline":
        return job.run(context, request, to_baseline=_raise_in_baseline)
    if raise_in is not None:
        raise ValueError(f"unknown raise_in {raise_in!r}")
    return job.run(context, request)
