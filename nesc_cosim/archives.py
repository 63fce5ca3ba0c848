"""Bounds on what an FMU or SSP archive may unpack to, checked on its central directory
before anything is extracted: a small archive that inflates to gigabytes (a zip bomb, or
a mistake) is refused in one line naming the member and the limit, instead of filling the
disk on every run. The limits are set by environment variables (bytes and a ratio)."""

from __future__ import annotations

import os
import shutil
import zipfile
from pathlib import Path

DEFAULT_MAX_UNPACKED = 2 << 30   # bytes an archive may unpack to in all
DEFAULT_MAX_RATIO = 200          # how much more a member may unpack to than it takes in the archive
RATIO_FLOOR = 1 << 20            # members unpacking to less than this are not held to the ratio


def limits() -> tuple[int, float]:
    def env(name: str, default: float) -> float:
        try:
            return float(os.environ.get(name, default))
        except ValueError:
            return default

    return int(env("NESC_COSIM_MAX_UNPACKED", DEFAULT_MAX_UNPACKED)), env("NESC_COSIM_MAX_RATIO", DEFAULT_MAX_RATIO)


def too_big(zf: zipfile.ZipFile, path: Path) -> str | None:
    """Why the archive must not be extracted (its size or a member's ratio), or None."""
    max_total, max_ratio = limits()
    total = 0
    for info in zf.infolist():
        total += info.file_size
        if info.file_size >= RATIO_FLOOR and info.file_size > max_ratio * max(info.compress_size, 1):
            return (f"{path}: member {info.filename} unpacks to {info.file_size / 1e6:.4g} MB from "
                    f"{info.compress_size / 1e6:.3g} MB, more than {max_ratio:g} times (NESC_COSIM_MAX_RATIO); "
                    "refusing to extract it")
    if total > max_total:
        return (f"{path} unpacks to {total / 1e9:.3g} GB, more than {max_total / 1e9:.3g} GB "
                "(NESC_COSIM_MAX_UNPACKED, bytes); refusing to extract it")
    return None


def extract(zf: zipfile.ZipFile, path: Path, dest: Path) -> None:
    """Extract within the limits; a failed extraction (a full disk, say) leaves nothing behind."""
    why = too_big(zf, path)
    if why:
        raise ValueError(why)
    try:
        zf.extractall(dest)
    except BaseException:
        shutil.rmtree(dest, ignore_errors=True)
        raise
