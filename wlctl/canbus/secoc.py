"""Authenticated frames: a truncated AES-CMAC and a freshness value per sender and cycle, in the spirit of AUTOSAR SecOC.

Every byte of our 8-byte classic CAN frames already carries a signal, so the authenticator travels in a frame of its
own, once per sender and cycle: SecOC's *secured PDU collection* (authentic PDUs, then one cryptographic PDU that
covers them).  drivers/README.md ("Authenticated frames") has the scheme in prose and its bus load.

* ``MachineAuth`` follows the machine's HydraulicPressures, JointAngles and MachineMotion; ``ControllerAuth`` follows
  the controller's ControlCommand (and its ControllerStatus in the cycles it sends one).
* Its signals: ``Covered`` (byte 0; bit i: the i-th message of the sender, in the order of :data:`SENDERS`, was sent
  in this cycle), ``Freshness`` (bytes 1–3: the low 24 bits of the freshness value) and ``Mac`` (bytes 4–7: the first
  32 bits of the AES-128-CMAC, ``cryptography``'s).
* **Freshness value** FV: the sender's clock in whole milliseconds (the wall clock; in virtual time the clock the run
  shares), strictly increasing per sender.  The receiver rebuilds the full value as the one with those low 24 bits
  nearest its own clock, and accepts it only if it is later than the last one it accepted from that sender and
  within :data:`FRESHNESS_WINDOW_S` of its own clock (the two clocks must agree to that: NTP, PTP, or one host).  A
  recorded frame played back later is stale; a frame forged without the key fails the MAC.
* **MAC input**: the authenticator's identifier (4 bytes, big-endian), Covered (1 byte), FV (6 bytes, big-endian),
  then per covered message, in order, its identifier (4 bytes, big-endian) and its 8 data bytes.

:class:`Verifier` holds each covered frame until its sender's authenticator arrives.  Then it tries the held
candidates (at most :data:`MAX_CANDIDATES` per message, newest first) until a set's MAC matches: that set is released
in the order received, the other candidates are dropped (``unverified``); no match drops them all (``mac_failed``).
A third node interleaving forged frames with the sender's therefore cannot keep the genuine ones out, and every frame
it forged is counted.  :class:`AuthenticatedRx` puts a verifier in front of a bus's ``recv``; :class:`Signer` builds
each cycle's authenticator.  Keys: :func:`load_key` (a file only its owner can read), :func:`write_key`.
"""

from __future__ import annotations

import hmac
import itertools
import os
import stat
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import can
from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

from .codec import INPUT_MESSAGES, OUTPUT_MESSAGES, frame_id

#: Sender → (its authenticator message, the messages it covers in bit order).
SENDERS: dict[str, tuple[str, tuple[str, ...]]] = {
    "machine": ("MachineAuth", INPUT_MESSAGES),
    "controller": ("ControllerAuth", OUTPUT_MESSAGES),
}
KEY_BYTES = 16  # AES-128
MAC_BYTES = 4  # 32 bits of the CMAC (SecOC profiles on classic CAN send 24–32)
FRESHNESS_BITS = 24
FRESHNESS_WINDOW_S = 1.0  # s, |FV − receiver's clock| accepted (clock agreement and bus latency)
MAX_CANDIDATES = 4  # frames per covered message held for one authenticator (at most 4^3 = 64 CMACs, about 1 ms
#                      at the ~15 us one costs here, in a cycle flooded with forgeries: bounded)
#: Counters of a :class:`Verifier`.
COUNTERS = ("verified", "mac_failed", "freshness_failed", "unverified", "stale_frames", "auth_malformed")


class KeyFileError(ValueError):
    """A key file that cannot be used (the message names the file and why)."""


def load_key(path: str | Path) -> bytes:
    """The 16-byte AES key in ``path``: 32 hexadecimal digits (white space around them ignored), in a regular file
    owned by this process's user or by root, that others cannot read or write and its group cannot write (mode 0600
    or 0400; 0440 for a root-owned file of the service's group; systemd's ``LoadCredential=`` gives such a file in
    ``$CREDENTIALS_DIRECTORY``).  Raises :class:`KeyFileError`."""
    path = Path(path)
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            raise KeyFileError(f"{path}: not a regular file")
        if info.st_uid not in (os.geteuid(), 0):
            raise KeyFileError(f"{path}: owned by uid {info.st_uid}, not by this process's user ({os.geteuid()}) or root")
        if info.st_mode & 0o027:
            raise KeyFileError(f"{path}: mode {stat.S_IMODE(info.st_mode):04o} lets others use it or its group write "
                               f"it; chmod 600 {path}")
        text = path.read_text(encoding="ascii").strip()
    except OSError as exc:
        raise KeyFileError(f"{path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise KeyFileError(f"{path}: not {2 * KEY_BYTES} hexadecimal digits") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise KeyFileError(f"{path}: not {2 * KEY_BYTES} hexadecimal digits (an AES-128 key)")
    return key


def write_key(path: str | Path) -> None:
    """A new random key (``os.urandom``) in ``path``, created with mode 0600; an existing file is never overwritten
    (:class:`FileExistsError`)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(os.urandom(KEY_BYTES).hex() + "\n")


def _mac(key: bytes, auth_id: int, covered: int, fv: int, frames) -> bytes:
    """The truncated CMAC of one cycle (module docstring): ``frames`` are (identifier, 8 data bytes) in bit order."""
    c = cmac.CMAC(algorithms.AES(key))
    c.update(auth_id.to_bytes(4, "big") + bytes((covered,)) + fv.to_bytes(6, "big"))
    for arbitration_id, data in frames:
        c.update(arbitration_id.to_bytes(4, "big") + bytes(data))
    return c.finalize()[:MAC_BYTES]


def _auth_frame(auth_id: int, covered: int, fv: int, mac: bytes) -> can.Message:
    data = bytes((covered,)) + (fv & ((1 << FRESHNESS_BITS) - 1)).to_bytes(3, "little") + mac
    return can.Message(arbitration_id=auth_id, is_extended_id=True, dlc=8, data=data)


@dataclass(frozen=True)
class _Sender:
    auth_id: int
    ids: tuple[int, ...]  # the covered messages' identifiers, bit order

    @classmethod
    def named(cls, sender: str) -> _Sender:
        if sender not in SENDERS:
            raise ValueError(f"unknown sender {sender!r}; known: {', '.join(SENDERS)}")
        auth, covered = SENDERS[sender]
        return cls(frame_id(auth), tuple(frame_id(name) for name in covered))


class Signer:
    """The authenticator of one sender's cycles: :meth:`add` each frame it sent, :meth:`seal` once per cycle."""

    def __init__(self, key: bytes, sender: str):
        self.key = key
        self.sender = _Sender.named(sender)
        self._sent: dict[int, bytes] = {}
        self._last_fv = -1

    def add(self, msg: can.Message) -> None:
        """A frame this sender put on the bus in the current cycle (other identifiers are ignored)."""
        if msg.arbitration_id in self.sender.ids:
            self._sent[msg.arbitration_id] = bytes(msg.data)

    def seal(self, now_s: float) -> can.Message | None:
        """The authenticator of the frames added since the last seal, at freshness ``now_s`` (s on the sender's clock,
        module docstring); None if none was added."""
        if not self._sent:
            return None
        fv = max(int(now_s * 1000.0), self._last_fv + 1)  # strictly increasing, whatever the clock does
        self._last_fv = fv
        covered, frames = 0, []
        for bit, arbitration_id in enumerate(self.sender.ids):
            if arbitration_id in self._sent:
                covered |= 1 << bit
                frames.append((arbitration_id, self._sent[arbitration_id]))
        self._sent.clear()
        msg = _auth_frame(self.sender.auth_id, covered, fv, _mac(self.key, self.sender.auth_id, covered, fv, frames))
        msg.timestamp = now_s
        return msg


class Verifier:
    """Holds one sender's frames until its authenticator proves them (module docstring).

    :meth:`offer` takes every received frame with the receiver's clock (s, the scale of the sender's freshness) and
    returns the frames to pass on: the verified ones when their authenticator arrives, and at once any frame that is
    neither covered nor the authenticator (a malformed frame of a covered message, not 8 bytes, too: the decoder
    rejects it for what it is).  ``on_dropped(msg)`` is called for every covered frame dropped for its MAC (a
    second sender's, or one that lost its authenticator); frames of a stale authenticator (a replay, or a receiver
    that stalled longer than the window and reads its backlog) are dropped and counted (``stale_frames``) without
    it.  ``counters`` (:data:`COUNTERS`) counts cycles verified, authenticators whose MAC or freshness failed,
    frames dropped, and authenticators that are not 8 bytes.
    """

    def __init__(self, key: bytes, sender: str, on_dropped=None, window_s: float = FRESHNESS_WINDOW_S):
        self.key = key
        self.sender = _Sender.named(sender)
        self.window_ms = 1000.0 * window_s
        self.on_dropped = on_dropped
        self.counters = dict.fromkeys(COUNTERS, 0)
        self._held: dict[int, deque[can.Message]] = {i: deque() for i in self.sender.ids}
        self._last_fv: int | None = None

    def offer(self, msg: can.Message, now_s: float) -> list[can.Message]:
        held = self._held.get(msg.arbitration_id)
        if held is not None and msg.is_extended_id and not (msg.is_error_frame or msg.is_remote_frame) \
                and msg.dlc == 8 and len(msg.data or b"") == 8:
            if len(held) == MAX_CANDIDATES:
                self._drop([held.popleft()])
            held.append(msg)
            return []
        if msg.arbitration_id == self.sender.auth_id and msg.is_extended_id:
            return self._authenticate(msg, now_s)
        return [msg]

    def _authenticate(self, auth: can.Message, now_s: float) -> list[can.Message]:
        data = bytes(auth.data or b"")
        covered = data[0] if data else 0
        if len(data) != 8 or covered == 0 or covered >> len(self.sender.ids):
            self.counters["auth_malformed"] += 1
            return []
        low, mac = int.from_bytes(data[1:4], "little"), data[4:]
        bits = [bit for bit in range(len(self.sender.ids)) if covered >> bit & 1]
        fv = _nearest(low, now_s * 1000.0)
        candidates = [list(reversed(self._held[self.sender.ids[bit]])) for bit in bits]  # newest first
        for bit in bits:
            self._held[self.sender.ids[bit]].clear()
        everything = [m for c in candidates for m in c]
        if abs(fv - now_s * 1000.0) > self.window_ms or (self._last_fv is not None and fv <= self._last_fv):
            self.counters["freshness_failed"] += 1
            self.counters["stale_frames"] += len(everything)  # dropped, but no evidence: a receiver stalled > 1 s
            return []                                          # sees its backlog so (its input watchdog acts)
        for chosen in itertools.product(*candidates):
            frames = [(self.sender.ids[bit], m.data) for bit, m in zip(bits, chosen)]
            if hmac.compare_digest(_mac(self.key, self.sender.auth_id, covered, fv, frames), mac):  # constant time
                self._last_fv = fv
                self.counters["verified"] += 1
                self._drop([m for m in everything if not any(m is c for c in chosen)])
                return sorted(chosen, key=lambda m: m.timestamp)
        self.counters["mac_failed"] += 1
        self._drop(everything)
        return []

    def _drop(self, frames: list[can.Message]) -> None:
        self.counters["unverified"] += len(frames)
        if self.on_dropped is not None:
            for m in frames:
                self.on_dropped(m)


def sealed_at(auth: can.Message) -> float | None:
    """s on the sender's clock, to the ms below: when the sender sealed the authenticator ``auth`` (its freshness
    value, rebuilt nearest the frame's timestamp: module docstring), or None if it is not 8 bytes.  A recording without
    the key thus still shows when each cycle's frames were sent by the sender's own clock, which its kernel stamps lag
    (a bus recording of the controller: its cycles' deadlines, :func:`wlctl.control.replay._recorded_cycles`)."""
    data = bytes(auth.data or b"")
    if len(data) != 8:
        return None
    return _nearest(int.from_bytes(data[1:4], "little"), auth.timestamp * 1000.0) / 1000.0


def _nearest(low: int, now_ms: float) -> int:
    """The freshness value with the low bits ``low`` nearest ``now_ms``."""
    span = 1 << FRESHNESS_BITS
    base = int(now_ms) - span // 2
    return base + ((low - base) % span)


class Authentication:
    """One node's keys and roles: it signs as ``sender`` and verifies the other sender of :data:`SENDERS` (the
    controller verifies the machine, the machine the controller)."""

    def __init__(self, key: bytes, sender: str, on_dropped=None):
        if len(key) != KEY_BYTES:
            raise ValueError(f"an AES-128 key has {KEY_BYTES} bytes, got {len(key)}")
        self.peer = next(name for name in SENDERS if name != sender)
        self.signer = Signer(key, sender)
        self.verifier = Verifier(key, self.peer, on_dropped)

    @property
    def receives(self) -> tuple[str, ...]:
        """The messages the node must receive to verify its peer: everything the peer covers, and its authenticator."""
        auth, covered = SENDERS[self.peer]
        return (*covered, auth)


class AuthenticatedRx:
    """``recv`` of ``bus`` through a :class:`Verifier`: only frames it passes on come out, and ``recv(timeout)``
    waits at most ``timeout`` for the bus's first frame, then returns ``None`` once the bus is empty (as
    :func:`wlctl.canbus.drain` needs).  ``clock()`` gives the receiver's time on the freshness scale (s)."""

    def __init__(self, bus, verifier: Verifier, clock):
        self.bus, self.verifier, self.clock = bus, verifier, clock
        self._ready: deque[tuple[can.Message, float]] = deque()
        self.released_at: float | None = None  # s, stamp of the frame that let the last one out: its authenticator's

    def recv(self, timeout: float | None = None):
        wait = timeout
        while not self._ready:
            msg = self.bus.recv(wait)
            if msg is None:
                return None
            wait = 0.0
            self._ready.extend((out, msg.timestamp) for out in self.verifier.offer(msg, self.clock()))
        msg, self.released_at = self._ready.popleft()
        return msg

    def __getattr__(self, name: str):
        return getattr(self.bus, name)
