"""Shared test support (not a test module): the configs loaded once, and the closed-loop rig of the loop tests.

:class:`Rig` is :class:`wlctl.rig.VirtualRig` on the sand pile with the configs below, the template plan for
its first soil estimate, and the machine's sends behind a :class:`DroppingBus` (fault injection).
"""

import numpy as np

from wlctl import config
from wlctl.control.plans import template_plan
from wlctl.control import rundir
from wlctl.control.loop import ControlLoop
from wlctl.control.recorder import Recorder
from wlctl.control.states import LoopSettings, State
from wlctl.machine import load_loader
from wlctl.planning import settings as planner_settings
from wlctl.rig import VirtualRig
from wlctl.sim.plant import load_settings

MODEL = load_loader()
SIM = load_settings()
SOIL, ENV = config.load_soil("sand")
PLANNER = planner_settings.load()
PLAN = template_plan(SOIL, ENV, PLANNER)
LOOP = LoopSettings()
PERIOD = LOOP.period


class DroppingBus:
    """The node's bus with some outgoing messages dropped (fault injection)."""

    def __init__(self, bus):
        self._bus = bus
        self.drop: set[int] = set()

    def send(self, msg, timeout=None):
        if msg.arbitration_id in self.drop:
            return None
        return self._bus.send(msg, timeout)

    def __getattr__(self, name):
        return getattr(self._bus, name)


class Rig(VirtualRig):
    """The sand rig of the loop tests (module docstring): ``soil`` the first estimate, ``digs`` the run limit, ``key``
    authenticated frames."""

    def __init__(self, seed: int = 1, digs=None, soil=SOIL, digs_before: int = 0, key: bytes | None = None):
        plan = PLAN if soil is SOIL else template_plan(soil, ENV, PLANNER)
        super().__init__("sand", seed, estimate=soil, model=MODEL, sim=SIM, planner_settings=PLANNER, settings=LOOP,
                         plan=plan, digs=digs, digs_before=digs_before, key=key)
        self.dropper = DroppingBus(self.node_bus)
        self.node.bus = self.dropper  # the node sends through it (its receive side keeps the raw bus)


def assert_within_limits(commands):
    """Every command within the loop's limits, and every step within its ramp."""
    cmd = np.array([c for _, c, _ in commands])
    limit = np.array(LOOP.command_limit)
    assert np.all(np.abs(cmd) <= limit + 1e-12)
    step = np.abs(np.diff(np.vstack([np.zeros(3), cmd]), axis=0))
    assert np.all(step <= np.array(LOOP.command_ramp) * PERIOD + 1e-12)


def dig_until(rig, k: int, max_cycles: int = 5000) -> None:
    """Run ``rig`` until its loop has dug ``k`` digs and is back in IDLE."""
    rig.loop.digs_wanted = k
    for _ in range(max_cycles):
        rig.step()
        if rig.loop.dig_count >= k and rig.loop.state == State.IDLE:
            return
    raise AssertionError(f"dig {k} not done: {rig.loop.status()}")


def restart(rig, run_dir, *, resume_map: bool = True, settings: LoopSettings | None = None, worker=None):
    """``wlctl run`` restarted on ``run_dir`` (cli.cmd_run): the first loop stops (its recorder closed); the machine
    runs on alone for 1 s and latches on its command timeout; the operator confirms at the machine, and a new loop
    on the same bus resumes from the run directory: the soil estimate, the dig numbering, and (``resume_map``; else
    the untouched linear pile, a control case) the pile map and the fill factors.  (new loop, its recorder, Resume)."""
    rig.loop.flush_records()
    rig.loop.recorder.close()
    for _ in range(100):
        rig.node.tick()
        rig.clock.advance(0.01)
    assert rig.node.fault == "timeout"
    rig.node.confirm_rearm()
    recorder = Recorder(run_dir, background=False)
    resumed = rundir.resume(run_dir, recorder, ENV.alpha)
    loop = ControlLoop(rig.ctl_bus, resumed.soil or SOIL, ENV, clock=rig.clock, recorder=recorder, digs=0,
                       settings=settings, worker=worker, pile=resumed.pile if resume_map else None,
                       digs_before=resumed.digs_before, fill_factors=resumed.fill_factors if resume_map else ())
    rig.loop = loop
    return loop, recorder, resumed
