"""The recorder's intake from the fleet's publish logs (`--intake logs`, fleet.net.publog).

Every fleet process started by the orchestrator appends what it publishes to a file of its
own (`--publish-log DIR`); the recorder reads those files instead of subscribing to the
whole key space, so the router sends no message to it and no 7th process receives each
one (what that cost: BENCHMARKS.md "Recording overhead"). The files are read while they
are written (every poll of the writer thread, at idle priority) and once more to their
end when the recorder stops, so the MCAP file is written off the critical path and is
complete a moment after the run.

What it keeps from the network: the robots publish their Telemetry only when something
subscribes to it (decided once at start, agents/process.py), so the recorder declares a
subscriber on the telemetry keys; their samples go into a one-slot ring that is never read
(the logs hold the same bytes).

A process killed mid-run leaves its file with every record it completed (the mapping is
shared: the kernel has the bytes), so its messages up to the kill are recorded.
"""

from __future__ import annotations

import time
from pathlib import Path

from fleet.net.publog import LoggedMessage, LogReader, log_files

# How often the directory is listed for new files [s, wall] (a process that starts or
# restarts mid-run); every file known is read at every poll.
_SCAN_S = 0.25


class LogIntake:
    """New messages of every publish log in `directory`, merged by put time.

    `skip_prefix`: files whose name starts with it are not read (the recorder's own)."""

    def __init__(self, directory: str | Path, skip_prefix: str = "recorder-") -> None:
        self.directory = Path(directory)
        self._skip = skip_prefix
        self._readers: dict[Path, LogReader] = {}
        self.errors: dict[str, str] = {}  # file name -> why it stopped being read
        self._next_scan = 0.0  # [monotonic s]

    def poll(self) -> list[LoggedMessage]:
        """What every log completed since the previous poll (new files included), sorted
        by put time (the order a single subscriber would about have received them in)."""
        now = time.monotonic()
        if now >= self._next_scan:  # new files come only with new processes
            self._next_scan = now + _SCAN_S
            self._scan()
        batch: list[LoggedMessage] = []
        for path, reader in self._readers.items():
            batch += reader.read_new()
            if reader.error:
                self.errors[path.name] = reader.error
        batch.sort(key=lambda m: m.log_ns)
        return batch

    def _scan(self) -> None:
        """Open the files that appeared since the last scan."""
        for path in log_files(self.directory):
            if path not in self._readers and not path.name.startswith(self._skip):
                try:
                    self._readers[path] = LogReader(path)
                except (OSError, ValueError) as exc:
                    # a file whose writer has not yet put its header in: tried again at the
                    # next poll; still failing at the end, it is named in `errors`
                    self.errors[path.name] = str(exc)
                    continue
                self.errors.pop(path.name, None)

    def final(self) -> list[LoggedMessage]:
        """Everything not read yet, of every file (a last scan first)."""
        self._next_scan = 0.0
        return self.poll()

    @property
    def files(self) -> list[str]:
        return sorted(p.name for p in self._readers)

    def close(self) -> None:
        for r in self._readers.values():
            r.close()
        self._readers.clear()

    def remove(self) -> list[str]:
        """Delete the files read to their end (after `final`, once run.mcap holds them:
        the logs would double the run's disk use); a file with an error stays, for a look.
        Returns the names removed."""
        gone = []
        for path in list(self._readers):
            if path.name not in self.errors:
                path.unlink(missing_ok=True)
                gone.append(path.name)
        self.close()
        return gone
