"""The interpreter set-up of a real-time process, for the time its cycle runs (:func:`realtime_process`).

Both real-time processes use it: the controller (``wlctl run``, :meth:`wlctl.control.loop.ControlLoop.run`) and
the simulated machine ECU (``wlctl sim``, :func:`wlctl.sim.node.main_sim`).

* the thread switch interval is set to ``switch_interval`` (s; Python's default 5 ms; None: left as it is): a
  cycle that wakes while another thread of the process (the controller's recorder writer) holds the GIL waits
  at most that long;
* the start-up heap is frozen out of the garbage collector (``gc.freeze``), so collections during the cycle
  stay short.  A full collection of the unfrozen start-up heap took 12 ms in the controller and 21–23 ms in
  ``wlctl sim`` (0.01 ms after the freeze); in ``wlctl sim`` one such collection inside a tick delayed the
  machine's frames past the controller's 30 ms input timeout;
* SIGINT and SIGTERM call ``on_stop`` and SIGUSR1 calls ``on_rearm`` (the operator's re-arm of the
  controller, ``systemctl kill -s USR1 wlctl``, or the operator's confirmation at the simulated machine;
  None: not handled), when called from the main thread; the handlers must only set a flag.

Everything is restored on exit, whatever ends the cycle.
"""

from __future__ import annotations

import contextlib
import gc
import signal
import sys
import threading


@contextlib.contextmanager
def realtime_process(switch_interval: float | None, on_stop, on_rearm=None):
    previous = {}
    interval = sys.getswitchinterval()
    if switch_interval is not None:
        sys.setswitchinterval(switch_interval)
    gc.collect()
    gc.freeze()
    try:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, on_stop)
            if on_rearm is not None:
                previous[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, on_rearm)
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        sys.setswitchinterval(interval)
        gc.unfreeze()
