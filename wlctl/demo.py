"""Closed-loop demo: the simulated loader and the control loop on one in-process virtual bus, in virtual time.

    wlctl demo [--digs N] [--soil gravel|sand|dirt|TRUTH.toml] [--path optimal|bezier|linear|stepwise] [--seed S]
               [--cost power2|energy] [--json OUT.json] [--run-dir DIR]

``--soil`` (:func:`wlctl.rig.soil_setup`): a name sets the simulator's truth soil
``configs/soils/truth/NAME.toml`` and the controller's first estimate ``configs/soils/NAME.toml``; a file is a
truth soil file (the keys of ``configs/soils/truth/*.toml``), the controller starting from the shipped soil of
the file's ``name``, else the paper's, on the file's pile (its ``[environment]``).

The rig (:class:`wlctl.rig.VirtualRig`) runs ``node.tick()`` then ``loop.cycle()`` on one
:class:`~wlctl.timing.VirtualClock`; the planning worker runs in its own process in wall time, so after each
dig, back in IDLE, the demo waits (``PlanningWorker.settle``, at most ``wait_s``) for the worker's result without stepping, then
steps once to hand it over, whether the worker was still busy or not: the run is the same however long the
worker takes (tests/test_demo.py runs it on a quiet and on a loaded machine).
Per dig: the soil the worker identified from it (with ``stderr``, ``flags`` and the prior's weight ``memory`` it used;
``identify_success`` False and ``identify_unconverged`` saying why when a stage stopped short or the fit means
nothing: :func:`wlctl.soil.identify.unconverged`), the force nRMSE the loop's soil estimate predicted
before the dig against what it measured, and the payload (kg), excavation energy (J), J/kg and spill
(``spilled_kg``, over the bucket's lip while in the pile) the simulator metered for the bucket's fill (the plant
digs that started between APPROACH and CARRY), the payload the controller weighed at the end of CARRY (``payload_weighed_kg``,
:mod:`wlctl.control.weighing`), the payload feedback's figures (:mod:`wlctl.control.filling`: the target
``payload_target_kg``, the plan's model payload ``plan_payload_kg``, the payload it swept on the map where it was
placed ``placed_payload_kg``, their fill factor ``fill_factor``, the area the machine's estimated tip swept below the
map ``swept_area_m2``), beside them the simulator's truth for the same fill (``removed_area_m2``, the area cut from its
pile, and ``density_kg_per_m3``, the bulk density it drew for the dig; None on the DEM plant: tools/fill_budget.py
splits the payload's error into these parts), the worker's identify and plan times (s, wall) and the cost its plan was made with
(``plan_cost``: ``cost``, configs/planner.toml ``[cost] kind`` unless given, docs/planner.md "The two costs").
With ``run_dir`` a :class:`~wlctl.control.recorder.Recorder` records the run (CAN frames, dig CSVs,
digs.jsonl) and the last soil estimate found there is the starting estimate.

The machine and the controller authenticate their frames (:mod:`wlctl.canbus.secoc`, drivers/README.md) with a
key drawn for the run (``os.urandom``, never stored): a run directory's CAN log holds the authenticators as a
keyed machine's would, and the loop does every cycle's verification.

``path`` other than ``optimal`` adds a *baseline* run: the same digs again with the same seed, truth
soil and starting estimate (a fresh simulator, loop and worker), but the worker returns, instead of
each optimal plan, the comparison path :data:`BASELINES` made from it by
:mod:`wlctl.planning.comparison` (same start, exit and enclosed area; ``WorkerConfig.path``), and the
controller digs that.  Dig 1 of both runs is the loop's start template, so its ratio is 1.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable
from typing import TextIO

import numpy as np

from .canbus.secoc import KEY_BYTES
from .control.recorder import Recorder
from .control.rundir import last_soil_estimate
from .control.states import State, load_loop_settings
from .planning import settings as planner_settings
from .rig import SoilSetup, VirtualRig, soil_setup
from .soil.identify import unconverged
from .soil.params import BOUNDS, UNITS

log = logging.getLogger(__name__)


#: s of wall time the demo waits for a worker result between digs: far beyond the worker's own limits (start-up
#: 60 s, a hung job killed after 60 s), which end a stuck job first, so the wait never decides the run.
WAIT_S = 600.0
PATHS = ("optimal", "bezier", "linear", "stepwise")
#: The comparison path each baseline ``path`` digs.  bezier: ``bezier_drive_curl``, which enters horizontally
#: like the optimal plans (tilt 0, moving along x) and curls out; ``bezier_dive`` dives below the start at once.
BASELINES = {"bezier": "bezier_drive_curl", "linear": "linear", "stepwise": "stepwise"}
#: Per-dig keys of ``wlctl demo --json`` (units: module docstring; ``path``: the path the dig was dug on).
JSON_DIG_KEYS = ("index", "theta", "stderr", "flags", "memory", "identify_success", "identify_unconverged",
                 "nrmse_F_T", "nrmse_F_N", "payload_target_kg", "payload_kg", "payload_weighed_kg",
                 "plan_payload_kg", "placed_payload_kg", "fill_factor", "swept_area_m2", "removed_area_m2",
                 "density_kg_per_m3", "replans", "spilled_kg", "energy_J",
                 "energy_per_kg", "contact_spikes", "world_contact_s", "identify_s", "plan_s", "path", "plan",
                 "plan_status", "plan_cost", "error")
#: Loop counters in the "loop" section (plans_kept: digs that kept the previous plan, the worker's result not ok).
LOOP_COUNTERS = ("faults", "plans_used", "plans_kept", "replans_asked", "replans_used", "replans_failed",
                 "replans_late", "replans_refused")
#: period in s (virtual time: exactly the period); cycle_compute_p99_s the wall time of loop.cycle(), s
JSON_LOOP_KEYS = ("period_p99_s", "overruns", "cycle_compute_p99_s", *LOOP_COUNTERS)
#: The identified parameters the table shows: name → (column width, number format).
KEY_PARAMS = {"k_phi": (10, ".4g"), "n": (6, ".3f"), "delta": (6, ".3f"), "C": (8, ".1f")}


def metered(rig: VirtualRig, index: int) -> dict:
    """The simulator's metering of controller dig ``index`` (1-based), over the plant digs that started between the
    dig's APPROACH and CARRY (the approach may scrape the floor a previous dig left, which the plant meters as a
    dig of its own): the payload in the bucket at the last one's end (kg; on the DEM plant: in the bucket now), their
    excavation energy summed (J), the soil they spilled over the bucket's lip while in the pile (kg), and on the DEM
    plant the engine steps whose contact force passed its cap and the time the bucket touched the static world
    (docs/dem.md; 0 on the analytic truth); on the analytic truth also the area they cut from the plant's pile (m²,
    summed) and the bulk density the plant drew for the last one (kg/m³; both None on the DEM plant)."""
    log = rig.loop.dig.state_log
    approaches = [i for i, (_, s) in enumerate(log) if s == State.APPROACH]
    if len(approaches) < index:
        return {}
    i0 = approaches[index - 1]
    t0 = log[i0][0]
    t1 = next((t for t, s in log[i0:] if s == State.CARRY), math.inf)
    digs = [d for d in rig.plant.digs if t0 <= d.t_start < t1]
    if not digs:
        return {"payload_kg": 0.0, "energy_J": 0.0, "energy_per_kg": None, "spilled_kg": 0.0, "contact_spikes": 0,
                "world_contact_s": 0.0, "removed_area_m2": 0.0, "density_kg_per_m3": None}
    payload = float(digs[-1].payload_kg)
    energy = float(sum(d.excavation_energy_J for d in digs))
    density = digs[-1].soil.get("gamma")  # the analytic truth's draw for the dig; the DEM plant's grains have none
    return {"payload_kg": payload, "energy_J": energy, "energy_per_kg": energy / payload if payload > 0 else None,
            "spilled_kg": float(sum(d.spilled_kg for d in digs)),
            "contact_spikes": int(sum(d.contact_spikes for d in digs)),
            "world_contact_s": float(sum(d.world_contact_s for d in digs)),
            "removed_area_m2": float(sum(d.removed_area_m2 for d in digs)) if density is not None else None,
            "density_kg_per_m3": float(density) if density is not None else None}


class _MeteredRecorder(Recorder):
    """The loop's recorder, each dig's result completed with the simulator's metering (of ``rig``) before it goes to
    disk."""

    rig: VirtualRig | None = None

    def submit_dig(self, index, record, result) -> None:
        super().submit_dig(index, record, {**result, **metered(self.rig, index)})


class Progress:
    """Dig progress on ``stream`` (None: quiet): on a TTY one bar redrawn in place, else one line per finished dig."""

    WIDTH = 20

    def __init__(self, stream: TextIO | None, total: int):
        self.stream, self.total, self.done = stream, total, 0
        self.tty = stream is not None and stream.isatty()

    def _bar(self, text: str) -> None:
        filled = self.WIDTH * self.done // max(self.total, 1)
        end = "\n" if self.done >= self.total else ""
        print(f"\r[{'#' * filled}{'.' * (self.WIDTH - filled)}] {self.done}/{self.total} {text}\x1b[K", end=end,
              file=self.stream, flush=True)

    def begin(self, text: str) -> None:
        """A dig starts (shown on a TTY only)."""
        if self.tty:
            self._bar(text)

    def finish(self, text: str) -> None:
        """A dig has finished; ``text`` says which and how."""
        self.done += 1
        if self.tty:
            self._bar(text)
        elif self.stream is not None:
            print(text, file=self.stream, flush=True)


def _dug_path(results, source: str | None) -> str | None:
    """The path of the plan ``source`` (the loop's TipPlan.source): "template", or that of worker result ``worker:J``."""
    if source is None or not source.startswith("worker:"):
        return source
    job = source.split(":", 1)[1]
    return next((r.path for r in results if str(r.job_id) == job), None)


def run_once(digs: int, soil: "str | SoilSetup" = "sand", seed: int = 1, *, worker_path: str = "optimal", estimate=None,
             run_dir: str | None = None, wait_s: float = WAIT_S, use_worker: bool = True, progress: Progress | None = None,
             label: str = "", planner=None, memory: float | None = None,
             observe: Callable[[VirtualRig], None] | None = None) -> dict:
    """One closed-loop run of ``digs`` digs in ``soil`` (:func:`wlctl.rig.soil_setup`) from soil ``estimate`` (None: its
    nominal), the worker's jobs returning ``worker_path`` ("optimal" or a comparison path), planned with ``planner``
    (:class:`~wlctl.planning.settings.PlannerSettings`; None: configs/planner.toml), identified with ``memory`` (the
    MAP fit's λ, :mod:`wlctl.soil.identify`; None: configs/controller.toml's).  ``{"digs": [row, ...],
    "loop": {...}}`` (rows: the module docstring and :data:`JSON_DIG_KEYS`); ``label`` prefixes the progress lines;
    ``observe(rig)``, if given, is called after every step of the :class:`~wlctl.rig.VirtualRig` (a tool's look at
    the plant's truth beside the controller, e.g. tools/dem_fee_fit.py)."""
    worker = recorder = None
    try:
        if run_dir:
            recorder = _MeteredRecorder(run_dir)
        if use_worker:
            from .control.worker import PlanningWorker, WorkerConfig

            env = soil_setup(soil).env
            identification = {} if memory is None else {"memory": memory}
            worker = PlanningWorker(WorkerConfig.for_environment(env, path=worker_path, planner=planner,
                                                                 **identification)).start()
            if not worker.wait_ready(60.0):  # the loop runs on (template plan, refusals counted); say why
                log.warning("planning worker not ready after 60 s: %s", worker.last_error)
        rig = VirtualRig(soil, seed, worker=worker, digs=0, estimate=estimate, recorder=recorder, planner_settings=planner,
                         settings=load_loop_settings(), key=os.urandom(KEY_BYTES))
    except BaseException:
        if worker is not None:
            worker.stop()
        if recorder is not None:
            recorder.close()
        raise
    if recorder is not None:
        recorder.rig = rig
    out = {"digs": [], "loop": {}}

    def step() -> None:
        rig.step()
        if observe is not None:
            observe(rig)

    try:
        for k in range(1, digs + 1):
            t_dig = time.monotonic()
            if progress is not None:
                progress.begin(f"{label}dig {k}/{digs} ...")
            rig.loop.digs_wanted = k
            period = rig.loop.settings.period
            for _ in range(4000):  # 40 s virtual per dig at most
                due = rig.loop.replanner.due
                if worker is not None and due is not None and rig.clock.now() + period >= due:
                    worker.settle(wait_s)  # a re-plan inside the dig is joined at its due time: be sure it is back
                step()
                if rig.loop.dig_count >= k and rig.loop.state == State.IDLE:
                    break
            # The machine waits in IDLE, not stepped, until the worker's result is in, then exactly one step hands
            # it over, whether or not the worker was still busy: the run is the same however long it takes.
            if worker is not None:
                worker.settle(wait_s)
            step()
            res = next((r for r in rig.loop.results if r.job_id == k), None)
            entry = next((e for e in rig.loop.dig.dig_log if e["index"] == k), {})
            theta = res.theta if res is not None else None
            ident = (res.identification if res is not None else None) or {}
            row = {"index": k, "theta": theta.as_dict() if theta is not None else None,
                   "stderr": ident.get("stderr"), "flags": ident.get("flags"), "memory": ident.get("memory"),
                   "identify_success": ident.get("success"), "identify_unconverged": unconverged(ident) if ident else None,
                   "nrmse_F_T": entry.get("nrmse_F_T"), "nrmse_F_N": entry.get("nrmse_F_N"),
                   **{"payload_kg": None, "energy_J": None, "energy_per_kg": None, "spilled_kg": None,
                      "contact_spikes": None, "world_contact_s": None, "removed_area_m2": None,
                      "density_kg_per_m3": None, **metered(rig, k)},
                   **{key: entry.get(key) for key in ("payload_target_kg", "payload_weighed_kg", "plan_payload_kg",
                                                      "placed_payload_kg", "fill_factor", "swept_area_m2",
                                                      "replans")},
                   "identify_s": res.identify_s if res is not None else None,
                   "plan_s": res.plan_s if res is not None else None,
                   "path": _dug_path(rig.loop.results, entry.get("plan")),
                   "plan": entry.get("plan"), "plan_status": res.plan_status if res is not None else None,
                   "plan_cost": res.plan["settings"]["cost"] if res is not None and res.plan else None,
                   "error": res.error if res is not None else ("no dig" if not entry else None)}
            out["digs"].append(row)
            if progress is not None:
                state = "done" if res is not None and res.error is None else f"done ({row['error'] or 'no worker result'})"
                progress.finish(f"{label}dig {k}/{digs} ... {state} ({time.monotonic() - t_dig:.1f} s)")
        st = rig.loop.status()
        out["loop"] = {"period_p99_s": st["loop"]["period_p99_s"], "overruns": st["loop"]["overruns"],
                       "cycle_compute_p99_s": float(np.percentile(rig.cycle_s, 99)) if rig.cycle_s else None,
                       **{k: st["counters"][k] for k in LOOP_COUNTERS}, "counters": st["counters"]}
    finally:
        rig.loop.flush_records()
        if worker is not None:
            worker.stop()
        if recorder is not None:
            out["recorder"] = recorder.stats
            recorder.close()
        rig.close()
    return out


def run(digs: int = 5, soil: "str | SoilSetup" = "sand", seed: int = 1, wait_s: float = WAIT_S, use_worker: bool = True,
        run_dir: str | None = None, path: str = "optimal", progress: TextIO | None = None, cost: str | None = None,
        plant: str = "analytic") -> dict:
    """Run ``digs`` digs (and, for a baseline ``path``, the baseline run: module docstring), the worker planning with
    ``cost`` (one of :data:`~wlctl.planning.settings.COSTS`; None: configs/planner.toml's), on ``plant`` (``analytic``:
    the truth soil; ``dem``: the granular pile of the material ``soil``, docs/dem.md).

    Returns :func:`run_once`'s ``{"digs", "loop"}`` of the optimal run with ``soil`` (as given: a name or a truth
    soil file, :func:`wlctl.rig.soil_setup`), ``nominal`` (the controller soil the first estimate came from), ``seed``, ``path``,
    ``cost``, ``start_estimate``, ``wall_s`` (s) and, for a baseline, ``"baseline": {"path": comparison path name, "digs",
    "loop"}``.  ``progress``: a stream for the progress bar (None: quiet).
    """
    if path not in PATHS:
        raise ValueError(f"path {path!r}: choose from {', '.join(PATHS)}")
    if path != "optimal" and not use_worker:
        raise ValueError(f"path {path!r}: a baseline is made by the worker")
    setup = soil_setup(soil, plant)  # a bad soil or cost fails here, before anything starts
    planner = planner_settings.load(cost=cost)
    t_wall = time.monotonic()
    estimate = last_soil_estimate(run_dir) if run_dir else None  # before the run records its own digs
    bar = Progress(progress, digs * (1 if path == "optimal" else 2))
    common = {"soil": setup, "seed": seed, "estimate": estimate, "wait_s": wait_s, "use_worker": use_worker,
              "progress": bar, "planner": planner}
    out = {"soil": setup.label, "plant": setup.plant, "nominal": setup.nominal_from, "seed": seed, "path": path,
           "cost": planner.cost,
           "start_estimate": "run-dir" if estimate is not None else "nominal", **run_once(digs, run_dir=run_dir, **common)}
    if path != "optimal":
        name = BASELINES[path]
        out["baseline"] = {"path": name, **run_once(digs, worker_path=name, label=f"baseline {name}: ", **common)}
    out["wall_s"] = time.monotonic() - t_wall
    return out


def json_doc(out: dict) -> dict:
    """The ``wlctl demo --json`` document of :func:`run`'s result: ``{"digs": [{JSON_DIG_KEYS}], "loop":
    {JSON_LOOP_KEYS}, "soil", "plant", "nominal", "seed", "path", "cost", "start_estimate", "wall_s"}`` and, for a
    baseline path,
    ``"baseline": {"path", "digs", "loop"}`` with the same keys."""

    def section(part: dict) -> dict:
        return {"digs": [{k: row.get(k) for k in JSON_DIG_KEYS} for row in part["digs"]],
                "loop": {k: part["loop"].get(k) for k in JSON_LOOP_KEYS}}

    doc = {**section(out), **{k: out[k] for k in ("soil", "plant", "nominal", "seed", "path", "cost", "start_estimate",
                                                  "wall_s")}}
    if "baseline" in out:
        doc["baseline"] = {"path": out["baseline"]["path"], **section(out["baseline"])}
    return doc


def _num(value, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def _ratio(baseline, optimal):
    return baseline / optimal if baseline is not None and optimal else None


def _param_cell(name: str, value, flags) -> str:
    """An identified parameter's table cell, marked ``*`` if it sits on its identification bound, else ``?`` if the
    dig could not tell it (not identifiable, or its σ spans its bounds: its identification flags,
    :func:`wlctl.soil.identify.identify`)."""
    width, fmt = KEY_PARAMS[name]
    if value is None:
        return f"{'-':>{width}}"
    mark = "*" if any(f.startswith("at_") for f in flags) else "?" if flags else " "
    return f"{format(value, fmt):>{width - 1}}{mark}"


def format_table(out: dict) -> str:
    """The per-dig table of :func:`run`'s result (soil estimate identified from each dig; with a baseline run its
    plan, J/kg and the ratio baseline/optimal J/kg of the same dig: every worker plan of the baseline run is on
    the baseline path, so a plan from an older job means a kept plan, as in the ``plan`` column)."""
    base = {r["index"]: r for r in out.get("baseline", {}).get("digs", [])}
    extra = f" {'base plan':>9} {'base J/kg':>9} {'ratio':>6}" if "baseline" in out else ""
    params = " ".join(f"{name:>{width}}" for name, (width, _) in KEY_PARAMS.items())
    lines = [f"{'dig':>3} {'plan':>9} {params} {'nRMSE F_T':>9} {'F_N':>6} "
             f"{'payload kg':>10} {'J/kg':>7}{extra} {'ident s':>7} {'plan s':>6}"]
    for r in out["digs"]:
        th = r["theta"] or {}
        if "baseline" in out:
            b = base.get(r["index"], {})
            extra = (f" {str(b.get('plan') or '-'):>9} {_num(b.get('energy_per_kg'), '9.2f')} "
                     f"{_num(_ratio(b.get('energy_per_kg'), r['energy_per_kg']), '6.3f')}")
        flags = r.get("flags") or {}
        params = " ".join(_param_cell(name, th.get(name), flags.get(name, ())) for name in KEY_PARAMS)
        lines.append(f"{r['index']:>3} {str(r.get('plan') or '-'):>9} {params} "
                     f"{_num(r['nrmse_F_T'], '9.3f')} {_num(r['nrmse_F_N'], '6.3f')} {_num(r['payload_kg'], '10.1f')} "
                     f"{_num(r['energy_per_kg'], '7.2f')}{'#' if r.get('contact_spikes') else ' '}{extra} "
                     f"{_num(r['identify_s'], '7.3f')}"
                     f"{'!' if r.get('identify_success') is False else ' '}{_num(r['plan_s'], '6.3f')}")
    loop = out["loop"]
    compute = loop.get("cycle_compute_p99_s")
    bounds = ", ".join(f"{name} [{BOUNDS[name][0]:g}, {BOUNDS[name][1]:g}]" for name in KEY_PARAMS)
    units = ", ".join(f"{name} [{UNITS[name]}]" for name in KEY_PARAMS)
    lines.append(f"{units}: the soil the worker identified from the dig; * = on its "
                 f"identification bound ({bounds}); ? = not identifiable from the dig, or its standard error spans its "
                 f"bounds (k_phi: only k_eq = k_c/b + k_phi is identifiable). plan: the plan the dig was dug on (template: the start template; "
                 f"worker:J: the plan made after dig J). nRMSE: the forces the estimate before the dig predicted vs "
                 f"measured. payload, J/kg: the simulator's metering. ident s, plan s: the worker's times (wall); ! = the "
                 f"identification did not converge (a stage stopped at its evaluation limit, or the fit explains "
                 f"almost nothing: identify_unconverged in --json says which).")
    first = ("the run directory's last estimate" if out.get("start_estimate") == "run-dir"
             else f"configs/soils/{out.get('nominal')}.toml")
    if out.get("plant") == "dem":
        lines.append("DEM plant (docs/dem.md): # = contact spikes in the dig (forces beyond the physical cap, clipped: "
                     "contact_spikes and world_contact_s in --json).")
    truth = "DEM material" if out.get("plant") == "dem" else "truth soil"
    lines.append(f"{truth} {out.get('soil')}, first estimate {first}; the worker plans with the {out.get('cost')} cost; loop: period p99 {_num(loop.get('period_p99_s'), '.4f')} s, overruns {loop.get('overruns')} "
                 f"(virtual time), cycle compute p99 {_num(compute and 1e3 * compute, '.2f')} ms (wall); "
                 f"wall {out.get('wall_s', 0.0):.1f} s")
    if "baseline" in out:
        bl = out["baseline"]["loop"]
        lines.append(f"baseline: the {out['baseline']['path']} path made from each optimal plan (same start, exit and "
                     f"area), same seed and truth soil; ratio = base J/kg / J/kg; plans kept {bl.get('plans_kept')}, "
                     f"overruns {bl.get('overruns')}")
    return "\n".join(lines)
