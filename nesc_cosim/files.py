"""Files written whole or not at all: into a temporary name beside the target, then renamed over
it. A reader sees the old file or the whole new one; a failed write (a full disk) leaves no half
file behind, and its error names the target, not the temporary name."""

from __future__ import annotations

import os
from pathlib import Path


def write_whole(path: str | Path, write) -> Path:
    """``write(tmp)`` into a temporary path beside ``path``, then the rename; returns ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        write(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        if exc.filename is None or exc.filename == str(tmp):
            exc.filename = str(path)
        raise
    finally:
        tmp.unlink(missing_ok=True)
    return path


def write_text(path: str | Path, text: str) -> Path:
    return write_whole(path, lambda tmp: tmp.write_text(text))
