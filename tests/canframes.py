"""Frames for the CAN tests: one cycle of the machine's input frames (the values of a loaded dig), and a third
node's forgery of a genuine frame."""

import can

from wlctl.canbus import checksum, load_database


def cycle_frames(enc):
    """HydraulicPressures, JointAngles and MachineMotion as ``enc`` (a wlctl.canbus Encoder) encodes them."""
    return [
        enc.encode("HydraulicPressures", {"LiftHeadPressure": 12.5e6, "LiftRodPressure": 1.2e6,
                                          "TiltHeadPressure": 8.0e6, "TiltRodPressure": 0.4e6}),
        enc.encode("JointAngles", {"BoomAngle": -0.35, "BucketAngle": 0.8, "BoomRate": 0.05, "BucketRate": -0.2}),
        enc.encode("MachineMotion", {"TravelSpeed": 0.6, "TravelDistance": 103.25, "Latched": 0}),
    ]


def forged(msg, step: int, **values):
    """A third node's copy of the genuine frame ``msg``: its alive counter ``step`` counts on, the signal ``values``
    (SI units, e.g. ``BoomAngle=...``) changed, and a valid checksum (the attack of issue 17: CRC and alive counter
    authenticate nothing).  Built with cantools from the DBC, not with wlctl's encoder."""
    spec = load_database().get_message_by_frame_id(msg.arbitration_id)
    decoded = spec.decode(bytes(msg.data), decode_choices=False)
    decoded.update(values)
    decoded["AliveCounter"] = (int(decoded["AliveCounter"]) + step) & 0xF
    data = bytearray(spec.encode(decoded, padding=True))
    if "Checksum" in decoded:
        data[7] = checksum(spec.frame_id, data)
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=True, dlc=8, data=data,
                       timestamp=msg.timestamp + 1e-4 * step)
