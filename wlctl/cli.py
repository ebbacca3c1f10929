"""``wlctl`` command line: identify, predict, sobol, plan, compare, sim, demo, run.

Exit status: 0 success; 2 bad input (file, option, config or a value the models reject);
3 the identification did not converge or the planner found no optimal plan.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from . import config
from .soil import record as record_io
from .soil.beta import DEFAULT_RULE, RULES
from .soil.identify import IdentifyOptions, identify, predict
from .soil.params import FIXABLE, PARAM_NAMES, UNITS, Environment, SoilParams

EXIT_INPUT = 2
EXIT_FAILED = 3


class UsageError(Exception):
    """Bad command-line input: reported on stderr with exit status 2."""


def _write_json(path: str, payload: dict) -> None:
    Path(path).write_text(json.dumps(payload, indent=2, allow_nan=False) + "\n")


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


def _load_params(path: str) -> tuple[SoilParams, str, Environment | None]:
    """θ (and rule, environment if recorded) from an identify JSON or a soil TOML."""
    if path.endswith(".toml"):
        soil, env = config.load_soil(path)
        return soil, DEFAULT_RULE, env
    try:
        doc = json.loads(Path(path).read_text())
        theta = doc["theta"]
        soil = SoilParams(**{name: float(theta[name]) for name in PARAM_NAMES})
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror}") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise UsageError(f"{path}: not an identification result with a complete 'theta': {exc}") from None
    env_doc = doc.get("environment")
    env = None
    if env_doc:
        env = Environment(w=float(env_doc["w"]), b=float(env_doc["b"]), alpha=config.default_environment().alpha)
    return soil, doc.get("rule", DEFAULT_RULE), env


def cmd_identify(args) -> int:
    rec = record_io.read(args.dig)
    nominal, env = _soil_and_env(args.soil)
    if args.prior:
        nominal, _, _ = _load_params(args.prior)
    options = IdentifyOptions(rule=args.beta_rule, fixed=_rom(args.rom), starts=args.starts, seed=args.seed,
                              refine=not args.no_refine)
    result = identify(rec, env.w, env.b, nominal, options)
    _write_json(args.json, result.as_json())
    print(format_identification(result))
    return 0 if result.success else EXIT_FAILED


def format_identification(result) -> str:
    lines = [f"{'param':>6} {'value':>12} {'stderr':>12}  unit"]
    for name in PARAM_NAMES:
        value = getattr(result.theta, name)
        if name in result.fixed:
            se = "fixed"
        else:
            se = "n/a" if result.stderr[name] is None else f"{result.stderr[name]:.4g}"
        lines.append(f"{name:>6} {value:12.6g} {se:>12}  {UNITS[name]}")
    lines.append("stage  wall[s]  rmse F_T[N]  rmse F_N[N]  ok")
    for s in result.stages:
        lines.append(f"{s.stage:>5} {s.wall_s:8.3f} {s.rmse_F_T:12.4g} {s.rmse_F_N:12.4g}  {s.success}")
    lines.append(f"nrmse F_T {result.nrmse['F_T']:.4f}  F_N {result.nrmse['F_N']:.4f}  total {result.wall_s:.3f} s")
    lines += [f"note: {n}" for n in result.notes]
    return "\n".join(lines)


def cmd_predict(args) -> int:
    rec = record_io.read(args.dig)
    soil, rule, env = _load_params(args.params)
    if env is None:
        env = config.default_environment()
    f_t, f_n = predict(rec, soil, env.w, env.b, rule)
    rows = ["t,F_T,F_N"] + [f"{t!r},{a!r},{b!r}" for t, a, b in zip(rec.t.tolist(), f_t.tolist(), f_n.tolist())]
    Path(args.out).write_text("\n".join(rows) + "\n")
    rmse_t = float(np.sqrt(np.mean((f_t - rec.F_T) ** 2)))
    rmse_n = float(np.sqrt(np.mean((f_n - rec.F_N) ** 2)))
    print(f"predicted {len(rec)} rows -> {args.out}; RMSE against the record's forces: F_T {rmse_t:.4g} N, F_N {rmse_n:.4g} N")
    return 0


def cmd_sobol(args) -> int:
    from .soil import sensitivity, synthetic

    soil, env = _soil_and_env(args.soil)
    rec = record_io.read(args.dig) if args.dig else synthetic.dig_record(synthetic.REFERENCE_PATH, soil, env, rule=args.beta_rule)
    result = sensitivity.sobol_indices(rec, env.w, env.b, n_base=args.samples, seed=args.seed, rule=args.beta_rule)
    _write_json(args.json, result.as_json())
    if args.plot:
        sensitivity.plot_sobol(result, args.plot)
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
    settings = planner_settings.load(args.config)
    planner = Planner(settings, env.w, env.b, args.solver)
    plan = planner.plan(soil.as_dict(), env.alpha, m_min=args.m_min)
    _write_json(args.json, plan.as_json())
    if args.plot:
        plot_plan(plan, args.plot)
    e = plan.energy
    print(f"{'optimal' if plan.success else 'FAILED'}: {plan.status}")
    print(f"solver {plan.solver}: build {plan.build_time_s:.3f} s, solve {1e3 * plan.solve_time_s:.1f} ms, "
          f"{plan.iterations} iterations; energy {e.energy_J:.1f} J, payload {e.payload_kg:.1f} kg, "
          f"{e.energy_per_kg:.2f} J/kg")
    return 0 if plan.success else EXIT_FAILED


def cmd_compare(args) -> int:
    from .planning import comparison
    from .planning import settings as planner_settings
    from .planning.trajectory import Scenario

    try:
        plan_doc = json.loads(Path(args.plan).read_text())
        recorded = plan_doc["settings"]
    except OSError as exc:
        raise UsageError(f"{args.plan}: cannot read: {exc.strerror}") from None
    except (ValueError, KeyError) as exc:
        raise UsageError(f"{args.plan}: not a plan JSON (wlctl plan --json): {exc}") from None
    settings = planner_settings.load(args.config)
    if args.soil:
        soil, env = _soil_and_env(args.soil)
        scenario = Scenario(soil.as_dict(), env.w, env.b, env.alpha)
    else:
        scenario = Scenario(recorded["soil"], recorded["w"], recorded["b"], recorded["alpha"])
    doc = comparison.compare_json(plan_doc, scenario, settings)
    _write_json(args.json, doc)
    if args.plot:
        comparison.plot_comparison(doc, args.plot)
    print(f"{'path':<20} {'energy [J]':>11} {'payload [kg]':>13} {'J/kg':>8} {'area [m^2]':>11}")
    for row in doc["paths"]:
        per_kg = "n/a" if row["energy_per_kg"] is None else f"{row['energy_per_kg']:.2f}"
        print(f"{row['name']:<20} {row['energy_J']:11.1f} {row['payload_kg']:13.1f} {per_kg:>8} {row['area_m2']:11.5f}")
    for skip in doc["skipped"]:
        print(f"skipped {skip['name']}: {skip['reason']}")
    return 0


def cmd_sim(args) -> int:
    from .sim.node import main_sim

    if args.command_timeout is not None and not args.command_timeout > 0:
        raise UsageError(f"--command-timeout must be > 0 s, got {args.command_timeout}")
    return main_sim(args.interface, args.channel, soil=args.soil, seed=args.seed, duration=args.duration,
                    command_timeout=args.command_timeout)


def cmd_demo(args) -> int:
    """The closed-loop demo: simulated loader + controller on the virtual bus in virtual time, the real worker;
    with a baseline ``--path`` also the same digs on that comparison path.  Progress on stderr, table on stdout."""
    from .control import demo

    config.load_soil(args.soil)  # a bad --soil is exit 2 before anything starts
    out = demo.run(digs=args.digs, soil=args.soil, seed=args.seed, path=args.path, run_dir=args.run_dir,
                   progress=sys.stderr)
    print(demo.format_table(out))
    if args.json:
        _write_json(args.json, demo.json_doc(out))
    return 0


def cmd_run(args) -> int:
    """The control process in real time on a CAN bus until ``--duration`` or SIGINT/SIGTERM (exit 0 on a clean stop)."""
    import logging

    import can

    from .canbus import INPUT_MESSAGES, BusConfig, BusSupervisor, load_supervisor_settings, open_bus
    from .control.loop import ControlLoop
    from .control.states import load_loop_settings
    from .timing import MonotonicClock

    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    soil, env = _soil_and_env(args.soil)
    settings = load_loop_settings()
    bus_settings = load_supervisor_settings()
    try:  # bus errors and bus-off later on: closed and re-opened with back-off by the supervisor, never raised
        bus = BusSupervisor(lambda: open_bus(BusConfig(args.interface, args.channel), INPUT_MESSAGES), bus_settings)
    except (can.CanError, OSError, ImportError) as exc:
        print(f"wlctl run: cannot open CAN bus {args.interface}/{args.channel}: {exc}", file=sys.stderr)
        return 1
    worker = recorder = None
    try:
        pile, digs_before = None, 0
        if args.run_dir:  # a restart resumes from what the previous process recorded there (wlctl.control.rundir)
            from .control import rundir
            from .control.recorder import Recorder

            recorder = Recorder(args.run_dir, channel=args.channel)
            resumed = rundir.resume(args.run_dir, recorder, env.alpha)
            soil, pile, digs_before = resumed.soil or soil, resumed.pile, resumed.digs_before
        if not args.no_worker:
            from .control.worker import PlanningWorker, WorkerConfig

            worker = PlanningWorker(WorkerConfig.for_environment(env)).start()  # ready in ~1 s; a job waits till then
        loop = ControlLoop(bus, soil, env, clock=MonotonicClock(), settings=settings, worker=worker,
                           recorder=recorder, pile=pile, digs_before=digs_before)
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
    """Replay a log (wlctl.control.replay); exit 0 with a summary, 2 on unusable input, 3 if no frame could be fed."""
    from .control import replay

    try:
        paths = replay.log_paths(args.log)
    except FileNotFoundError as exc:
        raise UsageError(str(exc)) from None
    soil, env = _soil_and_env(args.soil or "sand")
    if args.soil is None:
        soil = replay.recorded_start_estimate(args.log) or soil
    worker = None
    try:
        if not args.no_worker:
            from .control.worker import PlanningWorker, WorkerConfig

            worker = PlanningWorker(WorkerConfig.for_environment(env)).start()
            if not worker.wait_ready(60.0):
                print(f"wlctl replay: planning worker not ready: {worker.last_error}", file=sys.stderr)
        summary = replay.replay(paths, soil, env, commands_path=args.commands, worker=worker)
    finally:
        if worker is not None:
            worker.stop()
    if args.json:
        replay.write_summary(summary, args.json)
    else:
        print(json.dumps(summary, indent=1, sort_keys=True, default=str))
    skipped = summary["log"]["skipped"]
    if skipped:
        print(f"wlctl replay: skipped {sum(skipped.values())} frame(s)/line(s): {skipped} (see log.skipped_detail)",
              file=sys.stderr)
    return 0 if summary["log"]["inputs_fed"] else EXIT_FAILED


def cmd_study(args) -> int:
    """Run a study (wlctl.studies) into --out: figures, CSV tables, report.md; exit 3 if a work item failed."""
    from .studies import runner

    try:
        result = runner.run(args.name, args.out, quick=args.quick, workers=args.workers, scheduler=args.scheduler,
                            progress=sys.stderr)
    except OSError as exc:  # the scheduler cannot be reached, or the output folder cannot be written
        print(f"wlctl study: error: {exc}", file=sys.stderr)
        return 1
    for label, error in result["failures"]:
        print(f"wlctl study: failed: {label}: {error.splitlines()[0]}", file=sys.stderr)
    sizes = ", ".join(f"{name} {size // 1024} KB" for name, size in result["figures"].items())
    print(f"study {args.name}: {result['out']}/report.md in {result['wall_s']:.1f} s; figures: {sizes}")
    return EXIT_FAILED if result["failures"] else 0


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wlctl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("identify", help="identify the soil from one dig record CSV")
    p.add_argument("dig", help="dig record CSV (t,d,L_t,rho,alpha,W_load,F_T,F_N)")
    p.add_argument("--rom", help=f"comma-separated parameters to fix (subset of {','.join(FIXABLE)})")
    p.add_argument("--starts", type=_positive_int, default=1, help="initial guesses per stage (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random initial guesses (default 0)")
    p.add_argument("--beta-rule", choices=RULES, default=DEFAULT_RULE)
    p.add_argument("--no-refine", action="store_true", help="skip stage 4 (joint refinement)")
    p.add_argument("--soil", default="paper", help="nominal soil and environment: name or TOML (default paper)")
    p.add_argument("--prior", help="previous identification JSON: its theta is the nominal (fixed values, first guess)")
    p.add_argument("--json", required=True, help="output JSON")
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser("predict", help="predict the forces of a dig record from identified parameters")
    p.add_argument("dig")
    p.add_argument("--params", required=True, help="identify JSON (or a soil TOML)")
    p.add_argument("--out", required=True, help="output CSV t,F_T,F_N")
    p.set_defaults(func=cmd_predict)

    p = sub.add_parser("sobol", help="Sobol sensitivity of the mean resultant force to the soil parameters")
    p.add_argument("--samples", type=_positive_int, default=1024, help="Sobol base sample count N (default 1024)")
    p.add_argument("--dig", help="reference dig record CSV (default: synthetic reference dig in --soil)")
    p.add_argument("--soil", default="paper")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--beta-rule", choices=RULES, default=DEFAULT_RULE)
    p.add_argument("--plot", help="bar chart PNG (log scale)")
    p.add_argument("--json", required=True)
    p.set_defaults(func=cmd_sobol)

    p = sub.add_parser("plan", help="plan the energy-optimal bucket path for a soil")
    source = p.add_mutually_exclusive_group()
    source.add_argument("--soil", default="paper", help="soil name or TOML (default paper)")
    source.add_argument("--params", help="identify JSON: plan for the identified soil")
    p.add_argument("--solver", choices=("fatrop", "ipopt"), help="NLP solver (default: configs/planner.toml)")
    p.add_argument("--config", help="planner TOML (default: configs/planner.toml)")
    p.add_argument("--m-min", type=float, help="minimum payload, kg (default: the config's)")
    p.add_argument("--alpha", type=float, help="pile slope, rad (default: the soil file's environment)")
    p.add_argument("--plot", help="four-panel PNG of the plan")
    p.add_argument("--json", required=True)
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("compare", help="energy of a plan and of matched comparison paths under one force model")
    p.add_argument("--plan", required=True, help="plan JSON (wlctl plan --json)")
    p.add_argument("--soil", help="evaluate under this soil (name or TOML; default: the plan's own)")
    p.add_argument("--config", help="planner TOML (default: configs/planner.toml)")
    p.add_argument("--plot", help="two-panel PNG: paths and J/kg")
    p.add_argument("--json", required=True)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("sim", help="run the simulated loader as a CAN node in real time")
    p.add_argument("--interface", default="socketcan", help="python-can interface (default socketcan)")
    p.add_argument("--channel", default="vcan0", help="CAN channel (default vcan0)")
    p.add_argument("--soil", help="truth soil: gravel, sand, dirt or a TOML (default: configs/sim.toml)")
    p.add_argument("--seed", type=int, help="seed of noise and per-dig variability (default: configs/sim.toml)")
    p.add_argument("--duration", type=float, help="seconds to run (default: until SIGINT/SIGTERM)")
    p.add_argument("--command-timeout", type=float, metavar="S",
                   help="the machine ECU's command timeout in s (default: configs/sim.toml, 0.05)")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("demo", help="the closed loop: simulated loader + controller on a virtual bus, virtual time")
    p.add_argument("--digs", type=_positive_int, default=5, help="digs to run (default 5)")
    p.add_argument("--soil", default="sand", help="truth soil and pile: gravel, sand, dirt or a TOML (default sand)")
    p.add_argument("--path", choices=("optimal", "bezier", "linear", "stepwise"), default="optimal",
                   help="optimal (default): dig the planner's plans; bezier, linear or stepwise: also run the same digs "
                        "on that comparison path made from each optimal plan, and compare J/kg")
    p.add_argument("--seed", type=int, default=1, help="seed of the simulator's noise and variability (default 1)")
    p.add_argument("--json", help="per-dig results and loop timing as JSON")
    p.add_argument("--run-dir", help="record the run here (CAN logs, dig CSVs, digs.jsonl); start from its last soil estimate")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("run", help="run the controller in real time on a CAN bus (until SIGINT/SIGTERM)")
    p.add_argument("--interface", default="socketcan", help="python-can interface (default socketcan)")
    p.add_argument("--channel", default="can0", help="CAN channel (default can0)")
    p.add_argument("--soil", default="sand", help="first soil estimate and pile: name or TOML (default sand)")
    p.add_argument("--duration", type=float, help="seconds to run (default: until SIGINT/SIGTERM)")
    p.add_argument("--no-worker", action="store_true", help="no dig-to-dig identification and planning")
    p.add_argument("--run-dir", help="record the run here (CAN logs, dig CSVs, digs.jsonl); start from its last soil estimate")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("replay", help="feed a recorded CAN log through the controller in virtual time")
    p.add_argument("log", help="a CAN log (candump .log, .asc, .blf, ...) or a run directory of wlctl run/demo --run-dir")
    p.add_argument("--json", help="write the summary here (default: print it)")
    p.add_argument("--commands", default="replay-commands.log",
                   help="log of the frames the controller would have sent (format by suffix; default replay-commands.log)")
    p.add_argument("--soil", help="first soil estimate and pile: name or TOML (default: what a run directory's first "
                                  "dig used, else sand)")
    p.add_argument("--no-worker", action="store_true", help="no identification and planning between digs")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("study", help="reproduce the paper's studies: figures, CSV tables and report.md")
    p.add_argument("name", choices=("sobol", "rom", "planner", "energy", "all"))
    p.add_argument("--out", default="study-results", help="output folder (default study-results)")
    p.add_argument("--quick", action="store_true", help="reduced grids (CI; all --quick in about 2 minutes)")
    p.add_argument("--workers", type=_positive_int, default=2, help="local dask worker processes (default 2)")
    p.add_argument("--scheduler", help="dask scheduler address (tcp://HOST:8786) instead of local processes")
    p.set_defaults(func=cmd_study)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (record_io.RecordError, config.ConfigError, UsageError, ValueError) as exc:
        print(f"wlctl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT


if __name__ == "__main__":
    sys.exit(main())
