"""Make the sample CAN logs of tests/data (documented in tests/data/README.md) with the closed-loop demo.

    python tools/make_sample_logs.py [--out tests/data]

Each log is the CAN traffic ``wlctl demo --run-dir`` records (the simulated loader's frames ``R``
and the controller's ``T``, each side's authenticator among them, virtual time from 0 s):

* ``sand-1dig.log``: candump text, soil sand, seed 1, one dig;
* ``gravel-2digs.blf``: Vector BLF (python-can's writer, zlib-compressed), soil gravel, seed 2,
  two digs, converted frame by frame from the candump log with python-can's reader and writer.

The demo is deterministic for a seed, so re-running this reproduces the same frames, except the 4 ``Mac``
bytes of each authenticator: the demo draws its key for each run (tests/data/README.md).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

SAMPLES = (("sand", 1, 1, "sand-1dig.log"), ("gravel", 2, 2, "gravel-2digs.blf"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python tools/make_sample_logs.py", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "tests" / "data"))
    a = ap.parse_args(argv)

    import can

    from wlctl import demo
    from wlctl.control.rundir import can_log_files

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for soil, seed, digs, name in SAMPLES:
        with tempfile.TemporaryDirectory() as run_dir:
            demo.run_once(digs, soil, seed, run_dir=run_dir)
            (log,) = can_log_files(run_dir)
            target = out / name
            if target.suffix == ".log":
                shutil.copyfile(log, target)
            else:
                with can.LogReader(log) as reader, can.Logger(str(target)) as writer:
                    for msg in reader:
                        writer.on_message_received(msg)
        print(f"{target}: {target.stat().st_size} bytes ({soil}, seed {seed}, {digs} dig(s))")
    return 0


if __name__ == "__main__":
    sys.exit(main())
