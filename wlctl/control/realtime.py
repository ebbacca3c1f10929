"""The interpreter set-up of a real-time control process, for the time its loop runs (:func:`realtime_process`).

* the thread switch interval is set to ``switch_interval`` (s; Python's default 5 ms): a cycle that wakes
  while another thread of the process (the recorder's writer) holds the GIL waits at most that long;
* the start-up heap is frozen out of the garbage collector (``gc.freeze``: a full collection of it took
  12 ms), so collections during the loop stay short;
* SIGINT and SIGTERM call ``on_stop`` and SIGUSR1 calls ``on_rearm`` (the operator's re-arm: ``systemctl
  kill -s USR1 wlctl``), when called from the main thread; both handlers must only set a flag.

Everything is restored on exit, whatever ends the loop.
"""

from __future__ import annotations

import contextlib
import gc
import signal
import sys
import threading


@contextlib.contextmanager
def realtime_process(switch_interval: float, on_stop, on_rearm):
    previous = {}
    interval = sys.getswitchinterval()
    sys.setswitchinterval(switch_interval)
    gc.collect()
    gc.freeze()
    try:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, on_stop)
            previous[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, on_rearm)
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        sys.setswitchinterval(interval)
        gc.unfreeze()
