"""Writing a run's files so that a full disk or a crash never leaves half of one: each is
written to a temporary file next to it, flushed to disk and renamed over the target (a
rename within one directory is atomic on POSIX), so the target holds the old content or
the new, never a truncated one. A failure is an `OutputError` (exit 7) naming the file
and the reason (e.g. "No space left on device"); the temporary file is removed."""

from __future__ import annotations

import contextlib
import errno
import io
import os
from pathlib import Path
from typing import Any

from fleet.errors import OutputError


def write_atomic(path: str | os.PathLike[str], data: str | bytes) -> Path:
    """Write `data` (str: UTF-8) to `path` atomically; returns the path."""
    target = Path(path)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            view = memoryview(raw)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, target)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise OutputError(f"{target}: cannot be written: {exc.strerror or exc}") from exc
    return target


def save_figure(fig: Any, path: str | os.PathLike[str], **kwargs: Any) -> Path:
    """A matplotlib figure as PNG at `path`, atomically (rendered in memory first)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", **kwargs)
    return write_atomic(path, buf.getvalue())


def allocate(fd: int, size: int) -> None:
    """Make the file `size` bytes long with every block allocated (OSError, e.g. ENOSPC,
    if the file system cannot); where posix_fallocate is not supported, write zeros."""
    try:
        os.posix_fallocate(fd, 0, size)
        return
    except OSError as exc:
        if exc.errno not in (errno.EOPNOTSUPP, errno.EINVAL):
            raise
    have = os.fstat(fd).st_size
    zeros = bytes(1 << 16)
    while have < size:
        have += os.pwrite(fd, zeros[:min(len(zeros), size - have)], have)


def reserve(path: str | os.PathLike[str], size: int) -> Path | None:
    """Hold `size` bytes of disk at `path` (allocated now) for what a run writes last, its
    report: the publish logs and the recording may fill the disk before it. `release`
    frees them just before that write. None (and nothing left behind) when there is not
    that much room even now: the writes will then say so."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    except OSError:
        return None
    try:
        allocate(fd, size)
    except OSError:
        release(p)
        return None
    finally:
        os.close(fd)
    return p


def release(path: Path | None) -> None:
    """Free what `reserve` held (nothing when it held nothing)."""
    if path is not None:
        with contextlib.suppress(OSError):
            path.unlink()
