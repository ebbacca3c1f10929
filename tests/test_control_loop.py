"""The control loop closed on the simulated loader, in virtual time (one VirtualClock, one python-can virtual channel).

Each step: ``node.tick()`` (machine frames out, commands in, plant steps 10 ms), then ``loop.cycle()``
(drain, estimate, state machine, commands out; its schedule advances the clock to the next deadline).
No threads; no worker process here (the dig-to-dig worker path is exercised separately).
"""

import uuid

import numpy as np
import pytest
from rigs import ENV, LOOP, MODEL, PERIOD, PLAN, PLANNER, SIM, SOIL, DroppingBus, Rig, assert_within_limits

from wlctl import config
from wlctl.canbus import INPUT_MESSAGES, BusConfig, Decoder, frame_id, open_bus
from wlctl.control.loop import ControlLoop
from wlctl.control.states import CommandRamp, DigSampler, Fault, State
from wlctl.rig import VIRTUAL_OPTIONS, machine, virtual_channel
from wlctl.sim.plant import SimulatedLoader
from wlctl.timing import VirtualClock


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_loop_rearms_the_machine_and_moves_it_under_auto(rig):
    start = rig.plant.truth.pose
    assert rig.node.fault == "startup"
    rig.step(1)
    assert rig.loop.status()["waiting_for"] == "rearm"  # the machine is told Rearm first (docs/control.md)
    rig.step(4)
    assert [m for _, _, m in rig.commands[:LOOP.rearm_cycles]] == ["Rearm"] * LOOP.rearm_cycles
    assert rig.commands[LOOP.rearm_cycles][2] == "Auto"
    assert rig.node.fault is None and rig.node.counters["rearm"] == 1
    rig.step(150)
    assert rig.loop.state in (State.APPROACH, State.DIG) and rig.node.mode == "Auto"
    assert rig.node.counters["auto_refused"] == 0 and sum(rig.node.stops.values()) == 0
    moved = np.array(rig.plant.truth.pose) - np.array(start)
    assert np.linalg.norm(moved[:2]) > 0.1  # the tip travels towards the plan's start
    st = rig.loop.status()
    assert st["loop"]["cycles"] == 155 and st["loop"]["overruns"] == 0 and st["auth"] is None  # no key
    changes = sum(1 for (_, a), (_, b) in zip(rig.loop.dig.state_log, rig.loop.dig.state_log[1:]) if a != b)
    assert rig.loop.counters["status_sent"] == 16 + changes  # every 100 ms, and in each cycle the state changed
    decoder = Decoder()
    states = [d[1]["State"] for d in map(decoder.decode, rig.status_frames) if d]
    assert states[:2] == [int(State.IDLE), int(State.APPROACH)]  # the change is reported at once
    assert rig.loop.decoder.counters["frames_lost"] == 0


def test_missing_pressures_fault_within_three_periods_and_ramp_to_zero(rig):
    rig.step(5)
    # drive until the commands are substantial (approach)
    assert rig.run_until(lambda: max(abs(v) for v in rig.loop.command) > 0.2, 300)
    rig.dropper.drop.add(frame_id("HydraulicPressures"))
    t_first_missing = rig.clock.now()  # the node's next tick is the first without the frame
    faulted_at = None
    zero_at = None
    for _ in range(200):
        t = rig.clock.now()
        rig.step()
        if faulted_at is None and rig.loop.state == State.FAULT:
            faulted_at = t
        if faulted_at is not None and zero_at is None and rig.loop.command == (0.0, 0.0, 0.0):
            zero_at = t
    assert faulted_at is not None and faulted_at - t_first_missing <= 3 * PERIOD + 0.030 + 1e-9
    assert rig.loop.fault == Fault.PRESSURES_MISSING
    assert zero_at is not None and zero_at - faulted_at <= LOOP.ramp_time + PERIOD + 1e-9
    after = [c for t, c, _ in rig.commands if t >= faulted_at]
    assert all(abs(v) <= abs(w) + 1e-12 for a, b in zip(after, after[1:]) for v, w in zip(b, a))  # never grows
    assert rig.commands[-1][2] == "Off" and rig.commands[-1][1] == (0.0, 0.0, 0.0)
    assert_within_limits(rig.commands)
    # the fault code is on the bus
    status = Decoder()
    seen = [status.decode(m) for m in _status_frames(rig)]
    assert any(d and d[1]["FaultCode"] == int(Fault.PRESSURES_MISSING) and d[1]["State"] == int(State.FAULT) for d in seen)
    # no re-arm while the input is still missing; stays in FAULT
    assert not rig.loop.rearm() and rig.loop.state == State.FAULT
    rig.dropper.drop.clear()
    rig.step(3)
    assert rig.loop.state == State.FAULT  # inputs back, but no operator re-arm yet
    assert rig.node.fault == "mode_off"  # the controller's Off latched the machine's stop
    rig.node.confirm_rearm()  # the operator re-arms: at the machine, and the controller
    assert rig.loop.rearm()
    rig.step(LOOP.rearm_cycles)
    assert [m for _, _, m in rig.commands[-LOOP.rearm_cycles:]] == ["Rearm"] * LOOP.rearm_cycles
    rig.step(20)
    assert rig.loop.state == State.APPROACH and rig.loop.fault == Fault.NONE and rig.node.fault is None


def test_inputs_never_seen_fault_after_the_startup_timeout():
    """No machine on the bus at all: the loop does not idle forever, it faults (both inputs missing)."""
    channel = virtual_channel("alone")
    channel.machine_bus.shutdown()  # nobody there
    bus = channel.controller_bus
    loop = ControlLoop(bus, SOIL, ENV, clock=VirtualClock(), model=MODEL, settings=LOOP, planner_settings=PLANNER, plan=PLAN)
    try:
        for _ in range(LOOP.startup_timeout_cycles - 1):
            loop.cycle()
        assert loop.state == State.IDLE and loop.fault == Fault.NONE
        loop.cycle()
        assert loop.state == State.FAULT and loop.fault == Fault.BOTH_MISSING
        assert loop.command == (0.0, 0.0, 0.0) and loop.mode == "Off" and not loop.rearm()
    finally:
        bus.shutdown()


def test_bus_going_down_faults_the_loop_and_it_recovers_after_reopen_and_rearm(monkeypatch):
    """The controller's bus fails (ENETDOWN on send, as a downed SocketCAN interface): the supervisor closes it,
    the loop keeps cycling, faults on the missing inputs, and once a re-open succeeds an operator re-arms it."""
    import errno

    import can

    from wlctl.canbus import BusSupervisor, SupervisorSettings

    r = Rig()
    real = r.ctl_bus
    opened = {"n": 0, "fail": False}

    def factory():
        opened["n"] += 1
        if opened["n"] == 1:
            return real
        if opened["fail"]:
            raise can.CanOperationError("interface down", error_code=errno.ENETDOWN)
        return open_bus(BusConfig("virtual", r.channel, options=VIRTUAL_OPTIONS), INPUT_MESSAGES)

    sup = BusSupervisor(factory, SupervisorSettings(errors_before_down=3, reopen_backoff=0.5, reopen_backoff_factor=2.0,
                                                    reopen_backoff_max=1.0), clock=r.clock.now)
    r.loop.io.bus = r.ctl_bus = sup
    try:
        assert r.run_until(lambda: r.loop.state == State.APPROACH, 300)

        def down(msg, timeout=None):
            raise can.CanOperationError("Network is down", error_code=errno.ENETDOWN)

        monkeypatch.setattr(real, "send", down)
        opened["fail"] = True
        r.step(20)
        assert not sup.is_up and sup.counters["went_down"] == 1
        assert r.loop.state == State.FAULT and r.loop.counters["tx_failed"] > 0
        r.step(200)  # 2 s: re-open attempts at 0.5 s, then every 1 s, all failing
        assert sup.counters["reopen_failed"] >= 2 and not sup.is_up and r.loop.state == State.FAULT
        opened["fail"] = False
        assert r.run_until(lambda: sup.is_up and r.loop.inputs_ok, 200), sup.status()
        assert r.loop.status()["bus"]["state"] == "up"
        r.step(5)
        r.node.confirm_rearm()  # the operator re-arms: at the machine, and the controller
        assert r.loop.rearm()
        assert r.run_until(lambda: r.loop.state == State.APPROACH and r.node.fault is None, 300), r.loop.status()
        assert_within_limits(r.commands)
    finally:
        r.close()  # shuts the supervisor (and the bus it holds) and the node's bus


def _status_frames(rig):
    """ControllerStatus frames the controller sent (read back off a listener on the same channel)."""
    return rig.status_frames


@pytest.fixture(autouse=True)
def _listen_status(request, monkeypatch):
    """Capture ControllerStatus frames as the loop sends them."""
    import wlctl.control.io as io_mod

    frames = []
    real_send = io_mod.send
    status_id = frame_id("ControllerStatus")

    def spy(bus, msg, timeout=0.0):
        if msg.arbitration_id == status_id:
            frames.append(msg)
        return real_send(bus, msg, timeout)

    monkeypatch.setattr(io_mod, "send", spy)
    if "rig" in request.fixturenames:
        request.getfixturevalue("rig").status_frames = frames
    yield frames


def test_a_full_dig_cycle_records_forces_and_stays_within_limits():
    r = Rig(digs=1)
    try:
        assert r.run_until(lambda: r.loop.state == State.CARRY, 3000), r.loop.status()
        states = [s for _, s in r.loop.dig.state_log]
        assert states[:4] == [State.IDLE, State.APPROACH, State.DIG, State.EXIT]
        assert r.loop.dig_count == 1 and len(r.loop.dig.records) == 1
        rec = r.loop.dig.records[0]
        assert len(rec) > 100 and np.all(rec.d >= 0) and rec.d.max() > 0.1
        assert np.abs(rec.F_T).max() > 2000.0
        # the machine really dug: the plant metered a dig with payload
        assert len(r.plant.digs) >= 1 and r.plant.digs[0].removed_kg > 50
        # W_load is the weight (N) of the soil in the bucket: at the record's end about g = 9.81 m/s² times the
        # payload the plant metered (the controller's estimate, from its map, is within a few per cent of it)
        assert rec.W_load[-1] / 9.81 == pytest.approx(r.plant.digs[-1].payload_kg, rel=0.1)
        assert r.run_until(lambda: r.loop.state == State.IDLE, 3000), r.loop.status()
        assert r.loop.counters["no_worker"] == 1 and r.loop.state == State.IDLE
        r.step(20)
        assert r.loop.state == State.IDLE  # digs=1 reached
        assert_within_limits(r.commands)
        assert r.loop.counters["faults"] == 0 and sum(r.node.stops.values()) == 0
    finally:
        r.close()


def test_the_machine_cuts_the_area_its_plan_sweeps():
    """The first dig (the template plan on the untouched linear pile, x0 = 0) cuts from the plant's truth pile the
    area the plan's own tip path sweeps below that pile, within 5 %: the commands' feedforward (eq. 1 of
    wlctl.motion.streamer) makes up for the joint rates' lags, which the plant has (0.4, 0.12, 0.10 s) and the
    controller estimates (configs/controller.toml).  Without it the tip ran about 3 cm ahead into the face where the
    plan turns up, and the dig cut 27 % more than its plan."""
    r = Rig(digs=1)
    try:
        planned = r.plant.pile.copy().swept_area(PLAN.x_b, PLAN.z_b)
        assert r.run_until(lambda: r.loop.state == State.CARRY, 3000), r.loop.status()
        assert r.loop.dig.pile_x0 == 0.0 and r.loop.dig.pile_z0 == 0.0
        assert r.plant.digs[-1].removed_area_m2 == pytest.approx(planned, rel=0.05)
    finally:
        r.close()


def test_a_bucket_curled_past_its_chord_in_the_soil_still_gives_a_valid_record():
    """Tilt Φ = 1.2 rad > ρ₀ (1.0 rad) with the tip in the soil: ρ = ρ₀ − Φ would leave the FEE's range, so the
    record clips it to RHO_MIN, and the FEE (the prediction error) evaluates the record."""
    from types import SimpleNamespace

    from wlctl.control.dig import prediction_error
    from wlctl.soil.forces import RHO_MIN

    r = Rig(digs=1)
    try:
        loop = r.loop
        loop.dig._sp = SimpleNamespace(position=(0.3, 0.1, 0.0), velocity=(0.0, 0.0, 0.0))
        loop.dig._start_dig(0.0)
        for k, phi in enumerate(np.linspace(0.0, 1.2, 20)):
            est = SimpleNamespace(pose=(0.3 + 0.01 * k, 0.1, float(phi)), tip_rates=(0.1, 0.0, 0.0), F_T=1e4, F_N=5e3,
                                  force_conditioning=0.3)
            loop.dig._track(0.01 * k, est, record=True)
        rec = loop.dig.sampler.record()
        assert rec.rho.min() == RHO_MIN and rec.rho.max() == pytest.approx(PLANNER.bucket.rho0)
        assert all(v is not None and np.isfinite(v) for v in prediction_error(rec, SOIL, ENV).values())
    finally:
        r.close()


def test_a_record_the_fee_cannot_evaluate_is_counted_and_the_dig_goes_on(monkeypatch):
    import wlctl.control.dig as dig_mod

    def bad(record, soil, env):
        raise ValueError("pile slope alpha must lie in [0, pi/2) rad")

    monkeypatch.setattr(dig_mod, "prediction_error", bad)
    r = Rig(digs=1)
    try:
        assert r.run_until(lambda: r.loop.state == State.IDLE and r.loop.dig_count == 1, 5000), r.loop.status()
        assert r.loop.counters["prediction_failed"] == 1 and r.loop.counters["faults"] == 0
        assert r.loop.dig.dig_log[0]["nrmse_F_T"] is None and len(r.loop.dig.records) == 1
    finally:
        r.close()


def test_command_ramp_and_dig_sampler_units():
    ramp = CommandRamp((1.0, 0.4, 1.2), (3.0, 3.0, 8.0), 0.01)
    assert ramp((5.0, -5.0, float("nan"))) == pytest.approx((0.03, -0.03, 0.0))
    for _ in range(100):
        v = ramp((5.0, -5.0, 0.5))
    assert v == pytest.approx((1.0, -0.4, 0.5))
    s = DigSampler(12)
    assert s.record() is None
    for k in range(15):
        s.add(1.0 + k * 0.01, 0.1, 0.2, 1.0, 0.785, 0.0, 100.0, 50.0)
    rec = s.record()
    assert len(rec) == 12 and s.dropped == 3 and rec.t[0] == 0.0


def test_the_worker_identifies_and_plans_from_the_dig_and_the_next_dig_uses_it():
    """The real PlanningWorker (spawned process, wall time) fed by the loop's dig record (virtual time)."""
    import time

    from wlctl.control.worker import PlanningWorker, WorkerConfig

    worker = PlanningWorker(WorkerConfig.for_environment(ENV, timeout_s=30.0, planner=PLANNER))
    worker.start()
    r = Rig(digs=1)
    try:
        assert worker.wait_ready(60.0), worker.last_error
        r.loop.worker = worker
        assert r.run_until(lambda: r.loop.dig_count == 1 and r.loop.state == State.IDLE, 3000), r.loop.status()
        assert worker.counters["submitted"] == 1
        deadline = time.monotonic() + 60.0
        while not r.loop.results and time.monotonic() < deadline:  # the loop keeps cycling (IDLE) meanwhile
            r.step(10)
            time.sleep(0.005)
        assert r.loop.results, worker.counters
        result = r.loop.results[0]
        assert result.job_id == 1 and result.error is None and result.theta is not None
        assert r.loop.dig.plan.source == "template"  # taken only at the next dig start
        r.loop.digs_wanted = 2
        assert r.run_until(lambda: r.loop.state == State.DIG, 1000)
        if result.ok:
            assert r.loop.dig.plan.source == "worker:1" and r.loop.counters["plans_used"] == 1
        else:
            assert r.loop.dig.plan.source == "template" and r.loop.counters["plans_kept"] == 1
        assert r.loop.dig.soil == result.theta
        assert_within_limits(r.commands)
    finally:
        assert worker.stop() == 0
        r.close()


def _run_digs(r, worker, digs: int, wall_timeout: float = 60.0):
    """Dig ``digs`` times (virtual time), waiting in IDLE for the worker after each dig: ``settle`` (the loop does
    not cycle meanwhile), then one cycle takes the result, as the demo does, so the run is the same however long
    the worker takes in wall time (a cycling wait made the number of idle cycles, and so the noise drawn, depend
    on the machine's load)."""
    for k in range(1, digs + 1):
        r.loop.digs_wanted = k
        assert r.run_until(lambda: r.loop.dig_count >= k and r.loop.state == State.IDLE, 5000), r.loop.status()
        assert worker.settle(wall_timeout), worker.counters
        r.step(1)


@pytest.fixture(scope="module")
def worker():
    from wlctl.control.worker import PlanningWorker, WorkerConfig

    from worker_jobs import MISBEHAVING  # the real job, unless a test's options make it misbehave

    w = PlanningWorker(WorkerConfig.for_environment(ENV, timeout_s=30.0, planner=PLANNER, job=MISBEHAVING)).start()
    assert w.wait_ready(60.0), w.last_error
    yield w
    w.stop()


def test_three_dig_closed_loop_moves_the_pile_refills_the_bucket_and_stays_within_limits(worker):
    r = Rig(digs=0)
    r.loop.worker = worker
    try:
        _run_digs(r, worker, 3)
        loop = r.loop
        assert loop.dig_count == 3 and len(loop.dig.dig_log) == 3
        assert loop.counters["faults"] == 0 and sum(r.node.stops.values()) == 0
        assert loop.schedule.overruns == 0
        # the pile map follows the face each dig left: after three digs it is the plant's truth pile to within 2 cm
        # (the map is cut along the estimated tip path, the truth along the real one; 5 mm grid), and every plan after
        # the first is placed into the cut face (x0 > 0.05 m; not monotone: a plan moved up the face, where the
        # map is still the untouched pile, is further in than one pushed in at the floor)
        starts = [(e["pile_x0_m"], e["pile_z0_m"]) for e in loop.dig.dig_log]
        assert starts[0] == (0.0, 0.0) and starts[1][0] > 0.05 and starts[2][0] > 0.05, starts
        xs = np.linspace(-0.5, 2.5, 601)
        assert np.max(np.abs(loop.dig.pile.height(xs) - r.plant.pile.height(xs))) < 0.02
        assert loop.counters["pile_cuts"] == 3
        # the plant's payload of each controller dig (APPROACH to CARRY; the approach may scrape the floor the
        # previous dig left, which the plant meters as a small dig of its own: the bucket at the last one's end)
        windows = [t for t, s in loop.dig.state_log if s in (State.APPROACH, State.CARRY)]
        payload = [[d.payload_kg for d in r.plant.digs if a <= d.t_start < b][-1] for a, b in zip(windows[::2], windows[1::2])]
        assert len(payload) == 3 and min(payload) > 100.0, payload
        # every dig after the first ran on a plan from the worker (or its kept predecessor), for the identified soil
        assert [e["plan"] for e in loop.dig.dig_log][0] == "template"
        assert all(e["plan"].startswith("worker:") for e in loop.dig.dig_log[1:])
        assert loop.dig.dig_log[1]["soil"] == loop.results[0].theta
        assert all(e["nrmse_F_T"] is not None and e["nrmse_F_N"] is not None for e in loop.dig.dig_log)
        assert_within_limits(r.commands)
    finally:
        r.close()


def test_three_dig_soil_estimate_converges_from_a_wrong_prior():
    """Start from a prior three times too stiff (sand config, k_φ × 3) on the sand pile, with a worker of its own
    (no warm start from other tests): dig 3, planned and predicted with the soil identified from dig 2, is
    predicted better than dig 1 was by the prior, and digs 2–3 better by the identified soils than by the prior.

    The force error is the mean of the F_T and F_N nRMSE.  F_T carries the convergence; F_N barely depends
    on θ and is dominated by the FEE's model error against the simulator's truth (best fit ≈ 24 %, docs/simulator.md),
    so it is only required not to get worse by more than 0.05."""
    import dataclasses

    from wlctl.control.dig import prediction_error
    from wlctl.control.worker import PlanningWorker, WorkerConfig

    def error(e):
        return 0.5 * (e["nrmse_F_T"] + e["nrmse_F_N"])

    prior = dataclasses.replace(SOIL, k_phi=3.0 * SOIL.k_phi)
    worker = PlanningWorker(WorkerConfig.for_environment(ENV, timeout_s=60.0, planner=PLANNER)).start()
    r = Rig(digs=0, soil=prior)
    r.loop.worker = worker
    try:
        assert worker.wait_ready(60.0), worker.last_error
        _run_digs(r, worker, 3)
        e1, e3 = r.loop.dig.dig_log[0], r.loop.dig.dig_log[2]
        assert e1["soil"] == prior and e3["soil"] != prior
        assert error(e3) < 0.5 * error(e1) and e3["nrmse_F_T"] < e1["nrmse_F_T"], (e1, e3)
        assert e3["nrmse_F_N"] < e1["nrmse_F_N"] + 0.05, (e1, e3)
        by_prior = [prediction_error(rec, prior, ENV) for rec in r.loop.dig.records[1:]]
        assert all(error(e) < error(p) for e, p in zip(r.loop.dig.dig_log[1:], by_prior)), (r.loop.dig.dig_log[1:], by_prior)
    finally:
        r.close()
        worker.stop()


def test_worker_killed_mid_plan_leaves_the_loop_on_the_previous_plan_and_the_worker_restarts(worker):
    """SIGKILL the (shared) worker while it works on the loop's job: the loop keeps cycling, gets a failed
    result, digs again on its previous plan (counted), and the worker comes back (restarts)."""
    import functools
    import os
    import signal
    import time

    r = Rig(digs=1)
    r.loop.worker = worker
    before = worker.counters
    real_submit = worker.submit
    # the test job sleeps in the worker long enough to kill it mid-job, deterministically
    worker.submit = functools.partial(real_submit, options={"sleep_s": 20})
    try:
        assert worker.ready and not worker.busy
        assert r.run_until(lambda: worker.busy, 5000), r.loop.status()  # dig 1 done, job submitted
        assert r.loop.dig_count == 1 and r.loop._job_dig == 1
        deadline = time.monotonic() + 30.0
        while not worker.job_started and time.monotonic() < deadline:  # the worker has taken the job up
            r.step(5)
            time.sleep(0.002)
        assert worker.job_started, worker.counters
        previous_plan = r.loop.dig.plan
        os.kill(worker.pid, signal.SIGKILL)
        cycles = r.loop.counters["cycles"]
        deadline = time.monotonic() + 10.0
        while not r.loop.results and time.monotonic() < deadline:  # the loop keeps running meanwhile
            r.step(5)
            time.sleep(0.002)
        assert r.loop.results, worker.counters
        result = r.loop.results[-1]
        # the pipe's EOF can arrive before the exit status: the error says "died", the reaped status says how
        assert result.job_id == 1 and result.error is not None and "died" in result.error and not result.ok
        assert r.loop.counters["cycles"] > cycles and r.loop.counters["worker_failed"] == 1
        assert worker.counters["worker_died"] == before["worker_died"] + 1
        # the next dig starts on the previous plan and soil estimate
        r.loop.digs_wanted = 2
        assert r.run_until(lambda: r.loop.state == State.DIG, 2000), r.loop.status()
        assert r.loop.dig.plan is previous_plan and r.loop.dig.plan.source == "template" and r.loop.dig.soil == SOIL
        assert r.loop.counters["plans_kept"] == 1 and r.loop.counters["plans_used"] == 0
        assert r.loop.counters["faults"] == 0 and r.loop.schedule.overruns == 0
        # the worker restarts (after its back-off) and is ready for the next job
        deadline = time.monotonic() + 60.0
        while not worker.ready and time.monotonic() < deadline:
            r.step(5)
            time.sleep(0.01)
        assert worker.ready and worker.counters["restarts"] == before["restarts"] + 1, worker.counters
        assert worker.last_exit is not None and "SIGKILL" in worker.last_exit, worker.last_exit
        assert_within_limits(r.commands)
    finally:
        worker.submit = real_submit
        r.close()


# ---------------------------------------------------------------------------------- real time: ControlLoop.run


class _FakeWorker:
    def __init__(self):
        self.stopped = 0
        self.counters = {}

    def poll(self):
        return None

    def stop(self, timeout=None):
        self.stopped += 1
        return 0


class _FakeRecorder:
    def __init__(self):
        self.frames = 0
        self.rx = 0
        self.closed = 0

    def on_message_received(self, msg):
        self.frames += 1
        self.rx += 1

    def on_message_sent(self, msg, timestamp=None):
        self.frames += 1

    def submit_dig(self, *args):
        pass

    def submit_pile_event(self, event):
        pass

    def close(self, timeout=10.0):
        self.closed += 1


class RealtimeRig:
    """A LoaderNode in a background thread (its own MonotonicClock, run_realtime) and a ControlLoop on one
    virtual channel, plus a listener that records every ControlCommand the loop sends.

    These tests are about run()'s lifecycle (duration, stop, signals, the stale-frame flush), not about faults (their
    reactions are tested in virtual time): the input and command timeouts are set far above any scheduling stall
    a loaded machine gives two threads of one process, so the outcome does not depend on the load."""

    def __init__(self):
        import dataclasses
        import threading

        from wlctl.timing import MonotonicClock

        import can

        self.plant = SimulatedLoader(MODEL, SIM, soil="sand", seed=1)
        channel, self.node_bus, self.ctl_bus = virtual_channel("rt")
        self.listen_bus = can.Bus(interface="virtual", channel=channel, **VIRTUAL_OPTIONS)  # unfiltered: sees every frame
        self.node = machine(self.plant, self.node_bus, MonotonicClock(), SIM)
        self.node.settings = dataclasses.replace(self.node.settings, command_timeout=5.0)
        self.worker, self.recorder = _FakeWorker(), _FakeRecorder()
        tolerant = dataclasses.replace(LOOP, input_timeout_cycles=500, startup_timeout_cycles=1000)
        self.loop = ControlLoop(self.ctl_bus, SOIL, ENV, model=MODEL, settings=tolerant, planner_settings=PLANNER,
                                plan=PLAN, worker=self.worker, recorder=self.recorder)
        self.thread = threading.Thread(target=self.node.run_realtime, name="test-node", daemon=True)

    def start_node(self):
        self.thread.start()

    def stop_when(self, condition, timeout: float = 120.0):
        """A thread that ends the running loop (request_stop) once ``condition()`` holds (or after ``timeout`` s, a
        hang guard: the test then fails on what it expected)."""
        import threading
        import time

        def watch():
            deadline = time.monotonic() + timeout
            while not condition() and time.monotonic() < deadline:
                time.sleep(0.005)
            self.loop.request_stop()

        watcher = threading.Thread(target=watch, name="test-stop-when", daemon=True)
        watcher.start()
        return watcher

    def commands(self):
        """Decoded ControlCommand frames the loop sent, in order."""
        out, command_id = [], frame_id("ControlCommand")
        while (msg := self.listen_bus.recv(0.0)) is not None:
            if msg.arbitration_id != command_id:
                continue
            decoded = Decoder().decode(msg)  # one decoder per frame: the values only, no alive-counter rules
            if decoded is not None:
                out.append(decoded[1])
        return out

    def close(self):
        self.node.request_stop()
        if self.thread.is_alive():
            self.thread.join(2.0)
        for bus in (self.node_bus, self.ctl_bus, self.listen_bus):
            bus.shutdown()


def _assert_clean_stop(rig, result):
    loop = rig.loop
    assert loop.command == (0.0, 0.0, 0.0) and loop.ramp.at_zero
    assert rig.worker.stopped == 1 and rig.recorder.closed == 1
    cmds = rig.commands()
    assert len(cmds) > 10
    last = cmds[-1]
    assert (last["TravelSpeedCmd"], last["BoomRateCmd"], last["BucketRateCmd"]) == (0.0, 0.0, 0.0)
    assert last["Mode"] == 0  # Off
    assert result["counters"]["tx_failed"] == 0
    return cmds


def test_run_in_real_time_honours_its_duration():
    import time

    from wlctl.timing import MonotonicClock

    rig = RealtimeRig()
    try:
        rig.start_node()
        t0 = time.monotonic()
        result = rig.loop.run(MonotonicClock(), duration=0.3)
        assert result["stop_reason"] == "duration" and time.monotonic() - t0 >= 0.3  # (no wall-clock upper bound)
        assert 1 <= result["loop"]["cycles"] <= 30 + LOOP.ramp_time / PERIOD + 3  # missed deadlines are skipped
        _assert_clean_stop(rig, result)
    finally:
        rig.close()


def test_run_in_real_time_stopped_while_moving_ramps_down_to_a_zero_command():
    from wlctl.timing import MonotonicClock

    rig = RealtimeRig()
    try:
        rig.start_node()
        rig.stop_when(lambda: abs(rig.loop.command[0]) > 0.1)  # stop once it drives towards the pile
        result = rig.loop.run(MonotonicClock())
        assert result["stop_reason"] == "requested"
        cmds = _assert_clean_stop(rig, result)
        # the machine latched the clean stop's last command (Mode Off), or timed out if its thread read it no more
        assert rig.node.counters["rearm"] == 1 and rig.node.fault in (None, "timeout", "mode_off")
        assert sum(n for reason, n in rig.node.stops.items() if reason not in ("timeout", "mode_off")) == 0  # none rejected
        assert rig.loop.state in (State.IDLE, State.APPROACH) and rig.loop.counters["faults"] == 0
        assert any(c["Mode"] == 2 for c in cmds)  # it did run in Auto
        values = np.array([[c["TravelSpeedCmd"], c["BoomRateCmd"], c["BucketRateCmd"]] for c in cmds])
        assert np.abs(values[:, 0]).max() > 0.1  # it was moving when it was stopped: the stop ramped down
        step = np.abs(np.diff(values, axis=0))
        assert np.all(step <= np.array(LOOP.command_ramp) * PERIOD + 2e-3)  # (DBC quantisation)
        limit = np.array(LOOP.command_limit)
        assert np.all(np.abs(values) <= limit + 1e-3)
    finally:
        rig.close()


def test_frames_queued_before_the_loop_starts_are_flushed_unrecorded_and_counted():
    import time

    from wlctl.timing import MonotonicClock

    rig = RealtimeRig()
    try:
        rig.start_node()
        deadline = time.monotonic() + 30.0  # the machine sends while the controller starts up: frames queue
        while rig.node.counters["tx_frames"] < 9 and time.monotonic() < deadline:
            time.sleep(0.005)
        queued = rig.node.counters["tx_frames"]
        assert queued >= 9
        result = rig.loop.run(MonotonicClock(), duration=0.2)
        flushed = result["counters"]["stale_flushed"]
        assert flushed >= queued  # every frame sent before run() was discarded, none fed to the first cycle
        assert rig.recorder.rx > 0 and rig.recorder.rx + flushed <= rig.node.counters["tx_frames"]  # not recorded
    finally:
        rig.close()


def test_a_cycle_reads_the_frames_stamped_up_to_its_deadline_and_the_next_cycle_the_later_ones():
    """Input sampling at the deadline (docs/control.md): JointAngles stamped 1.000, 1.004 and 1.012 s are all queued
    when the cycle due at 1.010 s reads; it takes the first two (the newest value is the second's), and the frame
    stamped after its deadline is the next cycle's.  The recorder has all three as drained from the bus (the log
    holds what the process received; a replay cuts it at the deadlines)."""
    from wlctl.canbus import Encoder
    from wlctl.control.io import MachineIO
    from wlctl.control.states import LoopSettings

    class Tap:  # a python-can Listener: the frames as the cycles read them
        def __init__(self):
            self.read = []

        def on_message_received(self, msg):
            self.read.append(msg.timestamp)

    name = f"sampling-{uuid.uuid4()}"
    machine_bus = open_bus(BusConfig("virtual", name, options=VIRTUAL_OPTIONS), ("ControlCommand",))
    controller_bus = open_bus(BusConfig("virtual", name, options=VIRTUAL_OPTIONS), INPUT_MESSAGES)
    enc, tap = Encoder(), Tap()
    io = MachineIO(controller_bus, LoopSettings(), decoder=Decoder(), recorder=tap)
    try:
        for stamp, boom in ((1.000, 0.1), (1.004, 0.2), (1.012, 0.3)):
            msg = enc.encode("JointAngles", {"BoomAngle": boom, "BucketAngle": 0.0, "BoomRate": 0.0, "BucketRate": 0.0})
            msg.timestamp = stamp
            machine_bus.send(msg)
        io.read(until=1.010)
        assert io.latest["JointAngles"]["BoomAngle"] == pytest.approx(0.2) and io.decoder.accepted["JointAngles"] == 2
        assert tap.read == [1.000, 1.004, 1.012]
        io.read(until=1.020)
        assert io.latest["JointAngles"]["BoomAngle"] == pytest.approx(0.3) and tap.read == [1.000, 1.004, 1.012]
        io.read(until=1.030)
        assert "JointAngles" not in io.latest and io.decoder.accepted["JointAngles"] == 3
    finally:
        machine_bus.shutdown()
        controller_bus.shutdown()


def test_a_second_stale_flush_keeps_the_frame_the_first_put_back_if_it_is_not_stale_for_it_either():
    """run() flushes the stale frames twice (a slow first flush moves the start on): the first flush puts back the
    first frame after its instant for the first cycle.  A second flush to an instant still before that frame keeps it
    (before, it read on from the bus and put back the next frame in its place: that frame was lost); one to an
    instant after it drops it as stale too."""
    from wlctl.canbus import Encoder
    from wlctl.control.io import MachineIO
    from wlctl.control.states import LoopSettings

    name = f"flush-{uuid.uuid4()}"
    machine_bus = open_bus(BusConfig("virtual", name, options=VIRTUAL_OPTIONS), ("ControlCommand",))
    enc = Encoder()

    def send(stamp: float, boom: float) -> None:
        msg = enc.encode("JointAngles", {"BoomAngle": boom, "BucketAngle": 0.0, "BoomRate": 0.0, "BucketRate": 0.0})
        msg.timestamp = stamp
        machine_bus.send(msg)

    try:
        for second, kept in ((1.3, 0.2), (2.0, 0.3)):
            controller_bus = open_bus(BusConfig("virtual", name, options=VIRTUAL_OPTIONS), INPUT_MESSAGES)
            io = MachineIO(controller_bus, LoopSettings(), decoder=Decoder())
            for stamp, boom in ((1.0, 0.1), (1.5, 0.2), (2.5, 0.3)):
                send(stamp, boom)
            io.flush_stale(1.2)
            io.flush_stale(second)
            io.read(until=1.6 if kept == 0.2 else 2.6)
            assert io.latest["JointAngles"]["BoomAngle"] == pytest.approx(kept), second
            assert io.counters["stale_flushed"] == (1 if kept == 0.2 else 2)
            controller_bus.shutdown()
    finally:
        machine_bus.shutdown()


def test_a_cycles_late_report_goes_with_its_own_command_or_not_at_all():
    """InputsLate describes the cycle whose command it follows (wlctl replay reads it so).  A process's first cycle
    has one (its deadline); if that cycle's ControlCommand cannot be sent, its report is not sent with the next
    cycle's command either; a cycle that reads a frame stamped before the previous deadline reports it (Count 1)."""
    import can

    from wlctl.canbus import Encoder
    from wlctl.control.io import MachineIO
    from wlctl.control.states import LoopSettings

    class FailingOnce(DroppingBus):  # the controller's bus, whose first send fails
        failed = False

        def send(self, msg, timeout=None):
            if not self.failed:
                self.failed = True
                raise can.CanError("no buffer space")
            return super().send(msg, timeout)

    name = f"late-{uuid.uuid4()}"
    machine_bus = open_bus(BusConfig("virtual", name, options=VIRTUAL_OPTIONS), ("ControlCommand", "InputsLate"))
    controller_bus = open_bus(BusConfig("virtual", name, options=VIRTUAL_OPTIONS), INPUT_MESSAGES)
    enc = Encoder()
    io = MachineIO(FailingOnce(controller_bus), LoopSettings(), decoder=Decoder())

    def joints(stamp: float) -> None:
        msg = enc.encode("JointAngles", {"BoomAngle": 0.1, "BucketAngle": 0.0, "BoomRate": 0.0, "BucketRate": 0.0})
        msg.timestamp = stamp
        machine_bus.send(msg)

    def sent():
        frames = []
        while (msg := machine_bus.recv(0.0)) is not None:
            frames.append(msg.arbitration_id)
        return frames

    try:
        joints(0.995)
        io.read(until=1.00)  # the first cycle: a report is due
        io.write_command((0.0, 0.0, 0.0), "Rearm", 1.00)  # fails: neither goes out
        assert sent() == [] and io.counters["tx_failed"] == 1
        joints(1.005)
        io.read(until=1.01)  # nothing late
        io.write_command((0.0, 0.0, 0.0), "Rearm", 1.01)
        assert sent() == [frame_id("ControlCommand")] and io.counters["late_reports"] == 0
        joints(1.008)  # stamped before deadline 1.01, read only by the cycle due at 1.02
        io.read(until=1.02)
        io.write_command((0.0, 0.0, 0.0), "Rearm", 1.02)
        assert sent() == [frame_id("ControlCommand"), frame_id("InputsLate")] and io.counters["inputs_late"] == 1
    finally:
        machine_bus.shutdown()
        controller_bus.shutdown()


def test_one_cycle_without_an_input_then_two_frames_is_jitter_two_cycles_without_it_are_not():
    """The machine's frames at about the controller's deadline (aliasing, docs/control.md "Input sampling"): a cycle
    whose window holds no frame of a watched input, followed by one holding two, leaves the inputs ok (a re-arm, a
    dig's start); two cycles in a row without one do not."""
    from wlctl.canbus import Encoder
    from wlctl.control.io import MachineIO
    from wlctl.control.states import LoopSettings

    name = f"aliasing-{uuid.uuid4()}"
    machine_bus = open_bus(BusConfig("virtual", name, options=VIRTUAL_OPTIONS), ("ControlCommand",))
    controller_bus = open_bus(BusConfig("virtual", name, options=VIRTUAL_OPTIONS), INPUT_MESSAGES)
    enc = Encoder()
    io = MachineIO(controller_bus, LoopSettings(), decoder=Decoder())

    def tick(stamp: float) -> None:  # the machine's two watched inputs, stamped ``stamp``
        for message, values in (("JointAngles", {"BoomAngle": 0.1, "BucketAngle": 0.0, "BoomRate": 0.0,
                                                 "BucketRate": 0.0}),
                                ("HydraulicPressures", {"LiftHeadPressure": 1e6, "LiftRodPressure": 1e6,
                                                        "TiltHeadPressure": 1e6, "TiltRodPressure": 1e6})):
            msg = enc.encode(message, values)
            msg.timestamp = stamp
            machine_bus.send(msg)

    try:
        tick(0.9999)
        io.read(until=1.000)
        assert io.inputs_ok
        tick(1.0101)  # just after the deadline 1.010: the next cycle's
        io.read(until=1.010)
        assert io.inputs_ok  # one period without: jitter
        tick(1.0199)
        io.read(until=1.020)  # two ticks' frames
        assert io.inputs_ok and io.decoder.accepted["JointAngles"] == 3
        io.read(until=1.030)
        io.read(until=1.040)
        assert not io.inputs_ok  # two periods without: missing
    finally:
        machine_bus.shutdown()
        controller_bus.shutdown()


def test_the_first_cycle_is_due_one_period_after_the_start_up_work_not_before_it():
    """run()'s start-up (stale-frame flush, GC freeze) takes time: the schedule starts after it, so the first cycles
    are on time (virtual clock; the flush of five stale frames takes 0.1 s)."""
    import can

    from wlctl.timing import VirtualClock

    clock = VirtualClock(100.0)

    class SlowStaleBus:
        stale = 5

        def recv(self, timeout=None):
            if self.stale:
                self.stale -= 1
                clock.advance(0.02)
                return can.Message(arbitration_id=0x0CFF1080, is_extended_id=True, data=bytes(8))
            return None

        def send(self, msg, timeout=None):
            return None

    loop = ControlLoop(SlowStaleBus(), SOIL, ENV, clock=clock, model=MODEL, settings=LOOP, planner_settings=PLANNER,
                       plan=PLAN)
    result = loop.run(clock, duration=0.1)
    assert result["counters"]["stale_flushed"] == 5
    assert result["loop"]["overruns"] == 0 and result["loop"]["missed"] == 0 and result["loop"]["cycles"] >= 10


def _loop_handles(rig, signum, handler, timeout: float = 60.0) -> bool:
    """Wait (another thread) until the running loop has cycled 20 times with ``handler`` installed for ``signum``."""
    import signal
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if rig.loop.counters["cycles"] >= 20 and signal.getsignal(signum) == handler:
            return True
        time.sleep(0.005)
    return False


def test_run_stops_cleanly_on_sigterm_and_restores_the_handlers():
    import os
    import signal
    import threading

    from wlctl.timing import MonotonicClock

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signal handlers need the main thread")
    rig = RealtimeRig()
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    sent = threading.Event()

    def terminate():
        if _loop_handles(rig, signal.SIGTERM, rig.loop.request_stop):  # else SIGTERM would end pytest
            os.kill(os.getpid(), signal.SIGTERM)
            sent.set()
        else:
            rig.loop.request_stop()  # the handler never showed up: end the run, the test fails on ``sent``

    timer = threading.Thread(target=terminate, daemon=True)
    try:
        rig.start_node()
        timer.start()
        result = rig.loop.run(MonotonicClock(), duration=600.0)
        assert sent.is_set() and result["stop_reason"] == "SIGTERM"  # stopped by the signal, not the duration
        _assert_clean_stop(rig, result)
        assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before
    finally:
        timer.join(6.0)
        rig.close()


def test_sigusr1_is_the_operators_rearm_and_is_refused_outside_fault():
    import os
    import signal
    import threading
    import time

    from wlctl.timing import MonotonicClock

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signal handlers need the main thread")
    rig = RealtimeRig()
    before = signal.getsignal(signal.SIGUSR1)

    def operator():
        if not _loop_handles(rig, signal.SIGUSR1, rig.loop.request_rearm):
            rig.loop.request_stop()  # the handler never showed up: end the run, the test fails on the counters
            return
        os.kill(os.getpid(), signal.SIGUSR1)  # not in FAULT: refused, counted
        deadline = time.monotonic() + 60.0
        while rig.loop.counters["rearms_refused"] == 0 and time.monotonic() < deadline:
            time.sleep(0.005)  # the loop takes the request in its next cycle
        os.kill(os.getpid(), signal.SIGTERM)

    timer = threading.Thread(target=operator, daemon=True)
    try:
        rig.start_node()
        timer.start()
        result = rig.loop.run(MonotonicClock(), duration=600.0)
        assert result["stop_reason"] == "SIGTERM" and result["state"] != "FAULT"
        assert rig.loop.counters["rearms_refused"] == 1 and rig.loop.counters["rearms"] == 0
        assert signal.getsignal(signal.SIGUSR1) == before
    finally:
        timer.join(6.0)
        rig.close()


def test_wlctl_run_subcommand_runs_for_a_duration_and_exits_zero(capsys):
    import json

    from wlctl import cli

    code = cli.main(["run", "--interface", "virtual", "--channel", f"cli-{uuid.uuid4()}", "--soil", "sand",
                     "--duration", "0.3"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["stop_reason"] == "duration" and summary["loop"]["cycles"] >= 15
    assert summary["state"] == "IDLE" and summary["worker"] is not None  # no machine on the bus: nothing moves
    with pytest.raises(SystemExit) as bad:  # an option out of range is argparse's usage error
        cli.main(["run", "--interface", "virtual", "--channel", "x", "--duration", "-1"])
    assert bad.value.code == cli.EXIT_INPUT and "--duration: must be in (0, 1e+09] s" in capsys.readouterr().err


def test_wlctl_run_takes_the_controller_settings_of_config(tmp_path, monkeypatch, capsys):
    """``wlctl run --config PATH``: the loop runs with that controller.toml's [loop] table (here plan_wait_s)."""
    from wlctl import cli
    from wlctl.config import config_dir

    seen = {}

    def run(self, clock, duration=None):
        seen["plan_wait"] = self.settings.plan_wait
        return {"stop_reason": "duration"}

    monkeypatch.setattr(ControlLoop, "run", run)
    path = tmp_path / "controller.toml"
    path.write_text((config_dir() / "controller.toml").read_text() + "\n[loop]\nplan_wait_s = 123.0\n")
    code = cli.main(["run", "--interface", "virtual", "--channel", f"cli-{uuid.uuid4()}", "--no-worker",
                     "--duration", "0.3", "--config", str(path)])
    assert code == 0 and seen == {"plan_wait": 123.0}, capsys.readouterr().err


def test_wlctl_run_restarted_on_a_run_dir_resumes_its_soil_estimate_and_dig_numbering(tmp_path, capsys, monkeypatch):
    """A service restart: ``wlctl run --run-dir`` on a directory whose digs.jsonl holds digs 1 and 2 starts from the
    last recorded theta, and its next dig is number 3 (never a second dig 1)."""
    import json

    from wlctl import cli
    from wlctl.control import loop as loop_mod

    soil, _ = config.load_soil("dirt")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    lines = [{"index": k, "timestamp": float(k), "csv": None, "theta": soil.replace(n=0.5 + 0.1 * k).as_dict()}
             for k in (1, 2)]
    (run_dir / "digs.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
    started = {}
    real_init = loop_mod.ControlLoop.__init__

    def spy(self, bus, soil, env, **kwargs):
        started.update(soil=soil)
        real_init(self, bus, soil, env, **kwargs)

    monkeypatch.setattr(loop_mod.ControlLoop, "__init__", spy)
    code = cli.main(["run", "--interface", "virtual", "--channel", f"cli-{uuid.uuid4()}", "--soil", "sand",
                     "--run-dir", str(run_dir), "--no-worker", "--duration", "0.2"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["digs"] == 2 and started["soil"].as_dict() == lines[1]["theta"]


def test_a_restarted_loop_numbers_its_first_dig_on_and_counts_nothing_it_did_not_do():
    """digs_before = 2 (a restart): the first dig of this process is dig 3; its approach is not a dig without a new
    plan, and the map of this process is not offset (it has cut nothing yet)."""
    rig = Rig(digs_before=2)
    try:
        assert rig.run_until(lambda: rig.loop.state == State.DIG, 2000), rig.loop.status()
        assert rig.loop.counters["digs_without_new_plan"] == 0 and rig.loop.dig.pile_log == [0.0]
        assert rig.run_until(lambda: rig.loop.dig_count == 3, 3000), rig.loop.status()
        assert [e["index"] for e in rig.loop.dig.dig_log] == [3]
    finally:
        rig.close()


def test_demo_with_a_run_dir_records_everything_and_a_second_run_starts_from_its_soil_estimate(tmp_path, capsys):
    """``wlctl demo --run-dir``: CAN logs (can.LogReader), dig CSVs (wlctl.soil.record.read), digs.jsonl with a
    theta; the next run in the same directory starts from that theta (last_soil_estimate)."""
    import can

    from wlctl import cli
    from wlctl import demo as demo_mod
    from wlctl.control.rundir import can_log_files, last_soil_estimate, read_digs
    from wlctl.soil import record as record_io

    run_dir = tmp_path / "run"
    assert cli.main(["demo", "--digs", "1", "--run-dir", str(run_dir)]) == 0
    files = can_log_files(run_dir)
    assert files and all(f.parent.name == "can" and f.suffix == ".log" for f in files)
    frames = [m for f in files for m in can.LogReader(str(f))]
    assert any(m.is_rx for m in frames) and any(not m.is_rx for m in frames)
    rec = record_io.read(run_dir / "digs" / "dig-0001.csv")
    assert len(rec) > 10
    entries = read_digs(run_dir).entries
    assert [e["index"] for e in entries] == [1] and entries[0]["csv"] == "digs/dig-0001.csv"
    assert entries[0]["payload_kg"] > 0 and entries[0]["nrmse_F_T"] is not None
    assert isinstance(entries[0]["identify_success"], bool)  # the worker's identification's convergence, and why not
    assert (entries[0]["identify_unconverged"] == []) is entries[0]["identify_success"]
    theta = last_soil_estimate(run_dir)
    assert theta is not None and theta.as_dict() == entries[0]["theta"]

    started = []
    real_rig = demo_mod.VirtualRig

    def spy(*args, **kwargs):
        started.append(kwargs.get("estimate"))
        return real_rig(*args, **kwargs)

    demo_mod.VirtualRig = spy
    try:
        out = demo_mod.run(digs=1, run_dir=str(run_dir))
    finally:
        demo_mod.VirtualRig = real_rig
    assert started == [theta] and out["start_estimate"] == "run-dir"
    entries = read_digs(run_dir).entries
    assert len(entries) == 2 and entries[1]["soil"] == theta.as_dict()  # dig 1 of run 2 predicted with run 1's theta
    assert (run_dir / "digs" / "dig-0001-2.csv").exists()  # never overwritten


def test_the_dig_record_leaves_out_the_cycles_whose_tip_force_the_statics_cannot_observe():
    """The same dig (sand, seed 1, no worker: the record does not steer the machine) recorded with
    ``record_min_conditioning`` 0 and 0.3 (a digging pose has |sin∠HEA| 0.1-0.6, so 0.3 cuts a part of every dig):
    the second record holds exactly the rows of the first whose cycle's estimate had ``force_conditioning`` ≥ 0.3
    (logged here row by row), and counts the others as ``unobservable_rows``; with 0 none is left out."""
    from dataclasses import replace

    from wlctl.rig import VirtualRig

    def dig(threshold):
        rig = VirtualRig("sand", seed=1, digs=1, settings=replace(LOOP, record_min_conditioning=threshold))
        now, rows = [], []
        update, add = rig.loop.estimator.update, rig.loop.dig.sampler.add

        def logging_update(inputs, payload=0.0):
            est = update(inputs, payload)
            now[:] = [est.force_conditioning]
            return est

        def logging_add(*row):
            rows.append(now[0])
            add(*row)

        rig.loop.estimator.update, rig.loop.dig.sampler.add = logging_update, logging_add
        try:
            assert rig.run_until(lambda: rig.loop.dig_count == 1, 5000), rig.loop.status()
        finally:
            rig.close()
        return rig.loop.dig.records[0], rig.loop.dig.counters["unobservable_rows"], np.array(rows)

    (full, none_left, conditioning), (part, left, kept_conditioning) = dig(0.0), dig(0.3)
    assert none_left == 0 and 0 < left < len(full) == len(conditioning)
    kept = conditioning >= 0.3
    assert len(part) == kept.sum() == len(full) - left and np.all(kept_conditioning >= 0.3)
    assert np.array_equal(part.F_T, full.F_T[kept]) and np.array_equal(part.d, full.d[kept])
