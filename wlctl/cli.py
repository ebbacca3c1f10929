"""``wlctl`` command line: identify, predict, sobol, plan, compare, sim, demo, run, replay, study.

Exit status: 0 success; 2 bad input (a file, option, config or value the models reject, or an output that cannot be
written), with a message naming the file, key or option and what is accepted; 3 the identification did not converge
or means nothing, the planner found no optimal plan, or a replay could feed no input frame.

Every output a command writes (``--json``, ``--out``, ``--plot``, ``--commands``, ``--run-dir``, ``study --out``) is
checked before the work starts (:func:`check_output`) and written whole or not at all (:mod:`wlctl.outputs`): on
exit 2 no output file is written; on exit 3 the JSON holds the result and says why.  Numbers given as options must
be finite and in range (:func:`number`); the files' values are checked against :mod:`wlctl.soil.ranges`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from . import config, outputs
from .planning.settings import COSTS
from .sim import PLANTS
from .soil import ranges
from .soil import record as record_io
from .soil.beta import DEFAULT_RULE, RULES
from .soil.identify import IdentifyOptions, Prior, identify, predict
from .soil.params import FIXABLE, PARAM_NAMES, UNITS, Environment, SoilParams

EXIT_INPUT = 2
EXIT_FAILED = 3
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, as a shell reports a tool killed by it


class UsageError(Exception):
    """Bad command-line input: reported on stderr with exit status 2."""


def _json_text(payload: dict) -> str:
    return json.dumps(payload, indent=2, allow_nan=False) + "\n"


def check_output(path: str, option: str, kind: str) -> None:
    """Raise :class:`UsageError` naming ``option`` unless ``path`` can be written, before any work starts.

    ``kind``: "file" (its directory must exist; not a directory itself), "plot" (a file with a suffix matplotlib
    writes), "canlog" (a file with a suffix python-can writes) or "dir" (an existing directory, or one that can be
    created in its nearest existing parent).  The directory that will hold it must take a new file: one is created
    and removed there, as :func:`wlctl.outputs.atomic` will.  An existing device or pipe (``/dev/null``) must be
    writable (it is written in place, never opened here).
    """
    target = Path(path)
    if kind == "dir":
        parent = next(p for p in (target, *target.parents) if p.exists())
        if not parent.is_dir():
            raise UsageError(f"{option} {path}: {parent} is a file, not a directory")
    elif target.exists() and not target.is_file() and not target.is_dir():  # /dev/null, a pipe: written in place
        if not os.access(target, os.W_OK):
            raise UsageError(f"{option} {path}: not writable")
        return
    else:
        parent = target.resolve().parent if target.is_symlink() else target.parent
        if target.is_dir():
            raise UsageError(f"{option} {path}: is a directory; give a file name")
        if not parent.is_dir():
            raise UsageError(f"{option} {path}: no directory {parent}")
        allowed = _plot_suffixes() if kind == "plot" else _canlog_suffixes() if kind == "canlog" else None
        suffix = "".join(target.suffixes[-2:]) if target.suffix == ".gz" else target.suffix
        if allowed is not None and suffix.lower() not in allowed:
            raise UsageError(f"{option} {path}: unknown format {suffix or '(no suffix)'!r}; "
                             f"the suffix picks it: {', '.join(sorted(allowed))}")
    try:
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot write in {parent}: {exc.strerror}") from None


def _plot_suffixes() -> set[str]:
    """The file suffixes matplotlib writes (imported only for a --plot: it loads slowly)."""
    from matplotlib.backend_bases import FigureCanvasBase

    return {f".{s}" for s in FigureCanvasBase.get_supported_filetypes()}


def _canlog_suffixes() -> set[str]:
    """The file suffixes python-can writes logs in (gzip-compressed too, except BLF and SQLite)."""
    from can.io.logger import MESSAGE_WRITERS

    return {*MESSAGE_WRITERS, *(f"{s}.gz" for s in MESSAGE_WRITERS if s not in (".blf", ".db"))}


def number(low: float = -math.inf, high: float = math.inf, *, integer: bool = False, low_open: bool = False,
           high_open: bool = False, unit: str = ""):
    """An argparse ``type``: a finite number (a whole one if ``integer``) in ``[low, high]`` (ends open as asked).

    The message of a bad value names the accepted range: ``argument --m-min: must be in [0, 10000] kg, got 'nan'``.
    """
    if high == math.inf:
        interval = f"{'>' if low_open else '>='} {low:g}"
    else:
        interval = f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    interval += f" {unit}" if unit else ""

    def parse(text: str):
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {'a whole' if integer else 'a'} number, got {text!r}") from None
        below = value <= low if low_open else value < low
        above = value >= high if high_open else value > high
        if not math.isfinite(value) or below or above:
            raise argparse.ArgumentTypeError(f"must be {interval}, got {text!r}")
        return value

    parse.__name__ = "number"
    return parse


def _read_json(path: str, what: str) -> dict:
    """The JSON object in ``path``; :class:`UsageError` naming the file (and ``what`` it should be) otherwise.
    NaN and Infinity are not JSON numbers and are refused."""

    def refuse(constant: str):
        raise ValueError(f"{constant} is not a JSON number")

    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"), parse_constant=refuse)
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); expected {what}") from None
    except ValueError as exc:
        raise UsageError(f"{path}: not valid JSON ({exc}); expected {what}") from None
    if not isinstance(doc, dict):
        raise UsageError(f"{path}: expected {what}, got a JSON {type(doc).__name__}")
    return doc


def _field(doc: dict, key: str, path: str, what: str):
    """``doc[key]``, ``key`` dotted for nested objects ("environment.b"); :class:`UsageError` naming the file and the
    key if it is missing."""
    value = doc
    for part in key.split("."):
        if not isinstance(value, dict) or part not in value:
            raise UsageError(f"{path}: no {key!r}; not {what}")
        value = value[part]
    return value


def _soil_of(values, path: str, where: str, what: str) -> SoilParams:
    """θ from the JSON object ``values`` (``where`` in ``path``), every parameter within its physical range."""
    if not isinstance(values, dict):
        raise UsageError(f"{path}: {where} must be an object of the soil parameters {', '.join(PARAM_NAMES)}")
    missing = [name for name in PARAM_NAMES if name not in values]
    if missing:
        raise UsageError(f"{path}: {where} is missing {', '.join(missing)}; not {what}")
    checked = {name: ranges.check(name, values[name], f"{path}: {where}.{name}") for name in PARAM_NAMES}
    return SoilParams.from_dict(checked)


def _rom(text: str | None) -> tuple[str, ...]:
    if not text:
        return ()
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in FIXABLE]
    if bad:
        raise UsageError(f"--rom: cannot fix {', '.join(bad)}; choose from {', '.join(FIXABLE)}")
    return names


def _soil_and_env(name: str) -> tuple[SoilParams, Environment]:
    soil, env = config.load_soil(name)
    return soil, env if env is not None else config.default_environment()


IDENTIFY_RESULT = "an identification result (wlctl identify --json)"


def _load_params(path: str) -> tuple[SoilParams, str, Environment | None]:
    """θ (and rule, environment if recorded) from an identify JSON or a soil TOML."""
    if path.endswith(".toml"):
        soil, env = config.load_soil(path)
        return soil, DEFAULT_RULE, env
    doc = _read_json(path, IDENTIFY_RESULT)
    soil = _soil_of(_field(doc, "theta", path, IDENTIFY_RESULT), path, "theta", IDENTIFY_RESULT)
    rule = doc.get("rule", DEFAULT_RULE)
    if rule not in RULES:
        raise UsageError(f"{path}: rule {rule!r} is not a beta rule; choose from {', '.join(RULES)}")
    env = None
    if doc.get("environment") is not None:
        w, b = (ranges.check(k, _field(doc, f"environment.{k}", path, IDENTIFY_RESULT), f"{path}: environment.{k}")
                for k in ("w", "b"))
        env = Environment(w=w, b=b, alpha=config.default_environment().alpha)
    return soil, rule, env


def cmd_identify(args) -> int:
    rec = record_io.read(args.dig)
    nominal, env = _soil_and_env(args.soil)
    prior = None
    if args.prior:
        nominal, _, _ = _load_params(args.prior)
    if args.memory > 0:
        if not args.prior:
            raise UsageError("--memory needs --prior: the previous identification whose estimate is the prior")
        if args.no_refine:
            raise UsageError("--memory needs stage 4: the MAP fit (stage 5) extends it; drop --no-refine")
        try:
            prior = Prior(nominal, _field(_read_json(args.prior, IDENTIFY_RESULT), "information", args.prior,
                                          IDENTIFY_RESULT))
        except (TypeError, ValueError) as exc:
            raise UsageError(f"{args.prior}: information: {exc}") from None
    options = IdentifyOptions(rule=args.beta_rule, fixed=_rom(args.rom), starts=args.starts, seed=args.seed,
                              refine=not args.no_refine, memory=args.memory)
    result = identify(rec, env.w, env.b, nominal, options, prior)
    outputs.write_text(args.json, _json_text(result.as_json()))
    print(format_identification(result))
    if result.success:
        return 0
    why = "; ".join(result.fit_problems) or "a stage did not converge: " + ", ".join(
        f"stage {s.stage}: {s.status}" for s in result.stages if not s.success)
    print(f"wlctl identify: no usable soil estimate from {args.dig}: {why}", file=sys.stderr)
    return EXIT_FAILED


def format_identification(result) -> str:
    lines = [f"{'param':>6} {'value':>12} {'stderr':>12}  {'unit':<10} flags"]
    for name in PARAM_NAMES:
        value = getattr(result.theta, name)
        if name in result.fixed:
            se = "fixed"
        else:
            se = "n/a" if result.stderr[name] is None else f"{result.stderr[name]:.4g}"
        lines.append(f"{name:>6} {value:12.6g} {se:>12}  {UNITS[name]:<10} {' '.join(result.flags.get(name, ()))}".rstrip())
    if result.memory > 0:
        lines.append(f"MAP fit (stage 5) with the prior's estimate and information, memory {result.memory:g}")
    lines.append("stage  wall[s]  rmse F_T[N]  rmse F_N[N]  ok")
    for s in result.stages:
        lines.append(f"{s.stage:>5} {s.wall_s:8.3f} {s.rmse_F_T:12.4g} {s.rmse_F_N:12.4g}  {s.success}")
    lines.append(f"nrmse F_T {result.nrmse['F_T']:.4f}  F_N {result.nrmse['F_N']:.4f}  total {result.wall_s:.3f} s")
    lines += [f"note: {n}" for n in result.notes]
    lines += [f"meaningless fit: {n}" for n in result.fit_problems]
    return "\n".join(lines)


def cmd_predict(args) -> int:
    rec = record_io.read(args.dig)
    soil, rule, env = _load_params(args.params)
    if env is None:
        env = config.default_environment()
    f_t, f_n = predict(rec, soil, env.w, env.b, rule)
    rows = ["t,F_T,F_N"] + [f"{t!r},{a!r},{b!r}" for t, a, b in zip(rec.t.tolist(), f_t.tolist(), f_n.tolist())]
    outputs.write_text(args.out, "\n".join(rows) + "\n")
    rmse_t = float(np.sqrt(np.mean((f_t - rec.F_T) ** 2)))
    rmse_n = float(np.sqrt(np.mean((f_n - rec.F_N) ** 2)))
    print(f"predicted {len(rec)} rows -> {args.out}; RMSE against the record's forces: F_T {rmse_t:.4g} N, F_N {rmse_n:.4g} N")
    return 0


def cmd_sobol(args) -> int:
    from .machine.model import load_loader
    from .soil import sensitivity, synthetic

    soil, env = _soil_and_env(args.soil)
    rec = record_io.read(args.dig) if args.dig else synthetic.dig_record(synthetic.REFERENCE_PATH, soil, env,
                                                                         load_loader(), rule=args.beta_rule)
    result = sensitivity.sobol_indices(rec, env.w, env.b, n_base=args.samples, seed=args.seed, rule=args.beta_rule)
    with outputs.atomic(args.json) as out_json, outputs.atomic(args.plot) as out_plot:
        out_json.write_text(_json_text(result.as_json()))
        if out_plot:
            sensitivity.plot_sobol(result, out_plot)
    print(sensitivity.format_ranking(result))
    return 0


def _scenario_source(args) -> tuple[SoilParams, Environment]:
    """Soil and environment for planning/comparison: --params (identify JSON) or --soil (TOML/name)."""
    if args.params:
        soil, _, env = _load_params(args.params)
        env = env or config.default_environment()
    else:
        soil, env = _soil_and_env(args.soil)
    if args.alpha is not None:
        env = Environment(w=env.w, b=env.b, alpha=args.alpha)
    return soil, env


def cmd_plan(args) -> int:
    from .planning import settings as planner_settings
    from .planning.planner import Planner
    from .planning.plot import plot_plan

    soil, env = _scenario_source(args)
    settings = planner_settings.load(args.config, cost=args.cost)
    planner = Planner(settings, env.w, env.b, args.solver)
    plan = planner.plan(soil, env.alpha, m_min=args.m_min)
    with outputs.atomic(args.json) as out_json, outputs.atomic(args.plot) as out_plot:
        out_json.write_text(_json_text(plan.as_json()))
        if out_plot:
            plot_plan(plan, out_plot)
    e = plan.energy
    print(f"{'optimal' if plan.success else 'FAILED'}: {plan.status}")
    print(f"solver {plan.solver}, cost {settings.cost}: build {plan.build_time_s:.3f} s, solve {1e3 * plan.solve_time_s:.1f} ms, "
          f"{plan.iterations} iterations; energy {e.energy_J:.1f} J, payload {e.payload_kg:.1f} kg, "
          f"{e.energy_per_kg:.2f} J/kg")
    return 0 if plan.success else EXIT_FAILED


PLAN_DOCUMENT = "a plan (wlctl plan --json)"


def _load_plan(path: str):
    """A plan document (``t``, ``x`` and the ``settings`` it was made with, its cost one of COSTS if recorded) and the
    Scenario recorded in it."""
    from .planning.profile import Profile
    from .planning.settings import STATE_NAMES
    from .planning.trajectory import Scenario

    doc = _read_json(path, PLAN_DOCUMENT)
    try:
        t = np.asarray(_field(doc, "t", path, PLAN_DOCUMENT), dtype=float)
        x = np.asarray(_field(doc, "x", path, PLAN_DOCUMENT), dtype=float)
    except (TypeError, ValueError):
        raise UsageError(f"{path}: t and x must be arrays of numbers; not {PLAN_DOCUMENT}") from None
    if t.ndim != 1 or t.size < 2 or x.shape != (t.size, len(STATE_NAMES)):
        raise UsageError(f"{path}: t must have N+1 >= 2 times and x N+1 rows of the {len(STATE_NAMES)} states "
                         f"{', '.join(STATE_NAMES)}; got t {t.shape}, x {x.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x)) and np.all(np.diff(t) > 0)):
        raise UsageError(f"{path}: t and x must be finite and t increasing")
    soil = _soil_of(_field(doc, "settings.soil", path, PLAN_DOCUMENT), path, "settings.soil", PLAN_DOCUMENT)
    w, b = (ranges.check(k, _field(doc, f"settings.{k}", path, PLAN_DOCUMENT), f"{path}: settings.{k}")
            for k in ("w", "b"))
    alpha, mapped = _field(doc, "settings.alpha", path, PLAN_DOCUMENT), doc["settings"].get("profile")
    if alpha is None and mapped is not None:  # a plan on the pile map's profile
        try:
            profile = Profile(np.asarray(mapped["heights_m"], dtype=float))
        except (KeyError, TypeError, ValueError) as exc:
            raise UsageError(f"{path}: settings.profile: {exc}; not {PLAN_DOCUMENT}") from None
    else:
        profile = Profile.linear(ranges.check("alpha", alpha, f"{path}: settings.alpha"))
    cost = doc["settings"].get("cost")  # None: a plan from before the cost was recorded
    if cost is not None and cost not in COSTS:
        raise UsageError(f"{path}: settings.cost must be one of {', '.join(COSTS)}, got {cost!r}")
    return doc, Scenario(soil, w, b, profile)


def cmd_compare(args) -> int:
    from .planning import comparison
    from .planning import settings as planner_settings
    from .planning.profile import Profile
    from .planning.trajectory import Scenario

    plan_doc, recorded = _load_plan(args.plan)
    settings = planner_settings.load(args.config)
    if args.soil:
        soil, env = _soil_and_env(args.soil)
        scenario = Scenario(soil, env.w, env.b, Profile.linear(env.alpha))
    else:
        scenario = recorded
    doc = comparison.compare_json(plan_doc, scenario, settings)
    with outputs.atomic(args.json) as out_json, outputs.atomic(args.plot) as out_plot:
        out_json.write_text(_json_text(doc))
        if out_plot:
            comparison.plot_comparison(doc, out_plot)
    print(f"{'path':<20} {'energy [J]':>11} {'payload [kg]':>13} {'J/kg':>8} {'area [m^2]':>11}")
    for row in doc["paths"]:
        per_kg = "n/a" if row["energy_per_kg"] is None else f"{row['energy_per_kg']:.2f}"
        print(f"{row['name']:<20} {row['energy_J']:11.1f} {row['payload_kg']:13.1f} {per_kg:>8} {row['area_m2']:11.5f}")
    for skip in doc["skipped"]:
        print(f"skipped {skip['name']}: {skip['reason']}")
    print(f"the plan was made with the {doc['cost']} cost" if doc["cost"] else "the plan does not record its cost")
    print(_verdict_text(doc["verdict"], doc["paths"][0]["energy_per_kg"]))
    return 0


def _verdict_text(verdict: dict | None, plan_per_kg: float | None) -> str:
    """The compare verdict (:func:`wlctl.planning.comparison.verdict`) as one line per path that beats the plan."""
    if verdict is None:
        return "verdict: none (the plan carries no payload, its J/kg is not finite)"
    if verdict["beats_or_equals_all"]:
        return (f"verdict: optimal ({plan_per_kg:.2f} J/kg) beats or equals every comparison path compared "
                f"({', '.join(verdict['compared']) or 'none'}; equal: within {100 * verdict['rtol']:g} %)")
    lines = [f"verdict: optimal ({plan_per_kg:.2f} J/kg) is beaten by {len(verdict['beaten_by'])} of "
             f"{len(verdict['compared'])} comparison paths (by more than {100 * verdict['rtol']:g} %):"]
    for beat in verdict["beaten_by"]:
        breaks = ("it breaks the planner's constraints: " + ", ".join(beat["breaks"]) if beat["breaks"]
                  else "it keeps the planner's constraints")
        lines.append(f"  {beat['name']} {beat['energy_per_kg']:.2f} J/kg ({100 * beat['lower_by']:.2f} % lower); {breaks}")
    return "\n".join(lines)


def cmd_sim(args) -> int:
    from .sim.node import main_sim

    return main_sim(args.interface, args.channel, soil=args.soil, seed=args.seed, duration=args.duration,
                    command_timeout=args.command_timeout, key_file=args.key_file, plant=args.plant)


def cmd_keygen(args) -> int:
    """A new CAN key file (wlctl.canbus.secoc.write_key): mode 0600, never over an existing file (exit 2)."""
    from .canbus.secoc import write_key

    try:
        write_key(args.path)
    except FileExistsError:
        print(f"wlctl keygen: {args.path} exists; a key is never overwritten (remove it first)", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"wlctl keygen: {args.path}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"wlctl keygen: wrote a new 128-bit key to {args.path} (mode 0600); give the controller and the machine "
          "ECU the same key", file=sys.stderr)
    return 0


def cmd_demo(args) -> int:
    """The closed-loop demo: simulated loader + controller on the virtual bus in virtual time, the real worker;
    with a baseline ``--path`` also the same digs on that comparison path.  Progress on stderr, table on stdout."""
    from . import demo

    out = demo.run(digs=args.digs, soil=args.soil, seed=args.seed, path=args.path, run_dir=args.run_dir,
                   progress=sys.stderr, cost=args.cost, plant=args.plant)  # a bad --soil is exit 2 before anything starts
    if args.json:
        outputs.write_text(args.json, _json_text(demo.json_doc(out)))
    print(demo.format_table(out))
    return 0


def cmd_run(args) -> int:
    """The control process in real time on a CAN bus until ``--duration`` or SIGINT/SIGTERM (exit 0 on a clean stop)."""
    import logging

    import can

    from .canbus import CONTROLLER_RECEIVES, BusConfig, BusSupervisor, load_supervisor_settings, open_bus
    from .canbus.secoc import Authentication, KeyFileError, load_key
    from .control.loop import ControlLoop
    from .control.states import load_loop_settings
    from .control.worker.config import load_identification
    from .timing import MonotonicClock

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    soil, env = _soil_and_env(args.soil)
    settings = load_loop_settings(args.config)
    bus_settings = load_supervisor_settings(args.config)
    identification = load_identification(args.config)
    try:
        auth = Authentication(load_key(args.key_file), "controller") if args.key_file else None
    except KeyFileError as exc:
        print(f"wlctl run: key: {exc}", file=sys.stderr)
        return 2
    receives = CONTROLLER_RECEIVES + (("MachineAuth",) if auth is not None else ())
    try:  # bus errors and bus-off later on: closed and re-opened with back-off by the supervisor, never raised
        bus = BusSupervisor(lambda: open_bus(BusConfig(args.interface, args.channel), receives), bus_settings)
    except (can.CanError, OSError, ImportError) as exc:
        print(f"wlctl run: cannot open CAN bus {args.interface}/{args.channel}: {exc}", file=sys.stderr)
        return 1
    worker = recorder = None
    try:
        pile, digs_before, fill_factors = None, 0, ()
        if args.run_dir:  # a restart resumes from what the previous process recorded there (wlctl.control.rundir)
            from .control import rundir
            from .control.recorder import Recorder

            recorder = Recorder(args.run_dir, channel=args.channel)
            resumed = rundir.resume(args.run_dir, recorder, env.alpha)
            soil, pile, digs_before = resumed.soil or soil, resumed.pile, resumed.digs_before
            fill_factors = resumed.fill_factors
        if not args.no_worker:
            from .control.worker import PlanningWorker, WorkerConfig

            worker = PlanningWorker(WorkerConfig.for_environment(env, **identification)).start()  # a job waits till ready
        loop = ControlLoop(bus, soil, env, clock=MonotonicClock(), settings=settings, worker=worker,
                           recorder=recorder, pile=pile, digs_before=digs_before, fill_factors=fill_factors, auth=auth)
        summary = loop.run(MonotonicClock(), duration=args.duration)
    finally:
        if worker is not None:
            worker.stop()  # idempotent (run() already stopped it)
        if recorder is not None:
            recorder.close()  # idempotent (run() already closed it)
        bus.shutdown()
    print(json.dumps(summary, indent=1, default=str))
    return 0


def cmd_replay(args) -> int:
    """Replay a log (wlctl.control.replay); exit 0 with a summary, 2 on unusable input, 3 if no frame could be fed or
    the recorded controller started digs and the replay followed none (it ends in IDLE or FAULT without a dig).
    The commands log only with ``--commands``; the summary to ``--json``, else on stdout."""
    from .control import logread, replay

    try:
        paths = logread.log_paths(args.log)
    except FileNotFoundError as exc:
        raise UsageError(str(exc)) from None
    soil, env = _soil_and_env(args.soil or "sand")
    if args.soil is None:
        soil = logread.recorded_start_estimate(args.log) or soil
    worker = None
    try:
        if not args.no_worker:
            from .control.worker import PlanningWorker, WorkerConfig

            worker = PlanningWorker(WorkerConfig.for_environment(env)).start()
            if not worker.wait_ready(60.0):
                print(f"wlctl replay: planning worker not ready: {worker.last_error}", file=sys.stderr)
        with outputs.atomic(args.commands) as commands, outputs.atomic(args.json) as out_json:
            summary = replay.replay(paths, soil, env, commands_path=commands, worker=worker)
            summary["commands_log"] = args.commands
            if out_json:
                replay.write_summary(summary, out_json)
    finally:
        if worker is not None:
            worker.stop()
    if not args.json:
        print(json.dumps(summary, indent=1, sort_keys=True, default=str))
    log = summary["log"]
    if log["skipped"]:
        print(f"wlctl replay: skipped {sum(log['skipped'].values())} frame(s)/line(s): {log['skipped']}: "
              f"{'; '.join(log['skipped_detail'])}", file=sys.stderr)
    if not log["inputs_fed"]:
        print(f"wlctl replay: no input frame could be fed from {', '.join(log['files'])}: {log['frames']} frame(s) "
              f"read, none a machine frame the controller reads", file=sys.stderr)
        return EXIT_FAILED
    ctl = summary["controller"]
    if summary["recorded_dig_starts"] > 0 and summary["digs_found"] == 0 and ctl["final_state"] in ("IDLE", "FAULT"):
        # (a log that ends inside the dig cycle the replay follows is cut short, not unfollowed)
        print(f"wlctl replay: the recorded controller started {summary['recorded_dig_starts']} dig(s), the replay "
              f"followed none: it ended in {ctl['final_state']} after {ctl['faults']} fault(s), the last "
              f"{ctl['last_fault']}", file=sys.stderr)
        return EXIT_FAILED
    return 0


def cmd_study(args) -> int:
    """Run a study (wlctl.studies) into --out: figures, CSV tables, report.md; exit 3 if a work item failed."""
    from .studies import runner

    if args.plant != "analytic" and args.name != "energy":
        print(f"wlctl study: error: --plant {args.plant}: only the energy study runs on it", file=sys.stderr)
        return 2
    try:
        result = runner.run(args.name, args.out, quick=args.quick, workers=args.workers, scheduler=args.scheduler,
                            progress=sys.stderr, plant=args.plant)
    except OSError as exc:  # the scheduler cannot be reached, or the output folder cannot be written
        print(f"wlctl study: error: {exc}", file=sys.stderr)
        return 1
    for label, error in result["failures"]:
        print(f"wlctl study: failed: {label}: {error.splitlines()[0]}", file=sys.stderr)
    sizes = ", ".join(f"{name} {size // 1024} KB" for name, size in result["figures"].items())
    print(f"study {args.name}: {result['out']}/report.md in {result['wall_s']:.1f} s; figures: {sizes}")
    return EXIT_FAILED if result["failures"] else 0


SEED = number(0, integer=True)
DURATION = number(0, 1e9, low_open=True, unit="s")


def build_parser() -> argparse.ArgumentParser:
    """The parser; each command's ``outputs`` (option dest → kind of :func:`check_output`) are checked by :func:`main`."""
    parser = argparse.ArgumentParser(prog="wlctl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("identify", help="identify the soil from one dig record CSV")
    p.add_argument("dig", help="dig record CSV (t,d,L_t,rho,alpha,W_load,F_T,F_N)")
    p.add_argument("--rom", help=f"comma-separated parameters to fix (subset of {','.join(FIXABLE)})")
    p.add_argument("--starts", type=number(1, 1000, integer=True), default=1,
                   help="initial guesses per stage, 1-1000 (default 1)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the random initial guesses, >= 0 (default 0)")
    p.add_argument("--beta-rule", choices=RULES, default=DEFAULT_RULE)
    p.add_argument("--no-refine", action="store_true", help="skip stage 4 (joint refinement)")
    p.add_argument("--soil", default="paper", help="nominal soil and environment: name or TOML (default paper)")
    p.add_argument("--prior", help="previous identification JSON: its theta is the nominal (fixed values, first guess)")
    p.add_argument("--memory", type=number(0, 1), default=0.0,
                   help="lambda of the MAP fit with --prior's estimate and information as the prior, in [0, 1] "
                        "(default 0: the data-only fit; wlctl.soil.identify, stage 5)")
    p.add_argument("--json", required=True, help="output JSON")
    p.set_defaults(func=cmd_identify, outputs={"json": "file"})

    p = sub.add_parser("predict", help="predict the forces of a dig record from identified parameters")
    p.add_argument("dig")
    p.add_argument("--params", required=True, help="identify JSON (or a soil TOML)")
    p.add_argument("--out", required=True, help="output CSV t,F_T,F_N")
    p.set_defaults(func=cmd_predict, outputs={"out": "file"})

    p = sub.add_parser("sobol", help="Sobol sensitivity of the mean resultant force to the soil parameters")
    p.add_argument("--samples", type=number(2, 65536, integer=True), default=1024,
                   help="Sobol base sample count N, a power of two up to 65536 (default 1024)")
    p.add_argument("--dig", help="reference dig record CSV (default: synthetic reference dig in --soil)")
    p.add_argument("--soil", default="paper")
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--beta-rule", choices=RULES, default=DEFAULT_RULE)
    p.add_argument("--plot", help="bar chart (log scale); the suffix picks the format (.png, .pdf, .svg, ...)")
    p.add_argument("--json", required=True)
    p.set_defaults(func=cmd_sobol, outputs={"json": "file", "plot": "plot"})

    p = sub.add_parser("plan", help="plan the energy-optimal bucket path for a soil")
    source = p.add_mutually_exclusive_group()
    source.add_argument("--soil", default="paper", help="soil name or TOML (default paper)")
    source.add_argument("--params", help="identify JSON: plan for the identified soil")
    p.add_argument("--solver", choices=("fatrop", "ipopt"), help="NLP solver (default: configs/planner.toml)")
    p.add_argument("--cost", choices=COSTS, help="the NLP's cost: power2, the paper's sum of (P_r/P_ref)^2, or energy, "
                                                 "the excavation energy (default: configs/planner.toml [cost] kind)")
    p.add_argument("--config", help="planner TOML (default: configs/planner.toml)")
    p.add_argument("--m-min", type=number(0, 1e4, unit="kg"), help="minimum payload, 0-10000 kg (default: the config's)")
    p.add_argument("--alpha", type=number(0, math.pi / 2, high_open=True, unit="rad"),
                   help="pile slope, rad, in [0, pi/2) (default: the soil file's environment)")
    p.add_argument("--plot", help="four-panel figure of the plan; the suffix picks the format (.png, .pdf, ...)")
    p.add_argument("--json", required=True)
    p.set_defaults(func=cmd_plan, outputs={"json": "file", "plot": "plot"})

    p = sub.add_parser("compare", help="energy of a plan and of matched comparison paths under one force model, "
                                       "and whether the plan beats or equals every one")
    p.add_argument("--plan", required=True, help="plan JSON (wlctl plan --json)")
    p.add_argument("--soil", help="evaluate under this soil (name or TOML; default: the plan's own)")
    p.add_argument("--config", help="planner TOML (default: configs/planner.toml)")
    p.add_argument("--plot", help="two-panel figure: paths and J/kg; the suffix picks the format (.png, .pdf, ...)")
    p.add_argument("--json", required=True)
    p.set_defaults(func=cmd_compare, outputs={"json": "file", "plot": "plot"})

    p = sub.add_parser("sim", help="run the simulated loader as a CAN node in real time")
    p.add_argument("--interface", default="socketcan", help="python-can interface (default socketcan)")
    p.add_argument("--channel", required=True,
                   help="CAN channel (required: a simulated machine never sends onto a bus it was not told to; "
                        "vcan0 on a bench)")
    p.add_argument("--soil", help="truth soil: gravel, sand, dirt or a truth TOML (default: configs/sim.toml); with "
                                  "--plant dem a DEM material: sand, gravel or a TOML (default sand)")
    p.add_argument("--seed", type=SEED, help="seed of noise and per-dig variability, >= 0 (default: configs/sim.toml)")
    p.add_argument("--plant", choices=PLANTS, default="analytic",
                   help="analytic (default): the truth soil; dem: a pile of grains in the pymunk engine (docs/dem.md; "
                        "real time only where the engine keeps up: overruns are counted)")
    p.add_argument("--duration", type=DURATION, help="seconds to run, > 0 (default: until SIGINT/SIGTERM)")
    p.add_argument("--command-timeout", type=number(0, 10, low_open=True, unit="s"), metavar="S",
                   help="the machine ECU's command timeout in s, at most 10 (default: configs/sim.toml, 0.05)")
    p.add_argument("--key-file", help="authenticate the CAN frames with this key (wlctl keygen; a file only its owner "
                                      "can read; drivers/README.md). Default: no authentication")
    p.set_defaults(func=cmd_sim, outputs={})

    p = sub.add_parser("keygen", help="write a new key for authenticated CAN frames (mode 0600)")
    p.add_argument("path", help="the key file to create (never overwritten)")
    p.set_defaults(func=cmd_keygen, outputs={})

    p = sub.add_parser("demo", help="the closed loop: simulated loader + controller on a virtual bus, virtual time")
    p.add_argument("--digs", type=number(1, 1000, integer=True), default=5, help="digs to run, 1-1000 (default 5)")
    p.add_argument("--soil", default="sand",
                   help="gravel, sand or dirt (default sand): the simulator's truth soil configs/soils/truth/NAME.toml, "
                        "the controller starting from configs/soils/NAME.toml; or a truth soil TOML "
                        "(as configs/soils/truth/*.toml), the controller starting from the shipped soil of the "
                        "file's name, else the paper's")
    p.add_argument("--path", choices=("optimal", "bezier", "linear", "stepwise"), default="optimal",
                   help="optimal (default): dig the planner's plans; bezier, linear or stepwise: also run the same digs "
                        "on that comparison path made from each optimal plan, and compare J/kg")
    p.add_argument("--seed", type=SEED, default=1, help="seed of the simulator's noise and variability (default 1; "
                                                          "on the DEM plant also of its pile)")
    p.add_argument("--plant", choices=PLANTS, default="analytic",
                   help="analytic (default): the truth soil; dem: a pile of grains in the pymunk engine, --soil then "
                        "naming a material configs/soils/dem/NAME.toml (sand, gravel) or a path to one (docs/dem.md)")
    p.add_argument("--cost", choices=COSTS, help="the cost the worker plans with: power2 or energy (as wlctl plan "
                                                 "--cost; default: configs/planner.toml [cost] kind)")
    p.add_argument("--json", help="per-dig results and loop timing as JSON")
    p.add_argument("--run-dir", help="record the run here (CAN logs, dig CSVs, digs.jsonl); start from its last soil estimate")
    p.set_defaults(func=cmd_demo, outputs={"json": "file", "run_dir": "dir"})

    p = sub.add_parser("run", help="run the controller in real time on a CAN bus (until SIGINT/SIGTERM)")
    p.add_argument("--interface", default="socketcan", help="python-can interface (default socketcan)")
    p.add_argument("--channel", default="can0", help="CAN channel (default can0)")
    p.add_argument("--soil", default="sand", help="first soil estimate and pile: name or TOML (default sand)")
    p.add_argument("--duration", type=DURATION, help="seconds to run, > 0 (default: until SIGINT/SIGTERM)")
    p.add_argument("--no-worker", action="store_true", help="no dig-to-dig identification and planning")
    p.add_argument("--run-dir", help="record the run here (CAN logs, dig CSVs, digs.jsonl); start from its last soil estimate")
    p.add_argument("--key-file", help="authenticate the CAN frames with this key (wlctl keygen; a file only its owner "
                                      "can read; drivers/README.md). Default: no authentication")
    p.add_argument("--config", help="the controller's settings, a controller.toml ([loop], [bus], [identification]; "
                                    "default: the packaged configs/controller.toml)")
    p.set_defaults(func=cmd_run, outputs={"run_dir": "dir"})

    p = sub.add_parser("replay", help="feed a recorded CAN log through the controller in virtual time")
    p.add_argument("log", help="a CAN log (candump .log, .asc, .blf, ...) or a run directory of wlctl run/demo --run-dir")
    p.add_argument("--json", help="write the summary here (default: print it)")
    p.add_argument("--commands", help="write the frames the controller would have sent to this CAN log (the suffix "
                                      "picks the format: .log, .asc, .blf, ...; default: not written)")
    p.add_argument("--soil", help="first soil estimate and pile: name or TOML (default: what a run directory's first "
                                  "dig used, else sand)")
    p.add_argument("--no-worker", action="store_true", help="no identification and planning between digs")
    p.set_defaults(func=cmd_replay, outputs={"json": "file", "commands": "canlog"})

    p = sub.add_parser("study", help="reproduce the paper's studies: figures, CSV tables and report.md")
    p.add_argument("name", choices=("sobol", "rom", "planner", "energy", "all"))
    p.add_argument("--out", default="study-results", help="output folder (default study-results)")
    p.add_argument("--quick", action="store_true", help="reduced grids (CI; all --quick in about 2 minutes)")
    p.add_argument("--workers", type=number(1, 256, integer=True), default=2,
                   help="local dask worker processes, 1-256 (default 2)")
    p.add_argument("--scheduler", help="dask scheduler address (tcp://HOST:8786) instead of local processes")
    p.add_argument("--plant", choices=PLANTS, default="analytic",
                   help="energy only: analytic (default) or dem, the pile of grains (sand and gravel, 8 piles, "
                        "5 digs per run: docs/dem.md)")
    p.set_defaults(func=cmd_study, outputs={"out": "dir"})
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        for dest, kind in args.outputs.items():
            if getattr(args, dest) is not None:
                check_output(getattr(args, dest), f"--{dest.replace('_', '-')}", kind)
        return args.func(args)
    except (record_io.RecordError, config.ConfigError, UsageError, ValueError) as exc:
        print(f"wlctl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:  # the reader of stdout went away (``wlctl … | head``): quietly, as a Unix tool does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error when Python flushes it
        return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
