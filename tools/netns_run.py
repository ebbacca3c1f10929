"""Run a command in a private network namespace: only ``lo``, up, with a route for IPv4 multicast.

    python tools/netns_run.py -- CMD ARGS...
    python tools/netns_run.py -- .venv/bin/python tools/two_process.py --digs 3 --out /tmp/two-process

python-can's ``udp_multicast`` interface carries CAN frames between processes as UDP datagrams to a
multicast group: a bus between ``wlctl sim`` and ``wlctl run`` where the kernel has no CAN.  In the
host's network namespace those datagrams leave on the default interface, so wlctl refuses
``udp_multicast`` unless the process's network namespace has no interface but ``lo``
(:func:`wlctl.canbus.bus.require_private_network`).  This runner makes such a namespace for the
command: ``unshare --net`` (util-linux; as root, else with ``--user --map-root-user``, where the
kernel allows unprivileged user namespaces), then inside it ``ip link set lo up`` and ``ip route
add 239.0.0.0/8 dev lo`` (iproute2; without a route to the group python-can cannot create the bus:
ENODEV).  The command then runs in it (``exec``: same process, signals and exit status), with the
runner's environment and working directory; every process it starts shares the namespace, which
ends with the last of them.  Use a group in 239.0.0.0/8 (administratively scoped), e.g. python-can's
default IPv4 group 239.74.163.2.

Exit status: the command's; 125 if the namespace could not be made (the reason on stderr); 127 if
the command was not found.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

EXIT_RUNNER = 125
EXIT_NOT_FOUND = 127
MULTICAST_ROUTE = "239.0.0.0/8"
INSIDE = "--inside"  # internal: the second stage, already in the new namespace


def _fail(why: str) -> int:
    print(f"netns_run: {why}", file=sys.stderr)
    return EXIT_RUNNER


def _unshare() -> list[str]:
    """The unshare command line: a new network namespace (and, without root, a user namespace to own it)."""
    user = [] if os.geteuid() == 0 else ["--user", "--map-root-user"]
    return [shutil.which("unshare") or "unshare", *user, "--net", "--"]


def outside(cmd: list[str]) -> int:
    """Check that a namespace can be made (so that its failure is 125, not the command's status), then re-run this
    script in one (:func:`inside`)."""
    missing = [tool for tool in ("unshare", "ip") if shutil.which(tool) is None]
    if missing:
        return _fail(f"{' and '.join(missing)} not found (Debian: apt-get install util-linux iproute2)")
    probe = subprocess.run([*_unshare(), "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        return _fail(f"cannot create a network namespace ({probe.stderr.strip() or probe.returncode}); "
                     "needs root, or unprivileged user namespaces")
    os.execv(_unshare()[0], [*_unshare(), sys.executable, os.path.abspath(__file__), INSIDE, "--", *cmd])


def inside(cmd: list[str]) -> int:
    """In the new namespace: ``lo`` up, the multicast route, then ``exec`` the command."""
    for step in (["ip", "link", "set", "lo", "up"], ["ip", "route", "add", MULTICAST_ROUTE, "dev", "lo"]):
        done = subprocess.run(step, capture_output=True, text=True)
        if done.returncode != 0:
            return _fail(f"{' '.join(step)} failed: {done.stderr.strip()}")
    try:
        os.execvp(cmd[0], cmd)
    except OSError as exc:
        print(f"netns_run: {cmd[0]}: {exc}", file=sys.stderr)
        return EXIT_NOT_FOUND if isinstance(exc, FileNotFoundError) else EXIT_RUNNER


def main(argv: list[str]) -> int:
    stage = outside
    if argv[:1] == [INSIDE]:
        stage, argv = inside, argv[1:]
    if argv[:1] == ["--"]:
        argv = argv[1:]
    if not argv:
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        return 2
    return stage(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
