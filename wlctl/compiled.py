"""CasADi functions compiled to C once and cached on disk (issue 18), with CasADi's own evaluation as the fallback.

A :class:`Library` is a set of CasADi functions generated as C (``casadi.CodeGenerator``) and compiled into one
shared library by the C compiler ``$CC`` (default ``cc``; ``-O2``, no fast-math and no fused multiply-adds
(``-ffp-contract=off``): the operations of CasADi's virtual machine in its order, so the compiled functions return
what it returns, tested to 1e-12).  It is loaded with ``casadi.external``.

* **Cache**: ``$WLCTL_CACHE_DIR``, else ``$XDG_CACHE_HOME/wlctl``, else ``~/.cache/wlctl``.  A library's file is
  ``<name>-<key>.so``, the key a SHA-256 over each function's serialization (every constant of the model is in it),
  the CasADi version, the platform and the compiler command: a change of any of them builds a new library; nothing
  is invalidated by hand.  Loading a cached library touches it (its mtime is its last use), and a build removes the
  libraries of the same name not used for :data:`UNUSED_S` (those of an older model, CasADi or compiler).
* **Building**: :meth:`Library.load` builds a library that is not in the cache, in the calling process, at nice 19
  (the identification's: about 0.4 s on the development machine; a compiler that takes longer than
  :data:`BUILD_TIMEOUT_S` is killed).  The C file and the library are written in a private temporary directory in the
  cache and the library is moved into place by one rename, so a reader never sees a partial file and two processes
  building the same key at once are harmless; build directories older than :data:`STALE_BUILD_S` (a builder killed
  mid-build) are removed by the next build.  A cached file that does not load (corrupted) is built again, once.  The
  control loop never builds: the planning worker loads its libraries during its set-up, before it reports ready
  (:mod:`wlctl.control.worker.child`).
* **Fallback**: no compiler, a failed or timed-out compile, a cache that cannot be written, a library that does not
  load, or ``WLCTL_COMPILE=0``: ``load`` returns None and :attr:`Library.error` says why; the caller evaluates with
  CasADi (same numbers, slower).
"""

from __future__ import annotations

import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import casadi as ca

#: Flags of every build: optimised, position independent, no fast-math or FMA contraction (CasADi's results).
CFLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared")
#: s: a compile that takes longer is killed (the worker's set-up must finish well within its 60 s start-up timeout).
BUILD_TIMEOUT_S = 30.0
#: s: a build directory this old belongs to a builder that was killed; the next build removes it.
STALE_BUILD_S = 600.0
#: s: a library of the same name not loaded for this long (30 days) is removed by the next build.
UNUSED_S = 30 * 86400.0
#: Hex digits of a library's key (its file name: ``<name>-<key>.so``).
KEY_DIGITS = 24


def cache_dir() -> Path:
    """Where compiled libraries are kept (module docstring)."""
    if os.environ.get("WLCTL_CACHE_DIR"):
        return Path(os.environ["WLCTL_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "wlctl"


def compiler() -> list[str]:
    """The C compiler command: ``$CC`` split like a shell would, default ``cc``."""
    return shlex.split(os.environ.get("CC") or "cc")


class Library:
    """The functions ``functions`` (distinct names) compiled into one cached shared library called ``name``."""

    def __init__(self, name: str, functions: Sequence[ca.Function]):
        names = [f.name() for f in functions]
        if len(set(names)) != len(names):
            raise ValueError(f"library {name}: function names repeated in {names}")
        self.name = name
        self.functions = tuple(functions)
        digest = hashlib.sha256()
        for part in (ca.__version__, sys.platform, platform.machine(), " ".join(compiler() + list(CFLAGS)),
                     *(f.serialize() for f in self.functions)):
            digest.update(part.encode())
            digest.update(b"\0")
        self.key = digest.hexdigest()[:KEY_DIGITS]
        self.path = cache_dir() / f"{name}-{self.key}.so"
        self.error: str | None = None  # why load() returned None
        self.build_s: float | None = None  # wall time of this process's build (None: found in the cache, or failed)

    def load(self) -> dict[str, ca.Function] | None:
        """The compiled functions by name, built first if the cache does not have them; None on any failure
        (:attr:`error`)."""
        if os.environ.get("WLCTL_COMPILE", "1") == "0":
            self.error = "WLCTL_COMPILE=0"
            return None
        try:
            if self.path.exists():
                try:
                    functions = self._external()
                except RuntimeError:  # corrupted, or cut short by a full disk: built again, once
                    pass
                else:
                    _touch(self.path)
                    return functions
            self._build()
            return self._external()
        except Exception as exc:  # noqa: BLE001 - any failure to build or load falls back to CasADi's evaluation
            self.error = f"{type(exc).__name__}: {exc}"
            return None

    def _external(self) -> dict[str, ca.Function]:
        return {f.name(): ca.external(f.name(), str(self.path)) for f in self.functions}

    def _build(self) -> None:
        command = compiler()
        if not command or shutil.which(command[0]) is None:
            raise OSError(f"no C compiler: {' '.join(command) or 'CC is empty'!r} not found (set CC)")
        if shutil.which("nice"):
            command = ["nice", "-n", "19", *command]
        t0 = time.perf_counter()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # the build directories of this name older than STALE_BUILD_S: their builder was killed
        _remove_older(self.path.parent.glob(f".{self.name}-build-*"), STALE_BUILD_S,
                      lambda leftover: shutil.rmtree(leftover, ignore_errors=True))
        work = tempfile.mkdtemp(prefix=f".{self.name}-build-", dir=self.path.parent)
        try:
            source = f"{self.name}.c"
            generator = ca.CodeGenerator(source, {"with_header": False})
            for f in self.functions:
                generator.add(f)
            generator.generate(work + os.sep)
            done = subprocess.run([*command, *CFLAGS, source, "-o", "lib.so"], cwd=work, capture_output=True, text=True,
                                  errors="replace", timeout=BUILD_TIMEOUT_S)
            if done.returncode != 0:
                raise RuntimeError(f"{' '.join(command)} exited with {done.returncode}: {done.stderr.strip()[-500:]}")
            os.replace(os.path.join(work, "lib.so"), self.path)
        finally:
            shutil.rmtree(work, ignore_errors=True)
        self.build_s = time.perf_counter() - t0
        # the libraries of this name not used for UNUSED_S (an older model's, CasADi's or compiler's)
        _remove_older(self.path.parent.glob(f"{self.name}-{'?' * KEY_DIGITS}.so"), UNUSED_S, Path.unlink)


def _touch(path: Path) -> None:
    """Mark the library ``path`` used now (its mtime); a cache that cannot be written keeps its times."""
    try:
        os.utime(path)
    except OSError:
        pass


def _remove_older(paths, age_s: float, remove) -> None:
    """``remove(path)`` for each of ``paths`` whose mtime is more than ``age_s`` (s) ago; a path that vanishes or
    cannot be removed meanwhile is left."""
    now = time.time()
    for path in paths:
        try:
            if now - path.stat().st_mtime > age_s:
                remove(path)
        except OSError:
            pass
