"""Run a command where a real SocketCAN ``vcan0`` exists: in a User-Mode Linux guest, or directly.

    python tools/vcan_run.py [--mem 1G] [--timeout S] [--cwd DIR] [--env NAME=VALUE ...] [--out DIR]
                             [--capture] [--nice N] [--cpu auto|any|N] [--guest] [--keep] -- CMD ARGS...
    python tools/vcan_run.py -- .venv/bin/python -m pytest -m hil -p no:cacheprovider --require-hil -rs

Exit status: the command's; 124 if it ran out of ``--timeout``; 125 if the runner or the guest
failed (the reason on stderr).

Where the host has ``vcan0`` (``ip link show vcan0`` works and an AF_CAN socket opens, e.g. after
``sudo drivers/vcan-setup.sh``) the command runs directly, unless ``--guest``.  Otherwise a
User-Mode Linux guest is booted (Debian: ``apt-get install user-mode-linux``; its kernel is
``linux.uml`` and its modules are under ``/usr/lib/uml/modules/<version>/kernel/``):

* the host's ``/`` is the guest's root through hostfs, **read-only**, at the same paths: the
  project's virtualenv runs unchanged; a tmpfs on ``/dev/shm`` (and ``TMPDIR=/dev/shm``) and the
  results directory are the only writable places.  Give pytest ``-p no:cacheprovider``; Python
  cannot write bytecode (``PYTHONDONTWRITEBYTECODE=1`` is set);
* the guest's init mounts proc, sysfs, devtmpfs, tmpfs on /dev/shm, devpts and /run, insmods
  can, can-raw, can-dev and vcan (the host's ``insmod``, Debian package ``kmod``), brings up
  ``lo`` and ``vcan0`` (``ip``, package ``iproute2``), runs the command in ``--cwd`` (default: the
  current directory) with the runner's environment plus ``--env``, stdin ``/dev/null``, writes
  its exit status (with ``--capture`` also its stdout and stderr) to the results directory
  (``--out``, mounted with hostfs, read-write) and powers off;
* the command's output streams through a pipe and the guest console to the runner's stdout
  (stdout and stderr merged, text lines; the command sees a pipe, not a terminal); the kernel's
  boot messages are shown only if the guest fails.  The command is passed through a file: UML's
  kernel command line splits on spaces;
* one emulated CPU, ``--mem`` of RAM (backed by a file in the host's ``/dev/shm``), no RT
  throttling (``sched_rt_runtime_us = -1``: UML charges the time the host does not run the guest
  to the task that was running, so on a loaded host every SCHED_FIFO task would stop for 50 ms
  each second);
* on the host the guest runs at ``--nice`` (default -10, where permitted), and so does its
  autogroup: ``linux.uml`` calls ``setsid()``, and with CONFIG_SCHED_AUTOGROUP a session competes
  with the host's other sessions as a whole, whatever its processes' nice values;
* on the host the guest's processes are pinned to one CPU (``--cpu``): every guest system call is
  a ptrace round trip between two host processes, 7 µs on one CPU but about 70 µs when they sit on
  two (waking an idle vCPU of a VM), which made Python's imports in the guest five times slower.
  ``--cpu auto`` takes the last CPU that no other guest of this runner holds (an ``flock`` on
  ``/tmp/wlctl-vcan-run/cpuN.lock``, held while the runner lives), else the last: two runs at once
  (two CI runs on one machine) put their guests on different CPUs.  Sharing one, each guest had
  half a CPU and its 100 Hz controller missed its 30 ms input timeout;
* the runner, however it ends (even SIGKILL), takes the guest down with it: a guard process
  between them kills linux.uml's process group when the runner's end of a pipe closes.

UML 6.1 (Debian 12) saves 2696 bytes of a process's XSAVE state, but a host with AMX (Intel
Sapphire Rapids and later) needs the whole ~11 kB buffer in ``PTRACE_SETREGSET``: without help
the guest dies at its first process with ``userspace - ptrace set fp regs failed, errno = 14``.
The runner therefore preloads into ``linux.uml`` a small ``ptrace`` wrapper (C source below, built
with the host's ``cc`` into the work directory) that pads UML's buffer to the host's size and
marks the components UML does not hold (AMX tiles, which no guest process can enable) as being in
their initial state.  Without a C compiler the guest is booted without it, and that failure is
reported with ``apt-get install gcc``.
"""

from __future__ import annotations

import argparse
import fcntl
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

EXIT_TIMEOUT = 124
EXIT_RUNNER = 125
CHANNEL = "vcan0"
UML_MODULES = Path("/usr/lib/uml/modules")
#: The four modules, in load order (UML cannot autoload modules).
MODULES = ("net/can/can.ko", "net/can/can-raw.ko", "drivers/net/can/dev/can-dev.ko", "drivers/net/can/vcan.ko")
#: Mounts the guest's read-only view hides: a results directory or --cwd there would not be the host's.
GUEST_MOUNTS = ("/proc", "/sys", "/dev", "/run")
START = "@@vcan_run: command start@@"
END = "@@vcan_run: command end@@"
FP_FAILURE = "ptrace set fp regs failed"
INSTALL_UML = "apt-get install user-mode-linux"
#: Where ``--cpu auto`` claims a CPU for the guest (module docstring).
CPU_LOCKS = Path(tempfile.gettempdir()) / "wlctl-vcan-run"

XSTATE_SHIM_C = r"""
/* ptrace wrapper preloaded into linux.uml by tools/vcan_run.py (see its docstring). */
#define _GNU_SOURCE
#include <cpuid.h>
#include <dlfcn.h>
#include <stdarg.h>
#include <stdint.h>
#include <string.h>
#include <sys/uio.h>

#define GETREGSET 0x4204
#define SETREGSET 0x4205
#define NT_X86_XSTATE 0x202
#define XSTATE_BV_OFFSET 512

static unsigned char buf[1 << 16] __attribute__((aligned(64)));  /* static: UML's kernel stacks are small */
static size_t full;  /* the host's XSAVE buffer size (standard format) */
static int lock;

long ptrace(int req, ...)
{
    static long (*real)(int, ...);
    va_list ap;
    va_start(ap, req);
    long pid = va_arg(ap, long);
    void *addr = va_arg(ap, void *);
    void *data = va_arg(ap, void *);
    va_end(ap);
    if (!real)
        real = (long (*)(int, ...))dlsym(RTLD_NEXT, "ptrace");
    struct iovec *iov = data;
    if ((req != GETREGSET && req != SETREGSET) || (long)addr != NT_X86_XSTATE || !iov)
        return real(req, pid, addr, data);
    while (__atomic_exchange_n(&lock, 1, __ATOMIC_ACQUIRE))
        ;
    long r;
    struct iovec big = {buf, sizeof buf};
    if (!full && real(GETREGSET, pid, (void *)NT_X86_XSTATE, &big) == 0)
        full = big.iov_len;  /* the kernel shortens iov_len to the regset's size */
    big.iov_len = full;
    if (!full || iov->iov_len >= full) {
        r = real(req, pid, addr, data);
    } else if (req == GETREGSET) {
        r = real(GETREGSET, pid, addr, &big);
        if (r == 0)
            memcpy(iov->iov_base, buf, iov->iov_len);
    } else {  /* SETREGSET: UML's part, the components beyond it in their initial state */
        static size_t held;  /* UML's size, and the components that do not fit in it */
        static uint64_t outside;
        uint64_t bv;
        if (held != iov->iov_len) {  /* once: CPUID is a VM exit under a hypervisor */
            held = iov->iov_len;
            outside = 0;
            for (unsigned i = 2; i < 64; i++) {
                unsigned size, offset, c, d;
                if (__get_cpuid_count(0xd, i, &size, &offset, &c, &d) && size && (size_t)offset + size > held)
                    outside |= 1ull << i;
            }
        }
        memset(buf + held, 0, full - held);
        memcpy(buf, iov->iov_base, held);
        memcpy(&bv, buf + XSTATE_BV_OFFSET, sizeof bv);
        bv &= ~outside;
        memcpy(buf + XSTATE_BV_OFFSET, &bv, sizeof bv);
        r = real(SETREGSET, pid, addr, &big);
    }
    __atomic_store_n(&lock, 0, __ATOMIC_RELEASE);
    return r;
}
"""


#: The guard runs linux.uml (which makes itself a session leader and forks helper processes into its group) and kills
#: that group when the runner is gone or wants the guest stopped (EOF on the pipe argv[1]), even after a SIGKILL.
GUARD = r"""
import os, select, signal, subprocess, sys
alive = int(sys.argv[1])
env = dict(os.environ)
preload = env.pop("VCAN_RUN_PRELOAD", None)
if preload:
    env["LD_PRELOAD"] = preload
nice = env.pop("VCAN_RUN_NICE", "0")
cpu = env.pop("VCAN_RUN_CPU", "")
if cpu:
    os.sched_setaffinity(0, {int(cpu)})  # inherited by linux.uml and its processes
if nice != "0":
    try:
        os.setpriority(os.PRIO_PROCESS, 0, int(nice))  # inherited by linux.uml
    except OSError:
        pass
uml = subprocess.Popen(sys.argv[2:], env=env, stdin=subprocess.DEVNULL)
if nice != "0":  # linux.uml calls setsid(): its own session, so its own autogroup (CONFIG_SCHED_AUTOGROUP), weighted by this
    for _ in range(100):
        try:
            if os.getsid(uml.pid) == uml.pid:
                with open(f"/proc/{uml.pid}/autogroup", "w") as f:
                    f.write(nice)
                break
        except OSError:
            break
        select.select([], [], [], 0.02)
while uml.poll() is None:
    if select.select([alive], [], [], 0.5)[0] and not os.read(alive, 1):
        os.killpg(uml.pid, signal.SIGKILL)
        uml.wait()
        sys.exit(-signal.SIGKILL)
sys.exit(uml.returncode)
"""


class RunnerError(Exception):
    """Something the runner needs is missing or broken: reported on stderr, exit status 125."""


def log(text: str) -> None:
    print(f"vcan_run: {text}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- host vcan0


def host_has_vcan(channel: str = CHANNEL) -> bool:
    """``channel`` exists on the host and AF_CAN raw sockets open: the command can run directly."""
    ip = shutil.which("ip")
    if ip is None or subprocess.run([ip, "link", "show", channel], capture_output=True).returncode != 0:
        return False
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (AttributeError, OSError):
        return False
    return True


def run_direct(cmd: list[str], cwd: str, env: dict[str, str], out: Path | None, capture: bool,
               timeout: float | None) -> int:
    streams = {}
    if capture and out is not None:
        streams = {"stdout": open(out / "stdout", "wb"), "stderr": open(out / "stderr", "wb")}
    try:
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdin=subprocess.DEVNULL, **streams)
    except OSError as exc:
        raise RunnerError(f"cannot run {cmd[0]}: {exc}") from None
    try:
        rc = proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        log(f"timed out after {timeout:g} s")
        rc = EXIT_TIMEOUT
    finally:
        for f in streams.values():
            f.close()
    if out is not None:
        (out / "status").write_text(f"{rc}\n")
        if capture:
            print_captured(out)
    return rc


def print_captured(results: Path) -> None:
    """--capture: the command's stdout and stderr files, onto the runner's."""
    for name, stream in (("stdout", sys.stdout), ("stderr", sys.stderr)):
        path = results / name
        if path.is_file():
            stream.write(path.read_text(errors="replace"))
            stream.flush()


# --------------------------------------------------------------------------- the UML guest


def find_uml(path: str | None) -> tuple[str, Path]:
    """``linux.uml`` and its module tree (``.../kernel``), or a RunnerError saying what to install."""
    uml = path or shutil.which("linux.uml") or ("/usr/bin/linux.uml" if os.access("/usr/bin/linux.uml", os.X_OK) else None)
    if uml is None or not os.access(uml, os.X_OK):
        raise RunnerError(f"no User-Mode Linux kernel (linux.uml) found: {INSTALL_UML}")
    version = subprocess.run([uml, "--version"], capture_output=True, text=True, timeout=30).stdout.strip()
    kernel = UML_MODULES / version / "kernel"
    missing = [m for m in MODULES if not (kernel / m).is_file()]
    if not version or missing:
        raise RunnerError(f"{uml} (version {version or '?'}): CAN modules missing under {kernel}: "
                          f"{', '.join(Path(m).name for m in missing) or 'all'}; {INSTALL_UML}")
    return uml, kernel


def guest_tool(name: str, package: str) -> str:
    """Absolute path of a host program the guest's init runs (the guest sees the host's files)."""
    found = shutil.which(name, path="/usr/sbin:/usr/bin:/sbin:/bin")
    if found is None:
        raise RunnerError(f"the guest needs {name}: apt-get install {package}")
    return found


def build_shim(work: Path) -> Path | None:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    src, lib = work / "xstate_shim.c", work / "xstate_shim.so"
    src.write_text(XSTATE_SHIM_C)
    done = subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", str(lib), str(src), "-ldl"], capture_output=True,
                          text=True)
    if done.returncode != 0:
        log(f"building the ptrace shim failed ({cc}): {done.stderr.strip()[-500:]}")
        return None
    return lib


def hidden_in_guest(path: Path) -> bool:
    return any(path == Path(m) or Path(m) in path.parents for m in GUEST_MOUNTS)


def write_scripts(work: Path, results: Path, kernel: Path, cmd: list[str], cwd: str, env: dict[str, str],
                  capture: bool) -> Path:
    """The guest's init and the command file; returns the init's path."""
    q = shlex.quote
    status = q(str(results / "status"))
    pairs = " ".join(q(f"{k}={v}") for k, v in sorted(env.items()) if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", k))
    run = f"env -i {pairs} {' '.join(q(a) for a in cmd)} </dev/null"
    if capture:
        run = f"{run} >{q(str(results / 'stdout'))} 2>{q(str(results / 'stderr'))}; echo $? > {status}"
    else:  # through a pipe, not the console's tty: output as in a batch job (no colours, no CR)
        run = f"{{ {run}; echo $? > {status}; }} 2>&1 | cat"
    command = work / "command.sh"
    command.write_text(f"cd {q(cwd)} || {{ echo 'vcan_run guest: cannot cd to {cwd}'; echo {EXIT_RUNNER} > {status}; exit; }}\n"
                       f"{run}\n")
    insmod, ip = guest_tool("insmod", "kmod"), guest_tool("ip", "iproute2")
    modules = "\n".join(f"{insmod} {q(str(kernel / m))} || fail 'insmod {Path(m).name} failed'" for m in MODULES)
    init = work / "init.sh"
    init.write_text(f"""#!/bin/sh
# The guest's init, written by tools/vcan_run.py.
PATH=/usr/sbin:/usr/bin:/sbin:/bin
export PATH
fail() {{ echo "vcan_run guest: $*"; echo {EXIT_RUNNER} > {status}; sync; poweroff -f; exit 1; }}
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
exec </dev/null >/dev/console 2>&1
mkdir -p /dev/shm /dev/pts
mount -t tmpfs -o mode=1777 tmpfs /dev/shm || fail 'tmpfs on /dev/shm'
mount -t devpts devpts /dev/pts
mount -t tmpfs tmpfs /run
mount -t hostfs -o {q(str(results))} none {q(str(results))} || fail 'hostfs mount of the results directory'
{modules}
{ip} link set lo up || fail 'lo'
# No RT throttling: UML charges the time the host does not run the guest to the guest task that was running, so a
# SCHED_FIFO task would be throttled (all of them stopped for 50 ms each second) on a loaded host.
echo -1 > /proc/sys/kernel/sched_rt_runtime_us
{ip} link add dev {CHANNEL} type vcan && {ip} link set up dev {CHANNEL} || fail '{CHANNEL}'
echo "{START}"
/bin/sh {q(str(command))}
sync
echo "{END}"
poweroff -f
""")
    init.chmod(0o755)
    return init


def run_guest(cmd: list[str], cwd: str, env: dict[str, str], out: Path | None, capture: bool, timeout: float | None,
              mem: str, uml_path: str | None, keep: bool, nice: int, cpu: int | None) -> int:
    uml, kernel = find_uml(uml_path)
    for path, what in ((Path(cwd), "--cwd"), (out, "--out")):
        if path is not None and hidden_in_guest(path.resolve()):
            raise RunnerError(f"{what} {path}: the guest mounts its own {', '.join(GUEST_MOUNTS)}; use another directory")
    work = Path(tempfile.mkdtemp(prefix="vcan-run-", dir="/tmp"))
    results = out.resolve() if out is not None else work / "results"
    results.mkdir(parents=True, exist_ok=True)
    (results / "status").unlink(missing_ok=True)
    try:
        init = write_scripts(work, results, kernel, cmd, cwd, env, capture)
        shim = build_shim(work)
        uml_env = {**os.environ, "TMPDIR": "/dev/shm"}  # UML backs the guest's RAM with a file in TMPDIR
        uml_env.pop("LD_PRELOAD", None)
        if shim is not None:
            uml_env["VCAN_RUN_PRELOAD"] = str(shim)  # the guard puts it in linux.uml's LD_PRELOAD, not its own
        uml_env["VCAN_RUN_NICE"] = str(nice)
        uml_env["VCAN_RUN_CPU"] = "" if cpu is None else str(cpu)
        argv = [uml, f"mem={mem}", "root=/dev/root", "rootfstype=hostfs", "rootflags=/", "ro", f"init={init}",
                "con0=fd:0,fd:1", "con=null", "quiet"]
        return _boot(argv, uml_env, results, timeout, shim is not None, capture)
    finally:
        if keep:
            log(f"kept the work directory {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


def _boot(argv: list[str], uml_env: dict[str, str], results: Path, timeout: float | None, shimmed: bool,
          capture: bool) -> int:
    t0 = time.monotonic()
    alive_r, alive_w = os.pipe()  # the guard's end reads EOF when this process is gone, however it ended
    proc = subprocess.Popen([sys.executable, "-c", GUARD, str(alive_r), *argv], env=uml_env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
                            pass_fds=(alive_r,))
    os.close(alive_r)

    def stop(signum, frame):  # the runner stopped (^C, kill, CI timeout): take the guest down with it
        raise KeyboardInterrupt(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGTERM, signal.SIGHUP)}
    boot_log: list[str] = []
    phase = {"name": "boot", "started": None, "ended": None}

    def forward() -> None:  # the guest console: boot messages kept aside, the command's output passed on
        for raw in proc.stdout:
            line = raw.decode(errors="replace").rstrip("\r\n")
            if phase["name"] == "boot":
                if line.startswith(START):
                    phase["name"], phase["started"] = "command", time.monotonic()
                    log(f"guest up with {CHANNEL} in {phase['started'] - t0:.2f} s")
                else:
                    boot_log.append(line)
            elif phase["name"] == "command":
                if line.startswith(END):
                    phase["name"], phase["ended"] = "shutdown", time.monotonic()
                else:
                    print(line, flush=True)

    reader = threading.Thread(target=forward, daemon=True)
    reader.start()
    timed_out = False
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        timed_out = True
    finally:
        os.close(alive_w)  # the guard kills linux.uml's process group (if it still runs) and exits
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        reader.join(5)
    if timed_out:
        log(f"timed out after {timeout:g} s; guest killed")
        return EXIT_TIMEOUT
    if capture:
        print_captured(results)
    text = (results / "status").read_text().strip() if (results / "status").is_file() else ""
    if phase["started"] is not None:
        log(f"command exited {text or '?'} after {(phase['ended'] or time.monotonic()) - phase['started']:.1f} s")
    if phase["started"] is None or not text.lstrip("-").isdigit():
        print("\n".join(boot_log), file=sys.stderr)
        hint = ""
        if any(FP_FAILURE in line for line in boot_log) and not shimmed:
            hint = " (this CPU's XSAVE state is larger than UML saves: apt-get install gcc, for the ptrace shim)"
        raise RunnerError(f"the guest stopped without the command's exit status (linux.uml exit {proc.returncode}){hint}")
    return int(text)


# --------------------------------------------------------------------------- command line


def guest_cpu(choice: str) -> int | None:
    """The host CPU to pin the guest to (module docstring), or None."""
    if choice == "any" or not hasattr(os, "sched_getaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    if choice == "auto":
        return claim_cpu(allowed)
    if not choice.isdigit() or int(choice) not in allowed:
        raise RunnerError(f"--cpu {choice}: not one of this process's CPUs {allowed}")
    return int(choice)


#: The lock files' descriptors of the CPUs this process claimed: each flock lasts while the descriptor is open.
_CLAIMED: list[int] = []


def claim_cpu(allowed: list[int], locks: Path = CPU_LOCKS) -> int:
    """The last of ``allowed`` whose lock file in ``locks`` no other process (or claim) holds, claimed until this
    process ends (a non-blocking exclusive ``flock``, released by the kernel when the process dies, however); the
    last of ``allowed`` if every one is held."""
    locks.mkdir(parents=True, exist_ok=True)
    for cpu in reversed(allowed):
        fd = os.open(locks / f"cpu{cpu}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        _CLAIMED.append(fd)
        return cpu
    return allowed[-1]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="vcan_run.py", description=__doc__.splitlines()[0],
                                epilog="Exit status: the command's; 124 timeout; 125 runner or guest failure.")
    p.add_argument("--mem", default="1G", help="guest RAM (UML syntax: 512M, 2G; default 1G)")
    p.add_argument("--timeout", type=float, help="seconds before the guest (or the command) is killed: exit 124")
    p.add_argument("--cwd", default=os.getcwd(), help="working directory of the command (default: the current one)")
    p.add_argument("--env", action="append", default=[], metavar="NAME=VALUE",
                   help="set in the command's environment (repeatable; the rest is the runner's environment)")
    p.add_argument("--out", type=Path, help="host directory for the exit status ('status') and --capture's files")
    p.add_argument("--capture", action="store_true", help="write the command's stdout and stderr to --out "
                   "(or the work directory) instead of streaming them, then print them")
    p.add_argument("--nice", type=int, default=-10, help="host nice value of the guest, also of its autogroup "
                   "(default -10, if permitted: its real-time tasks then keep up on a busy host; 0 leaves it)")
    p.add_argument("--cpu", default="auto", help="host CPU the guest's processes are pinned to: a number, 'auto' "
                   "(default: the last one this process may use that no other guest holds) or 'any' (not pinned)")
    p.add_argument("--guest", action="store_true", help="boot the guest even if the host has vcan0")
    p.add_argument("--uml", help="the UML kernel (default: linux.uml on PATH)")
    p.add_argument("--keep", action="store_true", help="keep the work directory (init, command file, shim)")
    p.add_argument("cmd", nargs=argparse.REMAINDER, help="-- CMD ARGS...")
    args = p.parse_args(argv)
    if args.cmd[:1] == ["--"]:
        args.cmd = args.cmd[1:]
    if not args.cmd:
        p.error("no command given (vcan_run.py [options] -- CMD ARGS...)")
    if not re.fullmatch(r"\d+[KMG]?", args.mem):
        p.error(f"--mem: expected e.g. 512M or 1G, got {args.mem!r}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    env = dict(os.environ)
    for item in args.env:
        name, sep, value = item.partition("=")
        if not sep or not name:
            log(f"--env {item!r}: expected NAME=VALUE")
            return EXIT_RUNNER
        env[name] = value
    env.setdefault("PYTHONDONTWRITEBYTECODE", "1")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    try:
        if not args.guest and host_has_vcan():
            log(f"the host has {CHANNEL}: running the command directly")
            return run_direct(args.cmd, args.cwd, env, args.out, args.capture, args.timeout)
        env["TMPDIR"] = "/dev/shm"  # the guest's only writable place besides --out
        return run_guest(args.cmd, args.cwd, env, args.out, args.capture, args.timeout, args.mem, args.uml, args.keep,
                         args.nice, guest_cpu(args.cpu))
    except RunnerError as exc:
        log(f"error: {exc}")
        return EXIT_RUNNER
    except KeyboardInterrupt as exc:
        log(f"stopped ({exc or 'SIGINT'}); guest killed")
        return 130


if __name__ == "__main__":
    sys.exit(main())
