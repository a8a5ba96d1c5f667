"""Reading and writing agent checkpoint files: errors in one line, durable renames."""

from __future__ import annotations

import os
from pathlib import Path


class AgentFileError(ValueError):
    """An agent file that cannot be loaded (damaged, truncated, not an agent file)."""


def fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (POSIX: fsync the directory)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def load_failure(path: Path, exc: BaseException) -> str:
    """Why torch could not read ``path``, in a few words (never torch's advice to load
    with ``weights_only=False``: that would run code from a file that is not ours)."""
    try:
        size = path.stat().st_size
    except OSError:
        size = -1
    text = str(exc).splitlines()[0] if str(exc) else ""
    if size == 0:
        return "the file is empty"
    if isinstance(exc, EOFError) or "unexpected end" in text.lower():
        return f"it ends too early ({size} bytes: truncated)"
    if "zip archive" in text or "central directory" in text:
        return f"it is truncated or not a torch archive ({size} bytes)"
    if "weights only" in text.lower() or "unpickl" in type(exc).__name__.lower():
        return "its contents are not a torcs-lab agent (unpickling failed)"
    return f"{type(exc).__name__}: {text[:160]}"
