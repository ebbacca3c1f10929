"""tools/vcan_run.py's choice of the host CPU for the guest (``--cpu auto``): two runs at once get two CPUs.

The rest of the runner is exercised by CI itself (the HIL tests run through it in the UML guest).
"""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

TOOL = Path(__file__).resolve().parents[1] / "tools" / "vcan_run.py"


def _vcan_run():
    spec = importlib.util.spec_from_file_location("vcan_run", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_second_claim_takes_the_next_free_cpu_and_a_third_falls_back_to_the_last(tmp_path):
    vr = _vcan_run()
    assert [vr.claim_cpu([0, 1], tmp_path) for _ in range(3)] == [1, 0, 1]
    for fd in vr._CLAIMED:  # a run ending (here: closing its locks) frees its CPU
        os.close(fd)
    vr._CLAIMED.clear()
    assert vr.claim_cpu([0, 1], tmp_path) == 1


def test_a_cpu_is_held_while_the_claiming_process_lives_and_freed_when_it_dies(tmp_path):
    """Another process (another CI run's runner) holding CPU 1 sends this one to CPU 0; once it is killed, 1 is
    free again (the kernel drops a dead process's flock)."""
    holder = subprocess.Popen(
        [sys.executable, "-c", f"import importlib.util, sys\n"
                               f"spec = importlib.util.spec_from_file_location('vcan_run', {str(TOOL)!r})\n"
                               f"vr = importlib.util.module_from_spec(spec); spec.loader.exec_module(vr)\n"
                               f"from pathlib import Path\n"
                               f"print(vr.claim_cpu([0, 1], Path({str(tmp_path)!r})), flush=True)\n"
                               f"sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "1"  # it holds CPU 1 from here on
        vr = _vcan_run()
        assert vr.claim_cpu([0, 1], tmp_path) == 0
    finally:
        holder.kill()
        holder.wait()
    vr2 = _vcan_run()
    assert vr2.claim_cpu([1], tmp_path) == 1 and len(vr2._CLAIMED) == 1  # claimed, not the fallback
