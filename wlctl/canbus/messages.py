"""wlctl's CAN messages as the rest of the code uses them: the DBC's message and signal names in one place.

The machine ECU sends HydraulicPressures, JointAngles and MachineMotion; the controller sends
ControlCommand and ControllerStatus, and for logs InputsLate (drivers/wlctl.dbc, drivers/README.md).  Outside
:mod:`wlctl.canbus` nothing names a message or a signal:

* the controller turns one cycle's newest decoded values into :class:`MachineInputs`
  (:func:`machine_inputs`) and its command and status into signal values (:func:`command_values`,
  :func:`status_values`), and a cycle's late frames into InputsLate's (:func:`late_values`; a replay reads them
  back with :func:`late_of`);
* the machine's side measures :data:`CHANNELS` (:mod:`wlctl.sim.sensors`) and reads a command with
  :func:`command_of`.

SI units throughout (m, m/s, rad, rad/s, Pa).
"""

from __future__ import annotations

from dataclasses import dataclass

from .codec import frame_id, load_database

PRESSURES = "HydraulicPressures"
JOINTS = "JointAngles"
MOTION = "MachineMotion"
COMMAND = "ControlCommand"
STATUS = "ControllerStatus"
LATE = "InputsLate"
#: InputsLate's Source values: the machine's messages a controller reads, in the DBC's order.
LATE_SOURCES = (PRESSURES, JOINTS, MOTION, "MachineAuth")
#: {identifier: message} of those frames.
LATE_IDS = {frame_id(name): name for name in LATE_SOURCES}
#: HydraulicPressures: lift head, lift rod, tilt head, tilt rod (Pa).
PRESSURE_SIGNALS = ("LiftHeadPressure", "LiftRodPressure", "TiltHeadPressure", "TiltRodPressure")
#: (message, value, rate) of each machine joint: travel (m, m/s), boom θ1, bucket θ2 (rad, rad/s).
JOINT_SIGNALS = ((MOTION, "TravelDistance", "TravelSpeed"), (JOINTS, "BoomAngle", "BoomRate"),
                 (JOINTS, "BucketAngle", "BucketRate"))
#: The machine's measured channels, (message, signal), in the order the simulated sensors draw them: the four
#: pressures, θ1, θ2, θ̇1, θ̇2, travel distance and speed.
CHANNELS: tuple[tuple[str, str], ...] = (
    *((PRESSURES, s) for s in PRESSURE_SIGNALS),
    (JOINTS, "BoomAngle"), (JOINTS, "BucketAngle"), (JOINTS, "BoomRate"), (JOINTS, "BucketRate"),
    (MOTION, "TravelDistance"), (MOTION, "TravelSpeed"),
)
#: MachineMotion's report of the machine's command latch: 0 Armed, 1 Latched (a stop holds until a confirmed Rearm).
LATCH_SIGNAL = "Latched"
#: ControlCommand Mode values → names (the DBC's value table: Off, Manual, Auto, Rearm).
MODES: dict[int, str] = {int(value): str(name) for value, name in
                         load_database().get_message_by_name(COMMAND).get_signal_by_name("Mode").choices.items()}


@dataclass(frozen=True)
class MachineInputs:
    """One cycle's newest machine values: per joint (travel, boom, bucket) its (value, rate), and the four
    pressures; None where no frame of that message arrived in the cycle."""

    joints: tuple[tuple[float, float] | None, tuple[float, float] | None, tuple[float, float] | None]
    pressures: tuple[float, float, float, float] | None
    latched: bool | None = None  # the machine's command latch as MachineMotion reported it; None: no such frame


def machine_inputs(latest: dict[str, dict[str, float]]) -> MachineInputs:
    """:class:`MachineInputs` from the newest decoded values per message name of one cycle."""
    joints = tuple((latest[m][v], latest[m][r]) if m in latest else None for m, v, r in JOINT_SIGNALS)
    values = latest.get(PRESSURES)
    latched = latest.get(MOTION, {}).get(LATCH_SIGNAL)  # a decoded MachineMotion has it; the sensors' values do not
    return MachineInputs(joints, tuple(values[s] for s in PRESSURE_SIGNALS) if values is not None else None,
                         bool(latched) if latched is not None else None)


def command_values(rates, mode: str) -> dict:
    """ControlCommand's signals for joint-rate commands (travel m/s, boom rad/s, bucket rad/s) and a Mode name."""
    return {"TravelSpeedCmd": rates[0], "BoomRateCmd": rates[1], "BucketRateCmd": rates[2], "Mode": mode}


def command_of(values: dict) -> tuple[tuple[float, float, float], str]:
    """(joint rates, Mode name) of a decoded ControlCommand; an unknown Mode value reads as Off."""
    rates = (values["TravelSpeedCmd"], values["BoomRateCmd"], values["BucketRateCmd"])
    return rates, MODES.get(int(values["Mode"]), "Off")


def status_state(values: dict) -> int:
    """The State code of a decoded ControllerStatus."""
    return int(values["State"])


def status_values(state: int, cycle_time_max: float, fault: int, digs: int, overruns: int) -> dict:
    """ControllerStatus's signals: state and fault codes, the longest cycle (s), the dig and overrun counts."""
    return {"State": state, "CycleTimeMax": cycle_time_max, "FaultCode": fault, "DigCount": digs,
            "OverrunCount": overruns}


_STAMP, _COUNT, _SLOT = (load_database().get_message_by_name(LATE).get_signal_by_name(name)
                         for name in ("Stamp", "Count", "Slot"))
#: InputsLate.Stamp: a frame's timestamp modulo LATE_STAMP_MODULUS_S, rounded to LATE_STAMP_STEP_S (the DBC's).
LATE_STAMP_STEP_S = float(_STAMP.scale)
LATE_STAMP_CODES = round(_STAMP.maximum / _STAMP.scale) + 1
LATE_STAMP_MODULUS_S = LATE_STAMP_CODES * LATE_STAMP_STEP_S
#: InputsLate.Count's largest value (it saturates there).
LATE_COUNT_MAX = int(_COUNT.maximum)
#: InputsLate.Slot is a deadline in loop periods modulo this.
LATE_SLOTS = int(_SLOT.maximum) + 1


def late_stamp_code(stamp: float) -> int:
    """The InputsLate.Stamp code (raw value) of a frame timestamp ``stamp`` (s): round(stamp / step) mod codes."""
    return round(stamp / LATE_STAMP_STEP_S) % LATE_STAMP_CODES


def late_values(slot: int, count: int = 0, source: str | None = None, stamp: float = 0.0) -> dict:
    """InputsLate's signals: the cycle's deadline in periods (``slot``, taken modulo the DBC's range), how many late
    frames the cycle read (saturated at the DBC's maximum), and the message (one of :data:`LATE_SOURCES`) and
    timestamp (s) of the first; with none (``count`` 0) Source and Stamp are 0."""
    return {"Slot": slot % LATE_SLOTS, "Count": min(count, LATE_COUNT_MAX),
            "Source": LATE_SOURCES.index(source) if count else 0,
            "Stamp": late_stamp_code(stamp) * LATE_STAMP_STEP_S if count else 0.0}


def late_of(values: dict) -> tuple[int, int, str, int]:
    """(Slot, Count, message name of the first late frame, its Stamp code) of a decoded InputsLate."""
    return (int(values["Slot"]), int(values["Count"]), LATE_SOURCES[int(values["Source"])],
            round(values["Stamp"] / LATE_STAMP_STEP_S))
