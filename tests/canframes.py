"""One cycle of the machine's input frames (the values of a loaded dig), for the CAN tests."""


def cycle_frames(enc):
    """HydraulicPressures, JointAngles and MachineMotion as ``enc`` (a wlctl.canbus Encoder) encodes them."""
    return [
        enc.encode("HydraulicPressures", {"LiftHeadPressure": 12.5e6, "LiftRodPressure": 1.2e6,
                                          "TiltHeadPressure": 8.0e6, "TiltRodPressure": 0.4e6}),
        enc.encode("JointAngles", {"BoomAngle": -0.35, "BucketAngle": 0.8, "BoomRate": 0.05, "BucketRate": -0.2}),
        enc.encode("MachineMotion", {"TravelSpeed": 0.6, "TravelDistance": 103.25}),
    ]
