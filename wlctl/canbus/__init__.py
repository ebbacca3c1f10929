"""CAN I/O: the DBC codec (:mod:`.codec`), the python-can bus layer (:mod:`.bus`), its supervision
(:mod:`.supervisor`: bus errors and bus-off counted, the bus closed and re-opened with back-off) and the
authenticated frames (:mod:`.secoc`: a truncated AES-CMAC and a freshness value per sender and cycle).

    from wlctl.canbus import BusConfig, Decoder, Encoder, INPUT_MESSAGES, drain, open_bus, send

    bus = open_bus(BusConfig("socketcan", "can0"), INPUT_MESSAGES)
    decoder, encoder = Decoder(), Encoder()
    for name, values, t in drain(bus, decoder):          # every 10 ms cycle
        ...
    send(bus, encoder.encode("ControlCommand", {"TravelSpeedCmd": 0.5, "BoomRateCmd": 0.0,
                                                 "BucketRateCmd": 0.1, "Mode": "Auto"}))

``open_bus`` gives SocketCAN kernel filters and every other interface (``virtual``, ``udp_multicast``)
a :class:`FilteredBus`, so that ``drain`` reads until the queue is truly empty.  In the control process
the bus is a :class:`BusSupervisor` around that ``open_bus`` call::

    bus = BusSupervisor(lambda: open_bus(BusConfig("socketcan", "can0"), CONTROLLER_RECEIVES),
                        load_supervisor_settings())

(``CONTROLLER_RECEIVES``: the machine's messages and the controller's own, which only another node can have
sent: a second sender.)  Identifiers, layouts, resolutions and the alive-counter and checksum rules: ``drivers/wlctl.dbc``
and ``drivers/README.md``.
"""

from .bus import DRAIN_CAP, BusConfig, FilteredBus, can_filters, drain, open_bus, require_private_network, send
from .codec import (
    CONTROLLER_RECEIVES,
    CONTROLLER_SENDS,
    INPUT_MESSAGES,
    OTHER_COUNTERS,
    OUTPUT_MESSAGES,
    REJECT_REASONS,
    DbcError,
    Decoder,
    Encoder,
    checksum,
    dbc_path,
    frame_id,
    load_database,
)
from .supervisor import BusSupervisor, SupervisorSettings, load_supervisor_settings

__all__ = [
    "CONTROLLER_RECEIVES",
    "CONTROLLER_SENDS",
    "DRAIN_CAP",
    "INPUT_MESSAGES",
    "OTHER_COUNTERS",
    "OUTPUT_MESSAGES",
    "REJECT_REASONS",
    "BusConfig",
    "BusSupervisor",
    "DbcError",
    "Decoder",
    "Encoder",
    "FilteredBus",
    "SupervisorSettings",
    "can_filters",
    "checksum",
    "dbc_path",
    "drain",
    "frame_id",
    "load_database",
    "load_supervisor_settings",
    "open_bus",
    "require_private_network",
    "send",
]
