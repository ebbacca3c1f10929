"""Output files written whole or not at all (``wlctl``'s ``--json``, ``--out``, ``--plot``, ``--commands``).

Each output is written under a temporary name in its own directory (``.tmp-<random>-<name>``: the same suffixes, so
a writer that picks its format by suffix, matplotlib or python-can, picks the right one) and renamed onto its name
with :func:`os.replace` only when the block that writes it ends without an exception.  A failure part-way leaves
no file behind, and an existing file of that name as it was.  A symbolic link is followed (its target is
replaced, the link stays); an existing file that is not a regular one (``/dev/null``, ``/dev/stdout``, a named
pipe) cannot be replaced and is written in place.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic(path: str | Path | None) -> Iterator[Path | None]:
    """A temporary path to write ``path``'s content to, renamed onto ``path`` at the end of the block (removed if the
    block raises).  ``path`` None: yields None and writes nothing (an optional output that was not asked for)."""
    if path is None:
        yield None
        return
    path = Path(path)
    if path.exists() and not path.is_file():  # a device or a pipe: renaming onto it would replace it
        yield path
        return
    path = path.resolve() if path.is_symlink() else path
    tmp = path.with_name(f".tmp-{uuid.uuid4().hex[:12]}-{path.name}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path: str | Path, text: str) -> None:
    """``text`` to ``path``, atomically (:func:`atomic`)."""
    with atomic(path) as tmp:
        tmp.write_text(text)
