"""Writing a run's files so that a full disk or a crash never leaves half of one: each is
written to a temporary file next to it, flushed to disk and renamed over the target (a
rename within one directory is atomic on POSIX), so the target holds the old content or
the new, never a truncated one. A failure is an `OutputError` (exit 7) naming the file
and the reason (e.g. "No space left on device"); the temporary file is removed."""

from __future__ import annotations

import contextlib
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
