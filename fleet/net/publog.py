"""A process's own log of what it publishes, for the recording (issue 15, "A recorder that
costs under 5 %").

Why: a recorder that subscribes to the whole key space makes the router send every
message once more, to a 7th process, and that process's Zenoh threads receive each one;
measured on lockstep paper_s1 that subscription alone was about a tenth of the fleet's CPU
per tick (BENCHMARKS.md "Recording overhead"). Each publisher already holds the encoded
bytes: appending them to a file of its own is a copy into memory, no syscall, no message.
The recorder reads these files (`LogReader`) and writes run.mcap from them.

Crash safety: the file is a shared memory mapping (`mmap.MAP_SHARED`). What a process has
written into it is in the kernel's page cache the moment the store is done, so a process
killed by SIGKILL (or dying any other way) leaves every record it completed readable by
other processes and on disk; only a lost machine loses them. A record's length field is
written after its body, so a reader never takes a half-written record for a whole one: a
zero length is "nothing more yet".

Layout (little-endian): the magic `MAGIC`, then records, each
``u32 body_length | body``, body = ``u8 kind | ...``:
- kind 1, a key: ``u16 key_id | key (UTF-8)`` (before the first message on that key);
- kind 2, a message: ``u16 key_id | i64 log_ns | f64 stamp | payload``: log_ns = wall-clock
  time of the put [ns since the Unix epoch], stamp = the message's simulated stamp [s] (NaN:
  none), payload = the bytes put on the wire, as they were.
The file grows by doubling (posix_fallocate, then a new mapping); its unused tail is zeros.

Full disk: the file's blocks are allocated (posix_fallocate) before they are mapped, so a
store into the mapping never meets a page the file system cannot back (with ftruncate
alone a full disk killed every fleet process with SIGBUS, issue 22). An allocation that
fails is an `OutputError` at open; while the run goes on, it stops the log instead (the
process keeps running, `error` says why, `lost` counts the records not logged) and the
recording made from it is then incomplete (exit 9, or 7 when report.json cannot be written).

One writer per file (a process's publishers share one `PublishLog` under a lock: puts come
from several threads); files are named `<process>-<pid>.plog` so that a restarted process
never writes into its predecessor's file.
"""

from __future__ import annotations

import math
import mmap
import os
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from fleet.errors import OutputError
from fleet.files import allocate as _allocate

MAGIC = b"FFPLOG1\n"
SUFFIX = ".plog"
KIND_KEY = 1
KIND_MSG = 2
_LEN = struct.Struct("<I")
_KEY_HEAD = struct.Struct("<BH")
_MSG_HEAD = struct.Struct("<BHqd")
_INITIAL_BYTES = 1 << 20
# A record longer than this is a corrupt length, not a message (a Truth of 128 robots with
# substeps is well under a MiB).
MAX_RECORD_BYTES = 64 << 20


class PublishLog:
    """Append-only, crash-safe log of one process's published messages (module docstring).

    `directory` is created if needed; the file is `<directory>/<name>-<pid>.plog`."""

    def __init__(self, directory: str | os.PathLike[str], name: str,
                 initial_bytes: int = _INITIAL_BYTES) -> None:
        d = Path(directory)
        self.path = d / f"{name}-{os.getpid()}{SUFFIX}"
        self._size = max(initial_bytes, 4096)
        try:
            d.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)
        except OSError as exc:
            raise OutputError(f"{self.path}: cannot be written: {exc.strerror or exc}") from exc
        try:
            _allocate(self._fd, self._size)
        except OSError as exc:
            os.close(self._fd)
            raise OutputError(f"{self.path}: cannot be written: {exc.strerror or exc}") from exc
        self._mm = mmap.mmap(self._fd, self._size, flags=mmap.MAP_SHARED)
        self._mm[:len(MAGIC)] = MAGIC
        self._off = len(MAGIC)
        self._keys: dict[str, int] = {}
        self._lock = threading.Lock()
        self.closed = False
        self.records = 0
        self.error = ""  # why the log stopped early (a failed allocation), "" if it did not
        self.lost = 0  # records not logged since

    def append(self, key: str, payload: bytes, stamp: float | None) -> None:
        """Log one message put on `key` now (thread-safe; after `close`, a no-op)."""
        now = time.time_ns()
        with self._lock:
            if self.closed:
                return
            if self.error:
                self.lost += 1
                return
            kid = self._keys.get(key)
            if kid is None:
                kid = self._keys[key] = len(self._keys)
                self._write(_KEY_HEAD.pack(KIND_KEY, kid) + key.encode())
            st = math.nan if stamp is None else stamp
            if self._write(_MSG_HEAD.pack(KIND_MSG, kid, now, st) + payload):
                self.records += 1

    def _write(self, body: bytes) -> bool:
        """Append one record; False (and the log stopped) when the file cannot grow."""
        if self.error:
            self.lost += 1
            return False
        n = len(body)
        end = self._off + _LEN.size + n
        if end + _LEN.size > self._size:
            try:
                self._grow(end + _LEN.size)
            except OSError as exc:
                self.error = f"{self.path}: cannot grow: {exc.strerror or exc}"
                self.lost += 1
                return False
        mm, off = self._mm, self._off
        mm[off + _LEN.size:end] = body
        # the length last: a reader that sees it sees the whole body (module docstring)
        mm[off:off + _LEN.size] = _LEN.pack(n)
        self._off = end
        return True

    def _grow(self, need: int) -> None:
        size = self._size
        while size < need:
            size *= 2
        _allocate(self._fd, size)
        old, self._mm = self._mm, mmap.mmap(self._fd, size, flags=mmap.MAP_SHARED)
        old.close()
        self._size = size

    def close(self) -> None:
        """Unmap and close (the records stay in the file; idempotent)."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            self._mm.close()
            os.close(self._fd)


@dataclass(frozen=True)
class LoggedMessage:
    """One message read back: key, put time [ns since the epoch], simulated stamp [s] (None
    when the publisher had none), payload bytes."""

    key: str
    log_ns: int
    stamp: float | None
    payload: bytes


class LogReader:
    """Reads one `PublishLog` file while it is being written, or after (incrementally:
    `read_new` returns what was completed since the previous call)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._fd = os.open(self.path, os.O_RDONLY)
        head = os.pread(self._fd, len(MAGIC), 0)
        if head != MAGIC:
            os.close(self._fd)
            raise ValueError(f"{self.path}: not a publish log (bad magic {head!r})")
        self._off = len(MAGIC)
        self._keys: dict[int, str] = {}
        self.error = ""  # why reading stopped for good (a corrupt record), "" if it did not

    def read_new(self, block: int = 1 << 16) -> list[LoggedMessage]:
        """The messages completed since the last call, in file order. Reads `block` bytes
        at a time [bytes] (the file's zero tail is read too, up to a block: small blocks
        keep a frequent poll cheap)."""
        out: list[LoggedMessage] = []
        while not self.error:
            buf = os.pread(self._fd, block, self._off)
            used = self._parse(buf, out)
            self._off += used
            if len(buf) < block or used == 0:
                break
        return out

    def _parse(self, buf: bytes, out: list[LoggedMessage]) -> int:
        """Parse whole records of `buf` into `out`; returns the bytes consumed."""
        pos, n = 0, len(buf)
        while pos + _LEN.size <= n:
            (size,) = _LEN.unpack_from(buf, pos)
            if size == 0:
                break
            if size > MAX_RECORD_BYTES or size < _KEY_HEAD.size:
                self.error = f"corrupt record length {size} at byte {self._off + pos}"
                break
            end = pos + _LEN.size + size
            if end > n:
                if size + _LEN.size > len(buf) and pos == 0:
                    # a record larger than the block: read it on its own
                    rec = os.pread(self._fd, size + _LEN.size, self._off)
                    if len(rec) == size + _LEN.size and self._record(rec, 4, out):
                        return size + _LEN.size
                break
            if not self._record(buf[pos + _LEN.size:end], 0, out):
                break
            pos = end
        return pos

    def _record(self, data: bytes, start: int, out: list[LoggedMessage]) -> bool:
        body = memoryview(data)[start:]
        kind = body[0]
        if kind == KIND_KEY:
            _k, kid = _KEY_HEAD.unpack_from(body, 0)
            self._keys[kid] = bytes(body[_KEY_HEAD.size:]).decode()
        elif kind == KIND_MSG and len(body) >= _MSG_HEAD.size:
            _k, kid, log_ns, stamp = _MSG_HEAD.unpack_from(body, 0)
            key = self._keys.get(kid)
            if key is None:
                self.error = f"message on unknown key id {kid} at byte {self._off}"
                return False
            out.append(LoggedMessage(key, log_ns, None if math.isnan(stamp) else stamp,
                                     bytes(body[_MSG_HEAD.size:])))
        else:
            self.error = f"unknown record kind {kind} at byte {self._off}"
            return False
        return True

    def close(self) -> None:
        os.close(self._fd)


def log_files(directory: str | os.PathLike[str]) -> list[Path]:
    """The publish logs in `directory`, sorted by name (none if it does not exist)."""
    d = Path(directory)
    return sorted(d.glob(f"*{SUFFIX}")) if d.is_dir() else []


def read_all(path: str | os.PathLike[str]) -> Iterator[LoggedMessage]:
    """Every message of one log file, in file order (tests, tools)."""
    r = LogReader(path)
    try:
        yield from r.read_new()
    finally:
        r.close()
