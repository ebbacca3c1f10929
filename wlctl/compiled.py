"""CasADi functions compiled to C once and cached on disk (issue 18), with CasADi's own evaluation as the fallback.

A :class:`Library` is a set of CasADi functions generated as C (``casadi.CodeGenerator``) and compiled into one
shared library by the C compiler ``$CC`` (default ``cc``; ``-O2``, no fast-math: IEEE order kept, so the compiled
functions return what CasADi's virtual machine returns, tested to 1e-12).  It is loaded with ``casadi.external``.

* **Cache**: ``$WLCTL_CACHE_DIR``, else ``$XDG_CACHE_HOME/wlctl``, else ``~/.cache/wlctl``.  A library's file is
  ``<name>-<key>.so``, the key a SHA-256 over each function's serialization (every constant of the model is in it),
  the CasADi version and the compiler command: a change of any of them builds a new library; nothing is invalidated
  by hand.
* **Building**: :meth:`Library.load` builds a library that is not in the cache, in the calling process, at nice 19
  (the identification's: about 0.4 s on the development machine).  The C file and the library are written in a
  private temporary directory in the cache and the library is moved into place by one rename, so a reader never sees
  a partial file and two processes building the same key at once are harmless.  The control loop never builds: the
  planning worker loads its libraries during its set-up, before it reports ready (:mod:`wlctl.control.worker.child`).
* **Fallback**: no compiler, a failed compile, a cache that cannot be written, or ``WLCTL_COMPILE=0``: ``load``
  returns None and :attr:`Library.error` says why; the caller evaluates with CasADi (same numbers, slower).
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import casadi as ca

#: Flags of every build: optimised, position independent, no fast-math (results equal to CasADi's evaluation).
CFLAGS = ("-O2", "-fPIC", "-shared")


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
        for part in (ca.__version__, " ".join(compiler() + list(CFLAGS)), *(f.serialize() for f in self.functions)):
            digest.update(part.encode())
            digest.update(b"\0")
        self.key = digest.hexdigest()[:24]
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
            if not self.path.exists():
                self._build()
            return {f.name(): ca.external(f.name(), str(self.path)) for f in self.functions}
        except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
            self.error = f"{type(exc).__name__}: {exc}"
            return None

    def _build(self) -> None:
        command = compiler()
        if shutil.which(command[0]) is None:
            raise OSError(f"no C compiler: {command[0]!r} not found (set CC)")
        t0 = time.perf_counter()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        work = tempfile.mkdtemp(prefix=f".{self.name}-build-", dir=self.path.parent)
        try:
            source = f"{self.name}.c"
            generator = ca.CodeGenerator(source, {"with_header": False})
            for f in self.functions:
                generator.add(f)
            generator.generate(work + os.sep)
            done = subprocess.run([*command, *CFLAGS, source, "-o", "lib.so"], cwd=work, capture_output=True, text=True,
                                  preexec_fn=lambda: os.nice(19))
            if done.returncode != 0:
                raise RuntimeError(f"{' '.join(command)} exited with {done.returncode}: {done.stderr.strip()[-500:]}")
            os.replace(os.path.join(work, "lib.so"), self.path)
        finally:
            shutil.rmtree(work, ignore_errors=True)
        self.build_s = time.perf_counter() - t0
