"""Authenticated frames (wlctl/canbus/secoc.py): the MAC over the documented byte layout, forged and replayed frames
dropped and counted, the genuine frames of a cycle released whatever a third node interleaves, key files."""

import os

import can
import pytest
from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

from canframes import cycle_frames, forged
from wlctl.canbus import Encoder, frame_id
from wlctl.canbus.secoc import (
    FRESHNESS_WINDOW_S,
    MAX_CANDIDATES,
    Authentication,
    KeyFileError,
    Signer,
    Verifier,
    load_key,
    sealed_at,
    write_key,
)

KEY = bytes(range(16))
MACHINE_AUTH = frame_id("MachineAuth")


def _cycle(enc, signer, t):
    frames = cycle_frames(enc)
    for m in frames:
        m.timestamp = t
        signer.add(m)
    return frames, signer.seal(t)


def _offer(verifier, frames, t):
    out = []
    for m in frames:
        out += verifier.offer(m, t)
    return out


def test_the_mac_is_aes_cmac_over_the_documented_bytes():
    """drivers/README.md: identifier (4 bytes, big-endian), Covered, the 48-bit freshness value (6 bytes, big-endian),
    then each covered frame's identifier and data; the first 4 bytes of AES-128-CMAC; Freshness its low 24 bits."""
    enc, signer = Encoder(), Signer(KEY, "machine")
    frames, auth = _cycle(enc, signer, 1234.5678)
    fv = 1234567  # ms
    message = MACHINE_AUTH.to_bytes(4, "big") + bytes((0b111,)) + fv.to_bytes(6, "big")
    message += b"".join(m.arbitration_id.to_bytes(4, "big") + bytes(m.data) for m in frames)
    c = cmac.CMAC(algorithms.AES(KEY))
    c.update(message)
    data = bytes(auth.data)
    assert auth.arbitration_id == MACHINE_AUTH and auth.is_extended_id and auth.dlc == 8
    assert data[0] == 0b111 and int.from_bytes(data[1:4], "little") == fv % (1 << 24) and data[4:] == c.finalize()[:4]


def test_a_cycle_with_its_authenticator_is_released_and_one_without_is_held():
    enc, signer, verifier = Encoder(), Signer(KEY, "machine"), Verifier(KEY, "machine")
    frames, auth = _cycle(enc, signer, 100.0)
    assert _offer(verifier, frames, 100.0) == []  # held until the authenticator
    assert verifier.offer(auth, 100.001) == frames
    frames, _ = _cycle(enc, signer, 100.01)  # its authenticator lost
    assert _offer(verifier, frames, 100.01) == []
    frames2, auth2 = _cycle(enc, signer, 100.02)
    assert _offer(verifier, frames2, 100.02) == [] and verifier.offer(auth2, 100.02) == frames2
    assert verifier.counters["verified"] == 2 and verifier.counters["unverified"] == 3  # the held ones, dropped


def test_forged_frames_interleaved_with_the_genuine_ones_are_dropped_and_the_genuine_released():
    dropped = []
    enc, signer = Encoder(), Signer(KEY, "machine")
    verifier = Verifier(KEY, "machine", on_dropped=dropped.append)
    frames, auth = _cycle(enc, signer, 5.0)
    joints = frames[1]
    forgeries = [forged(joints, 1, BoomAngle=0.5), forged(joints, 2, BoomAngle=0.6)]
    out = _offer(verifier, frames + forgeries, 5.0) + verifier.offer(auth, 5.0)
    assert out == frames and sorted(dropped, key=lambda m: m.timestamp) == forgeries
    assert verifier.counters["verified"] == 1 and verifier.counters["unverified"] == 2


def test_a_forged_authenticator_a_replayed_cycle_and_a_stale_clock_fail():
    dropped = []
    enc, signer, verifier = Encoder(), Signer(KEY, "machine"), Verifier(KEY, "machine", on_dropped=dropped.append)
    frames, auth = _cycle(enc, signer, 7.0)
    bad = can.Message(arbitration_id=MACHINE_AUTH, is_extended_id=True, dlc=8,
                      data=bytes(auth.data[:4]) + bytes(x ^ 0x01 for x in auth.data[4:]))
    assert _offer(verifier, frames, 7.0) == [] and verifier.offer(bad, 7.0) == []
    assert verifier.counters["mac_failed"] == 1
    assert _offer(verifier, frames, 7.0) == [] and verifier.offer(auth, 7.0) == frames  # the genuine one, resent
    assert _offer(verifier, frames, 7.5) == [] and verifier.offer(auth, 7.5) == []  # the same cycle replayed later
    assert verifier.counters["freshness_failed"] == 1 and verifier.counters["stale_frames"] == 3
    assert len(dropped) == 3  # the forged authenticator's frames: evidence; the stale ones are not
    frames, auth = _cycle(enc, signer, 8.0)
    late = 8.0 + FRESHNESS_WINDOW_S + 0.01  # the receiver's clock too far ahead: stale
    assert _offer(verifier, frames, late) == [] and verifier.offer(auth, late) == []
    assert verifier.counters["freshness_failed"] == 2
    other = Verifier(os.urandom(16), "machine")  # another key: nothing passes
    frames, auth = _cycle(enc, signer, 9.0)
    assert _offer(other, frames, 9.0) == [] and other.offer(auth, 9.0) == [] and other.counters["mac_failed"] == 1


def test_the_freshness_value_is_rebuilt_across_the_24_bit_wrap():
    enc, signer, verifier = Encoder(), Signer(KEY, "machine"), Verifier(KEY, "machine")
    t = ((1 << 24) - 3) / 1000.0  # 3 ms before the low 24 bits wrap
    for k in range(6):
        frames, auth = _cycle(enc, signer, t + k * 0.001)
        assert _offer(verifier, frames, t + k * 0.001) == [] and verifier.offer(auth, t + k * 0.001) == frames
    assert verifier.counters["verified"] == 6


@pytest.mark.parametrize("sent", [1798127655.5997, ((1 << 24) + 2.4) / 1000.0], ids=["hil", "past-the-wrap"])
def test_a_recording_tells_when_a_cycle_was_sealed_from_its_authenticator(sent):
    """The ms the sender sealed the cycle in (its clock), from the authenticator alone, stamped later by the kernel
    (0.6 ms here: after the next 10 ms deadline, 1798127655.600 s), and across the 24-bit wrap of the low bits."""
    enc, signer = Encoder(), Signer(KEY, "controller")
    signer.add(enc.encode("ControlCommand", {"TravelSpeedCmd": 0.0, "BoomRateCmd": 0.0, "BucketRateCmd": 0.0,
                                             "Mode": 2}))
    auth = signer.seal(sent)
    auth.timestamp = sent + 0.0006
    assert sealed_at(auth) == pytest.approx(int(sent * 1000) / 1000.0, abs=1e-9)
    assert sealed_at(auth) <= sent < sealed_at(auth) + 0.001
    auth.data = auth.data[:7]
    assert sealed_at(auth) is None


def test_a_flood_of_forgeries_is_bounded_and_counted():
    enc, signer, verifier = Encoder(), Signer(KEY, "machine"), Verifier(KEY, "machine")
    frames, auth = _cycle(enc, signer, 3.0)
    flood = [forged(frames[0], k, LiftHeadPressure=1e6 * k) for k in range(1, 20)]
    assert _offer(verifier, frames + flood, 3.0) == [] and verifier.offer(auth, 3.0) == []  # genuine pushed out
    # the 20 pressure frames (16 pushed out, 4 tried) and the cycle's other two: nothing of it passes
    assert verifier.counters["unverified"] == 22 and verifier.counters["mac_failed"] == 1
    assert len(flood) > MAX_CANDIDATES


def test_the_controller_and_the_machine_verify_each_other_and_a_status_frame_is_covered_when_sent():
    ctl, machine = Authentication(KEY, "controller"), Authentication(KEY, "machine")
    assert ctl.receives == ("HydraulicPressures", "JointAngles", "MachineMotion", "MachineAuth")
    assert machine.receives == ("ControlCommand", "ControllerStatus", "ControllerAuth")
    enc = Encoder()
    command = enc.encode("ControlCommand", {"TravelSpeedCmd": 0.0, "BoomRateCmd": 0.1, "BucketRateCmd": 0.0,
                                            "Mode": "Auto"})
    status = enc.encode("ControllerStatus", {"State": 2, "CycleTimeMax": 0.001, "FaultCode": 0, "DigCount": 1,
                                             "OverrunCount": 0})
    for msg in (command, status):
        ctl.signer.add(msg)
    auth = ctl.signer.seal(20.0)
    assert auth.data[0] == 0b11
    assert machine.verifier.offer(command, 20.0) == [] and machine.verifier.offer(status, 20.0) == []
    assert machine.verifier.offer(auth, 20.0) == [command, status]
    assert ctl.signer.seal(20.01) is None  # nothing sent since


def test_key_files_only_their_owner_can_read(tmp_path):
    path = tmp_path / "can.key"
    write_key(path)
    assert (path.stat().st_mode & 0o777) == 0o600 and len(load_key(path)) == 16
    with pytest.raises(FileExistsError):
        write_key(path)
    for mode in (0o604, 0o620):  # others may read it; its group may write it
        path.chmod(mode)
        with pytest.raises(KeyFileError, match=f"mode {mode:04o}"):
            load_key(path)
    path.chmod(0o400)
    assert load_key(path) == load_key(path)
    short = tmp_path / "short.key"
    short.write_text("00112233\n")
    short.chmod(0o600)
    with pytest.raises(KeyFileError, match="32 hexadecimal digits"):
        load_key(short)
    with pytest.raises(KeyFileError, match="No such file"):
        load_key(tmp_path / "missing.key")
    with pytest.raises(KeyFileError, match="not a regular file"):
        load_key(tmp_path)
