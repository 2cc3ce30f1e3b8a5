"""`orchestrator.py inspect FILE`: a summary of a recording (recorder/run.mcap).

Prints the run id, the scenario name, whether the file was finalised, its duration in
simulated time [s] and wall-clock time [s], message counts per category, and every channel
(topic, schema, count). A cut-off recording is still summarised from what could be read.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import TextIO

from fleet.errors import RecordingError


@dataclass(frozen=True)
class InspectConfig:
    """file: path of an MCAP recording."""

    file: str


def format_summary(file: str) -> str:
    """The summary text of a recording; raises RecordingError if it cannot be read."""
    # Imported here: the recorder package (mcap) is only needed by this command.
    from recorder.mcap_io import read_recording

    rec = read_recording(file)
    sim = rec.sim_duration_s
    lines = [
        f"file:       {rec.path}",
        f"run:        {rec.run or '?'}",
        f"scenario:   {rec.scenario_name or '(not recorded)'}",
        "finalised:  yes" if rec.finalised else f"finalised:  NO - {rec.note}",
        f"messages:   {rec.message_count} on {len(rec.channels)} channels",
        (
            f"sim time:   {rec.sim_start_s:.3f} .. {rec.sim_end_s:.3f} s ({sim:.3f} s)"
            if sim is not None and rec.sim_start_s is not None and rec.sim_end_s is not None
            else "sim time:   unknown"
        ),
        f"wall time:  {rec.wall_duration_s:.3f} s",
        "",
        "per category:",
    ]
    for cat, n in sorted(rec.counts_by_category.items()):
        lines.append(f"  {cat:<22} {n:>9}")
    lines += ["", "channels:"]
    width = max((len(t) for t in rec.channels), default=10)
    lines.append(f"  {'topic':<{width}}  {'schema':<26} {'count':>9}")
    for topic in sorted(rec.channels):
        ch = rec.channels[topic]
        lines.append(f"  {topic:<{width}}  {ch.schema or '-':<26} {ch.count:>9}")
    return "\n".join(lines)


def main(config: InspectConfig, out: TextIO | None = None) -> int:
    """Print the summary of `config.file` to `out` (stdout). Returns 0, or the
    RecordingError exit code after printing its message to stderr."""
    stream = out if out is not None else sys.stdout
    try:
        text = format_summary(config.file)
    except RecordingError as exc:
        print(f"inspect: {exc}", file=sys.stderr)
        return exc.exit_code
    print(text, file=stream)
    return 0
