"""Log replay (wlctl/control/replay.py, ``wlctl replay``): determinism, fidelity to the live run, bad logs."""

import json
from pathlib import Path

import pytest

from wlctl import cli, config
from wlctl import demo
from wlctl.canbus import frame_id
from wlctl.control.rundir import read_digs
from wlctl.control.logread import recorded_start_estimate
from wlctl.control.recorder import Recorder
from wlctl.control.replay import replay
from wlctl.rig import VirtualRig
from wlctl.soil.params import PARAM_NAMES
from rigs import DroppingBus, dig_until, restart

DATA = Path(__file__).parent / "data"
SAND_LOG = DATA / "sand-1dig.log"
GRAVEL_BLF = DATA / "gravel-2digs.blf"


@pytest.fixture(scope="module")
def worker():
    from wlctl.control.worker import PlanningWorker, WorkerConfig

    _, env = config.load_soil("sand")
    w = PlanningWorker(WorkerConfig.for_environment(env)).start()
    assert w.wait_ready(60.0), w.last_error
    yield w
    w.stop()


def _replay_cli(tmp_path, monkeypatch, name, *args):
    out = tmp_path / name
    out.mkdir()
    monkeypatch.chdir(out)
    assert cli.main(["replay", *map(str, args), "--json", "summary.json", "--commands", "commands.log"]) == 0
    return out


def test_sample_logs_are_small():
    assert all(p.stat().st_size < 1_000_000 for p in (SAND_LOG, GRAVEL_BLF))


def test_two_replays_of_a_log_give_byte_identical_outputs(tmp_path, monkeypatch):
    a = _replay_cli(tmp_path, monkeypatch, "a", SAND_LOG, "--soil", "sand")
    b = _replay_cli(tmp_path, monkeypatch, "b", SAND_LOG, "--soil", "sand")
    for name in ("summary.json", "commands.log"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    summary = json.loads((a / "summary.json").read_text())
    assert summary["digs_found"] == 1 == summary["recorded_dig_starts"] and summary["log"]["skipped"] == {}
    assert summary["log"]["cycles_from"] == "recorded" and summary["controller"]["faults"] == 0
    (dig,) = summary["digs"]
    assert set(dig["theta"]) == set(PARAM_NAMES) and dig["error"] is None and dig["samples"] > 100
    assert summary["controller"]["commands_sent"] == len((a / "commands.log").read_text().splitlines())


def test_a_recorded_demo_run_replays_to_the_soil_estimates_it_produced(tmp_path, worker):
    run_dir = tmp_path / "run"
    demo.run_once(2, "sand", 1, run_dir=str(run_dir))
    live = [e["theta"] for e in read_digs(run_dir).entries]
    assert len(live) == 2 and all(live)
    start = recorded_start_estimate(run_dir)
    soil, env = config.load_soil("sand")
    assert start == soil  # the demo started from the nominal sand estimate
    summary = replay(run_dir, start, env, commands_path=tmp_path / "commands.log", worker=worker)
    assert summary["digs_found"] == 2 and summary["controller"]["faults"] == 0
    for replayed, recorded in zip([d["theta"] for d in summary["digs"]], live):
        assert replayed.keys() == recorded.keys()
        for name in PARAM_NAMES:
            assert replayed[name] == pytest.approx(recorded[name], rel=1e-6, abs=1e-9), name


def test_the_blf_sample_replays_its_two_digs(worker, tmp_path):
    soil, env = config.load_soil("gravel")
    summary = replay(GRAVEL_BLF, soil, env, commands_path=tmp_path / "commands.blf", worker=worker)
    assert summary["digs_found"] == 2 == summary["recorded_dig_starts"] and summary["log"]["skipped"] == {}
    assert all(d["theta"] is not None and d["plan_status"] for d in summary["digs"])
    assert summary["digs"][1]["plan"] == "worker:1"  # the second dig used the plan made from the first
    assert (tmp_path / "commands.blf").stat().st_size > 0


def _corrupt(lines: list[str]) -> tuple[list[str], str]:
    lines = list(lines)
    lines[99] = "this is not a candump line"
    lines[199] = "(abc) can0 0CF00400#00"
    moved = lines.pop(300)  # a frame moved 500 lines later: its timestamp goes back there
    lines.insert(800, moved)
    text = "\n".join(lines)
    return lines, text[: len(text) - 7]  # the last line cut short, no newline


def test_a_corrupted_log_is_reported_line_by_line_and_the_rest_replayed(tmp_path):
    _, text = _corrupt(SAND_LOG.read_text().splitlines())
    bad = tmp_path / "bad.log"
    bad.write_text(text)
    soil, env = config.load_soil("sand")
    summary = replay(bad, soil, env, worker=None)
    skipped = summary["log"]["skipped"]
    assert skipped == {"out_of_order": 1, "truncated": 1, "unparsable": 2}, skipped
    details = " | ".join(summary["log"]["skipped_detail"])
    assert "bad.log:100" in details and "bad.log:200" in details and "no newline" in details
    assert summary["digs_found"] == 1 and summary["digs"][0]["error"] == "no worker"
    frames = len(SAND_LOG.read_text().splitlines())  # one frame per line
    assert summary["log"]["frames"] == frames - 2 - 1  # the two unparsable lines and the truncated one are not frames


def test_a_recorded_overrun_is_replayed_on_the_recorded_period_grid(tmp_path):
    """The live loop stalled 50 ms after its 300th cycle (every later frame 50 ms later): the replay skips the same
    five deadlines, and finds the same dig."""
    lines, shifted, cycles = SAND_LOG.read_text().splitlines(), [], 0
    for line in lines:
        stamp, rest = line[1:].split(")", 1)
        late = 0.05 if cycles >= 300 else 0.0
        shifted.append(f"({float(stamp) + late:.6f}){rest}")
        cycles += line.endswith(" T") and " 0CFF20A0#" in line  # the controller's ControlCommand closes a cycle
    stalled = tmp_path / "stalled.log"
    stalled.write_text("\n".join(shifted) + "\n")
    soil, env = config.load_soil("sand")
    base = replay(SAND_LOG, soil, env, worker=None)["controller"]
    late = replay(stalled, soil, env, worker=None)
    assert base["overruns"] == 0 and base["missed_deadlines"] == 0
    assert late["controller"]["overruns"] == 1 and late["controller"]["missed_deadlines"] == 5
    assert late["digs_found"] == 1 and late["controller"]["faults"] == 0


@pytest.mark.parametrize("shift", [0.006, 0.0099], ids=["sent-late", "sent-at-the-end-of-its-period"])
def test_a_command_sent_late_in_its_period_stays_in_its_slot(tmp_path, shift):
    """One cycle's sent frames 6 or 9.9 ms late (a late start or a long compute, no live overrun; a command is stamped
    when it is sent): nothing skipped, no overrun in the replay, and the dig is found as before."""
    lines = SAND_LOG.read_text().splitlines()
    commands = [line for line in lines if line.endswith(" T") and " 0CFF20A0#" in line]
    stamp = commands[300][1:].split(")", 1)[0]  # the cycle's sent frames (command, status) share its stamp
    out = [f"({float(stamp) + shift:.6f}){line.split(')', 1)[1]}" if line.endswith(" T") and line[1:].startswith(stamp)
           else line for line in lines]
    late = tmp_path / "late.log"
    late.write_text("\n".join(out) + "\n")
    soil, env = config.load_soil("sand")
    summary = replay(late, soil, env, worker=None)
    assert summary["controller"]["overruns"] == 0 and summary["controller"]["missed_deadlines"] == 0
    assert summary["digs_found"] == 1 and summary["log"]["skipped"] == {}
    assert summary["log"]["cycles"] == sum(line.endswith(" T") and " 0CFF20A0#" in line for line in lines)


def test_a_run_directory_spanning_a_controller_restart_replays_both_processes(tmp_path, worker):
    """A `wlctl run` stopped after its first dig and restarted on the same run directory (rigs.restart: the machine
    latches on its command timeout, the operator confirms, the new process resumes from the run directory), each
    process with a planning worker: the replay finds two controller processes and two digs numbered 1 and 2, the
    second started from the soil estimate identified from the first and dug on the start template, as `wlctl run`
    restarts, and without a fault: its restarted process placed the dig where the live one did."""
    run_dir = tmp_path / "run"
    rig = VirtualRig("sand", seed=1, digs=0, worker=worker, recorder=Recorder(run_dir, background=False))
    try:
        dig_until(rig, 1)
        restart(rig, run_dir, worker=worker)
        dig_until(rig, 2)
        rig.loop.flush_records()
        rig.loop.recorder.close()
    finally:
        rig.close()
    # the live process's last job (dig 2's) may still be in the worker, which the replay shares: its result belongs to
    # the live run, and the replay's first APPROACH would take it as its own plan (a race on wall time)
    assert worker.settle(60.0), worker.counters
    while worker.poll() is not None:
        pass
    live = read_digs(run_dir).entries
    _, env = config.load_soil("sand")
    start = recorded_start_estimate(run_dir)
    summary = replay(run_dir, start, env, worker=worker)
    assert summary["controller"]["restarts"] == 1 and summary["controller"]["faults"] == 0, summary["controller"]
    assert summary["controller"]["overruns"] == 0 and summary["controller"]["missed_deadlines"] == 0  # on time
    assert summary["digs_found"] == 2 and [d["index"] for d in summary["digs"]] == [1, 2] == [e["index"] for e in live]
    first, second = summary["digs"]
    assert first["soil"] == start.as_dict() and first["theta"] is not None
    assert second["soil"] == first["theta"]  # the restart started from the last estimate, as cmd_run does
    assert second["plan"] == "template" == live[1]["plan"]  # a new process digs its first dig on the start template


def test_a_log_without_the_controllers_frames_is_cut_on_the_period_grid(tmp_path):
    machine_only = tmp_path / "machine.log"
    machine_only.write_text("".join(line + "\n" for line in SAND_LOG.read_text().splitlines() if line.endswith(" R")))
    soil, env = config.load_soil("sand")
    summary = replay(machine_only, soil, env, worker=None)
    assert summary["log"]["cycles_from"] == "grid" and summary["recorded_dig_starts"] == 0
    inputs = [f"{frame_id(name):08X}#" for name in ("HydraulicPressures", "JointAngles", "MachineMotion")]
    fed = sum(1 for line in machine_only.read_text().splitlines() if any(i in line for i in inputs))
    assert summary["log"]["inputs_fed"] == fed and summary["digs_found"] >= 1  # not the authenticators


def test_a_candump_recording_without_direction_flags_replays_as_the_controllers_own_log(tmp_path):
    """``candump -L`` writes no R/T flag: the same traffic with the flags stripped (every frame then reads as
    received) gives the same cycles, the same dig and the same commands, the controller's frames told by their CAN
    identifiers (ControlCommand, ControllerStatus)."""
    stripped = tmp_path / "candump.log"
    stripped.write_text("".join(line.rsplit(" ", 1)[0] + "\n" for line in SAND_LOG.read_text().splitlines()))
    assert not any(line.endswith((" R", " T")) for line in stripped.read_text().splitlines())
    soil, env = config.load_soil("sand")
    own = replay(SAND_LOG, soil, env, worker=None, commands_path=tmp_path / "own.log")
    candump = replay(stripped, soil, env, worker=None, commands_path=tmp_path / "candump-cmds.log")
    assert candump["log"]["cycles_from"] == "recorded" and candump["log"]["cycles"] == own["log"]["cycles"]
    assert candump["digs_found"] == own["digs_found"] == 1 == candump["recorded_dig_starts"]
    assert candump["digs"] == own["digs"] and candump["controller"]["faults"] == 0
    assert (tmp_path / "own.log").read_bytes() == (tmp_path / "candump-cmds.log").read_bytes()


def _cycles_in_real_time(lines: list[str], machine_s: float, controller_s: float, late: dict[int, float],
                         skipped: set[int]) -> list[tuple[list, list]]:
    """The sample run (virtual time: each cycle's machine frames, then its controller frames, all stamped on its
    deadline) as (machine frames, controller frames) per cycle k, rows (time, interface, frame, flag): the machine's
    frames ``machine_s`` after the deadline, the controller's ``controller_s`` after it (``late[k]`` in cycle k), and
    no controller frames in the cycles ``skipped`` (deadlines an overrun skipped).  Each ControllerAuth's freshness is
    the ms its controller frames were sent in, as a live controller's (the replay has no key: the MAC is not checked)."""
    cycles, previous = [([], [])], "R"
    for line in lines:
        stamp, iface, frame, flag = line.split()
        t = float(stamp.strip("()"))
        if flag == "R" and previous == "T":
            cycles.append(([], []))
        previous, k = flag, len(cycles) - 1
        if flag == "R":
            cycles[-1][0].append((t + machine_s, iface, frame, flag))
        elif k not in skipped:
            sent = t + late.get(k, controller_s)
            cycles[-1][1].append((sent, iface, _fresh(frame, sent), flag))
    return cycles


def _fresh(frame: str, sent: float) -> str:
    """``frame`` ("ID#DATA"), a ControllerAuth's with the freshness of ``sent`` (s: its ms, bytes 1-3)."""
    ident, data = frame.split("#")
    if int(ident, 16) != frame_id("ControllerAuth"):
        return frame
    raw = bytearray.fromhex(data)
    raw[1:4] = (int(sent * 1000.0 + 1e-6) & 0xFFFFFF).to_bytes(3, "little")
    return f"{ident}#{raw.hex().upper()}"


def _write_log(path: Path, rows, flags: bool) -> None:
    path.write_text("".join(f"({t:.6f}) {i} {f}" + (f" {d}" if flags else "") + "\n" for t, i, f, d in rows))


def test_a_bus_recording_is_cut_at_each_cycles_deadline_by_the_frames_times(tmp_path):
    """A recording of the bus lists the frames as they arrived.  The sample run as a real-time bus would show it: the
    machine's frames 1 ms after the deadline, so they arrive while the cycle computes and the next cycle reads them
    (sampling at the deadline), though the recording lists them before this cycle's command; every command 3 ms
    after its deadline, but cycle 400's 12 ms (it began late), so deadline 401 passed and was skipped.  Its replay
    (no flags, time order) equals that of the controller's own log of that run, in which the frames a cycle read come
    before its command: each cycle's controller frames, then the machine frames stamped after its deadline."""
    cycles = _cycles_in_real_time(SAND_LOG.read_text().splitlines(), 0.001, 0.003, late={400: 0.012}, skipped={401})
    bus, own = tmp_path / "candump.log", tmp_path / "own.log"
    _write_log(bus, sorted((row for m, c in cycles for row in m + c), key=lambda row: row[0]), flags=False)
    _write_log(own, [row for m, c in cycles for row in c + m], flags=True)
    assert bus.read_text() != SAND_LOG.read_text() and len(bus.read_text().splitlines()) < len(SAND_LOG.read_text().splitlines())
    soil, env = config.load_soil("sand")
    from_bus = replay(bus, soil, env, worker=None, commands_path=tmp_path / "bus-cmds.log")
    from_own = replay(own, soil, env, worker=None, commands_path=tmp_path / "own-cmds.log")
    assert from_bus["log"]["cycles_from"] == from_own["log"]["cycles_from"] == "recorded"
    assert from_bus["log"]["cycles"] == from_own["log"]["cycles"] and from_bus["digs_found"] == 1
    assert from_bus["digs"] == from_own["digs"] and from_bus["controller"] == from_own["controller"]
    assert (tmp_path / "bus-cmds.log").read_bytes() == (tmp_path / "own-cmds.log").read_bytes()


@pytest.mark.parametrize("keys", [True, False], ids=["keys", "no-keys"])
def test_a_command_the_kernel_stamped_after_the_next_deadline_is_still_its_cycles(tmp_path, keys):
    """The kernel stamps a frame when the send reaches it, a little after the controller read its clock (0.2-0.5 ms
    in the HIL guest, 6 ms and more when preempted).  Cycle 400's command went out 9.7 ms after its deadline, in time
    (no overrun: the next cycle runs at the next deadline), but was stamped 0.9 ms later, after that deadline.  A bus
    recording of it replays as the controller's own log (which holds the time it sent): with keys its ControllerAuth
    says when (its freshness, the ms), even when cycle 401 then overran (sent 10.5 ms after its deadline: 402 skipped);
    without keys, cycle 401's command, stamped in that same period, shows the deadline was not skipped (with 401's
    overrun as well, nothing on the bus would tell).  (Taken by its stamp, cycle 400 looks like an overrun that
    skipped deadline 401: hil1, stop 31, lost 16 of 3595 cycles so, and the soil estimates of its first dig differed
    by up to 28x from the live ones.)"""
    auth = {frame_id("ControllerAuth"), frame_id("MachineAuth")}
    late, skipped = ({400: 0.0097, 401: 0.0105}, {402}) if keys else ({400: 0.0097}, set())
    cycles = _cycles_in_real_time(SAND_LOG.read_text().splitlines(), 0.001, 0.003, late=late, skipped=skipped)
    kept = (lambda row: True) if keys else (lambda row: int(row[2].split("#")[0], 16) not in auth)
    bus, own = tmp_path / "candump.log", tmp_path / "own.log"
    stamped = [(t + 0.0009 if k == 400 else t, *rest) for k, (_, c) in enumerate(cycles) for t, *rest in c]
    _write_log(bus, sorted(filter(kept, [row for m, _ in cycles for row in m] + stamped), key=lambda row: row[0]),
               flags=False)
    _write_log(own, filter(kept, [row for m, c in cycles for row in c + m]), flags=True)
    assert any(400 * 0.01 + 0.01 < t < 400 * 0.01 + 0.011 for t, *_ in stamped)  # its stamp: after deadline 401
    soil, env = config.load_soil("sand")
    from_bus = replay(bus, soil, env, worker=None, commands_path=tmp_path / "bus-cmds.log")
    from_own = replay(own, soil, env, worker=None, commands_path=tmp_path / "own-cmds.log")
    assert from_bus["log"]["cycles"] == from_own["log"]["cycles"] and from_bus["controller"] == from_own["controller"]
    assert from_bus["digs"] == from_own["digs"] and from_bus["digs_found"] == 1
    assert (tmp_path / "bus-cmds.log").read_bytes() == (tmp_path / "own-cmds.log").read_bytes()


def test_in_the_controllers_own_log_a_frame_logged_after_a_command_was_read_by_a_later_cycle(tmp_path):
    """The kernel stamps a frame on receipt but may queue it to the socket later (a loaded system: the network
    softirq waits behind the real-time tasks).  The sample run, the machine's frames 1 ms after each deadline; in a
    few cycles the next cycle's frames come 1 ms *before* their deadline yet reached the socket after that cycle's
    command, so its own log holds them after it.  That cycle read them one cycle late, as if they had been stamped
    just after the deadline: the replay of this log equals the replay of that one (independent of the stamp rule),
    and differs from reading them by their stamps (the commands change)."""
    LATE = {600, 601, 900}  # cycles whose machine frames reached the socket only after the next cycle's command
    cycles = _cycles_in_real_time(SAND_LOG.read_text().splitlines(), 0.001, 0.003, late={}, skipped=set())

    def write(path, shift, flags=True):
        """Each cycle's controller frames, then the machine frames read by the next cycle; in LATE those stamped
        ``shift`` from where they were."""
        rows = [row for k, (machine, controller) in enumerate(cycles)
                for row in controller + ([(t + shift, i, f, d) for t, i, f, d in machine] if k in LATE else machine)]
        _write_log(path, rows if flags else sorted(rows, key=lambda row: row[0]), flags=flags)

    late, after = tmp_path / "late.log", tmp_path / "after.log"
    write(late, -0.002)  # 1 ms before their deadline (they were 1 ms after it)
    write(after, -0.001 + 1e-6)  # 1 us after their deadline: the stamp rule alone puts them in the next cycle
    soil, env = config.load_soil("sand")
    from_late = replay(late, soil, env, worker=None, commands_path=tmp_path / "late-cmds.log")
    from_after = replay(after, soil, env, worker=None, commands_path=tmp_path / "after-cmds.log")
    assert from_late["log"]["cycles"] == from_after["log"]["cycles"] and from_late["digs_found"] == 1
    assert (tmp_path / "late-cmds.log").read_bytes() == (tmp_path / "after-cmds.log").read_bytes()
    write(tmp_path / "stamps.log", -0.002, flags=False)  # as a bus recording lists them: the stamps decide
    replay(tmp_path / "stamps.log", soil, env, worker=None, commands_path=tmp_path / "stamps-cmds.log")
    assert (tmp_path / "stamps-cmds.log").read_bytes() != (tmp_path / "late-cmds.log").read_bytes()


def test_with_keys_a_frame_is_read_at_its_authenticators_time_and_never_if_its_cycle_cannot_verify():
    """The sample run (keys): each machine frame's sampling time is its cycle's MachineAuth's (the verifier releases it
    then); with one frame of a cycle gone, that authenticator's MAC covers a frame no one has: the cycle's other
    frames get no time (the verifier drops them, as live)."""
    from wlctl.control.logread import read_log
    from wlctl.control.replay import releases

    frames, _ = read_log([SAND_LOG])
    auth, pressures = frame_id("MachineAuth"), frame_id("HydraulicPressures")
    released = releases(frames)
    k = next(i for i, m in enumerate(frames) if m.arbitration_id == auth and i > 5000)  # a cycle mid-run
    cycle = [m for m in frames[k - 6:k] if m.arbitration_id in {frame_id(n) for n in ("HydraulicPressures",
                                                                                     "JointAngles", "MachineMotion")}]
    cycle = cycle[-3:]  # its three frames, just before its authenticator
    assert {m.arbitration_id for m in cycle} == {frame_id(n) for n in ("HydraulicPressures", "JointAngles",
                                                                       "MachineMotion")}
    assert all(released[id(m)].timestamp == frames[k].timestamp for m in cycle)
    gone = next(m for m in cycle if m.arbitration_id == pressures)
    without = [m for m in frames if m is not gone]
    after = releases(without)
    assert all(id(m) not in after for m in cycle if m is not gone)
    assert len(after) == len(released) - 3  # that cycle's three frames, and nothing else


def test_a_log_whose_recorded_digs_the_replay_cannot_follow_exits_3_with_the_reason(tmp_path, capsys):
    """The recorded controller dug (its ControllerStatus says so) but the replay followed no dig: here the machine's
    JointAngles frames are gone (and the machine's authenticators, which cover them: with them no other frame would
    verify either), so the replayed loop faults on missing inputs.  Exit 3, and the reason on stderr."""
    gone = (f"{frame_id('JointAngles'):08X}#", f"{frame_id('MachineAuth'):08X}#")
    broken = tmp_path / "no-angles.log"
    broken.write_text("".join(line + "\n" for line in SAND_LOG.read_text().splitlines()
                              if not any(ident in line for ident in gone)))
    assert cli.main(["replay", str(broken), "--no-worker", "--soil", "sand", "--json", str(tmp_path / "s.json")]) == 3
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["recorded_dig_starts"] == 1 and summary["digs_found"] == 0
    err = capsys.readouterr().err
    assert "the recorded controller started 1 dig(s), the replay followed none" in err and "fault" in err


def test_unreadable_and_missing_logs_exit_with_a_clear_message(tmp_path, capsys):
    assert cli.main(["replay", str(tmp_path / "nope.log")]) == 2
    assert "no such log file" in capsys.readouterr().err
    junk = tmp_path / "junk.blf"
    junk.write_bytes(b"\x00garbage" * 100)
    assert cli.main(["replay", str(junk), "--no-worker", "--json", str(tmp_path / "s.json"),
                     "--commands", str(tmp_path / "c.log")]) == 3  # nothing could be fed
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["log"]["skipped"] == {"unreadable": 1} and summary["digs_found"] == 0
    assert "junk.blf" in summary["log"]["skipped_detail"][0]


def test_a_third_nodes_frame_with_the_controllers_identifier_is_an_input_of_the_replay_not_a_cycle_mark(tmp_path):
    """In a controller's own log a received ControlCommand came from another node (the live controller faulted
    BUS_INTEGRITY on it): the replay feeds it to the replayed loop in its cycle, which faults the same way, and it does
    not cut a cycle."""
    command = f"{frame_id('ControlCommand'):08X}#"
    lines = SAND_LOG.read_text().splitlines()
    sent = [i for i, line in enumerate(lines) if command in line and line.endswith(" T")]
    k = sent[len(sent) // 2]  # mid-log: in the dig
    forged = lines[:k + 1] + [lines[k][:-2] + " R"] + lines[k + 1:]  # a copy of it, received: another node's
    log = tmp_path / "third-node.log"
    log.write_text("".join(line + "\n" for line in forged))
    soil, env = config.load_soil("sand")
    own = replay(SAND_LOG, soil, env, worker=None)
    attacked = replay(log, soil, env, worker=None)
    assert attacked["log"]["cycles"] == own["log"]["cycles"] and own["controller"]["faults"] == 0
    assert attacked["rejected_frames"]["own_id"] == 1 and attacked["rejected_frames"]["second_sender"] == 1
    assert attacked["controller"]["last_fault"] == "BUS_INTEGRITY"


class StallingBus(DroppingBus):
    """The machine's bus as a loaded kernel delivers it (hil2, ciH2 in stop 31: the network softirq queued frames to
    the controller's socket up to 38 ms after stamping them): the frames sent from a tick of ``stalls`` ({tick: ticks})
    on are held for that many ticks and delivered, oldest first, their stamps kept, before the first frame sent after;
    ``sent`` holds every frame as it was sent (time, identifier, data): the order a bus recording lists them in."""

    def __init__(self, bus, stalls: dict[int, int], period: float):
        super().__init__(bus)
        self.stalls, self.period = stalls, period
        self.held, self.until, self.sent = [], None, []

    def send(self, msg, timeout=None):
        self.sent.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))
        tick = round(msg.timestamp / self.period)
        if self.until is not None and tick >= self.until:
            for held in self.held:
                super().send(held, timeout)
            self.held, self.until = [], None
        if self.until is None and tick in self.stalls:
            self.until = tick + self.stalls[tick]
        if self.until is not None:
            self.held.append(msg)
            return None
        return super().send(msg, timeout)


def _bus_recording(path: Path, machine: list[tuple], controller: list) -> Path:
    """The bus as candump -L lists it (no flags): the machine's frames as sent (time, identifier, data) and the
    controller's (its own log's sent frames), every frame by its stamp, the machine's of a tick before the
    controller's (sent first)."""
    rows = [(t, 0, i, ident, data) for i, (t, ident, data) in enumerate(machine)]
    rows += [(m.timestamp, 1, i, m.arbitration_id, bytes(m.data)) for i, m in enumerate(controller)]
    path.write_text("".join(f"({t:.6f}) can0 {ident:08X}#{data.hex().upper()}\n"
                            for t, _, _, ident, data in sorted(rows, key=lambda row: row[:3])))
    return path


@pytest.mark.parametrize("keys", [True, False], ids=["keys", "no-keys"])
def test_a_bus_recording_with_the_controllers_late_input_reports_replays_what_each_cycle_read(tmp_path, keys):
    """A live run (virtual time, one dig) whose machine frames reach the controller one or two periods late every
    23rd tick from tick 150 on: the cycle that reads them sends InputsLate after its command, naming the first
    (HydraulicPressures, the tick's first frame) with its stamp and counting them (3 frames a tick, 4 with keys;
    decoded here with cantools from the DBC).  A bus recording lists the frames in stamp order, as the kernel stamped
    them, so it cannot show the lateness; with the reports its replay gives every cycle what the live one read: the
    live run's commands, frame for frame, and the replay of the controller's own log (its read order).  Without the
    reports the replay reads the late frames a cycle early and commands differently."""
    import cantools

    from wlctl.canbus import dbc_path
    from wlctl.canbus.messages import LATE_STAMP_MODULUS_S
    from wlctl.control.logread import log_paths, read_log

    run_dir = tmp_path / "run"
    rig = VirtualRig("sand", seed=1, digs=1, recorder=Recorder(run_dir, background=False),
                     key=bytes(range(16)) if keys else None)
    period = rig.loop.settings.period
    stalls = {tick: 1 + (tick // 23) % 2 for tick in range(150, 4000, 23)}
    rig.node.bus = stalling = StallingBus(rig.node.bus, stalls, period)
    try:
        dig_until(rig, 1)
        rig.loop.recorder.close()
    finally:
        rig.close()
    own_frames, _ = read_log(log_paths(run_dir))
    sent = [m for m in own_frames if not m.is_rx]
    db = cantools.database.load_file(str(dbc_path()))
    late = db.get_message_by_name("InputsLate")
    reports = [(m.timestamp, db.decode_message(late.frame_id, m.data, decode_choices=True)) for m in sent
               if m.arbitration_id == late.frame_id]
    command = frame_id("ControlCommand")
    first = next(m.timestamp for m in sent if m.arbitration_id == command)
    assert reports[0] == (first, {"Source": "HydraulicPressures", "Stamp": 0.0, "Count": 0,
                                  "Slot": round(first / period) % 4000})  # the first cycle: its deadline only
    ended = sorted(tick for tick in stalls if round(sent[-1].timestamp / period) > tick + stalls[tick])
    assert len(reports) - 1 == len(ended) > 20
    per_tick = 4 if keys else 3
    for (at, values), tick in zip(reports[1:], ended):
        assert round(at / period) == tick + stalls[tick] == values["Slot"] + 4000 * (round(at / period) // 4000)
        assert values["Source"] == "HydraulicPressures" and values["Count"] == per_tick * stalls[tick]
        assert values["Stamp"] == pytest.approx((tick * period) % LATE_STAMP_MODULUS_S, abs=1e-5)
    assert rig.loop.io.counters["late_reports"] == len(reports)
    assert rig.loop.io.counters["inputs_late"] == sum(v["Count"] for _, v in reports)

    soil, env = config.load_soil("sand")
    from_own = replay(run_dir, soil, env, worker=None, commands_path=tmp_path / "own-cmds.log")
    from_bus = replay(_bus_recording(tmp_path / "candump.log", stalling.sent, sent), soil, env, worker=None,
                      commands_path=tmp_path / "bus-cmds.log")
    assert from_bus["log"]["late_reports"] == {"used": len(reports), "unmatched": 0, "inconsistent": 0}
    assert from_bus["digs_found"] == from_own["digs_found"] == 1 and from_bus["digs"] == from_own["digs"]
    assert from_bus["controller"]["faults"] == 0
    live = [bytes(m.data) for m in sent if m.arbitration_id == command]
    replayed, _ = read_log([tmp_path / "bus-cmds.log"])
    assert [bytes(m.data) for m in replayed if m.arbitration_id == command] == live
    assert (tmp_path / "bus-cmds.log").read_bytes() == (tmp_path / "own-cmds.log").read_bytes()
    without = replay(_bus_recording(tmp_path / "no-reports.log", stalling.sent,
                                    [m for m in sent if m.arbitration_id != late.frame_id]),
                     soil, env, worker=None, commands_path=tmp_path / "no-reports-cmds.log")
    assert without["log"]["late_reports"] == {"used": 0, "unmatched": 0, "inconsistent": 0}
    assert (tmp_path / "no-reports-cmds.log").read_bytes() != (tmp_path / "own-cmds.log").read_bytes()


def test_a_first_cycle_that_overran_is_replayed_at_the_deadline_its_report_gives(tmp_path):
    """A controller whose first cycle took 27 ms (virtual time: the clock advanced before its command): its command
    went out after two later deadlines, which were skipped.  Its InputsLate gives its deadline; the replay of the bus
    recording puts the cycle there (taken from the command's time it would be the last deadline before it, 20 ms
    later, and read two more periods of frames) and reproduces the run's commands; without the report it does
    not put it there.  The replay of the controller's own log takes the deadline from it too (ciJ4: the run
    directory's replay of a first cycle that had overran differed from the live estimates by 2.5e-6, the candump's
    not at all)."""
    from wlctl.control.logread import log_paths, read_log
    from wlctl.control.replay import cycle_groups

    run_dir = tmp_path / "run"
    rig = VirtualRig("sand", seed=1, digs=1, recorder=Recorder(run_dir, background=False))
    period = rig.loop.settings.period
    rig.node.bus = tap = StallingBus(rig.node.bus, {}, period)
    write, slow = rig.loop.io.write_command, [0.027]

    def first_slow(cmd, mode, now):
        if slow:
            rig.clock.advance(slow.pop())
            now = rig.clock.now()
        write(cmd, mode, now)

    rig.loop.io.write_command = first_slow
    try:
        rig.step(3)
        due = rig.commands[0][0]  # the first cycle's deadline: the clock when it began
        rig.loop.io.write_command = write
        dig_until(rig, 1)
        rig.loop.recorder.close()
    finally:
        rig.close()
    assert rig.loop.schedule.overruns == 1
    sent = [m for m in read_log(log_paths(run_dir))[0] if not m.is_rx]
    command, late = frame_id("ControlCommand"), frame_id("InputsLate")
    assert next(m.timestamp for m in sent if m.arbitration_id == command) == pytest.approx(due + 0.027)
    with_report = _bus_recording(tmp_path / "candump.log", tap.sent, sent)
    without = _bus_recording(tmp_path / "no-report.log", tap.sent, [m for m in sent if m.arbitration_id != late])
    cycles = {path.name: cycle_groups(read_log([path])[0], period)[0] for path in (with_report, without)}
    assert cycles["candump.log"][0].due == pytest.approx(due, abs=1e-9)
    assert cycles["no-report.log"][0].due == pytest.approx(due + 2 * period, abs=1e-9)
    own, _ = cycle_groups(read_log(log_paths(run_dir))[0], period)  # the controller's own log: the same deadline
    assert own[0].due == pytest.approx(due, abs=1e-9)
    soil, env = config.load_soil("sand")
    summary = replay(with_report, soil, env, worker=None, commands_path=tmp_path / "cmds.log")
    assert summary["digs_found"] == 1 and summary["log"]["late_reports"]["used"] >= 1
    replayed = [bytes(m.data) for m in read_log([tmp_path / "cmds.log"])[0] if m.arbitration_id == command]
    assert replayed == [bytes(m.data) for m in sent if m.arbitration_id == command]
