"""`orchestrator.py inspect FILE`: a summary of a recording (recorder/run.mcap).

Prints the run id, the scenario name, whether the file was finalised, its duration in
simulated time [s] and wall-clock time [s], message counts per category, and every channel
(topic, schema, count). A cut-off recording is still summarised from what could be read;
the summary then says INCOMPLETE with the reasons (analysis.recording) and the command exits
9 (fleet.errors.RecordingIncompleteError), so a script cannot take it for a whole run.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, TextIO

from analysis.recording import recording_status
from analysis.report_model import RecordingStatus
from fleet.errors import RecordingError, RecordingIncompleteError

if TYPE_CHECKING:
    from recorder.mcap_io import Recording

# Without the run's own end (a recording does not know where the run stopped) the covered
# span is not judged, so the tolerance is never used: any positive value
_NO_SPAN_CHECK_S = 1.0


@dataclass(frozen=True)
class InspectConfig:
    """file: path of an MCAP recording."""

    file: str


def summarise(file: str) -> tuple[str, RecordingStatus]:
    """The summary text of a recording and its completeness; raises RecordingError if it
    cannot be read."""
    # Imported here: the recorder package (mcap) is only needed by this command.
    from recorder.mcap_io import read_recording

    rec = read_recording(file)
    status = recording_status(rec, None, _NO_SPAN_CHECK_S)
    return _text(rec, status), status


def _text(rec: Recording, status: RecordingStatus) -> str:
    sim = rec.sim_duration_s
    lines = [
        f"file:       {rec.path}",
        f"run:        {rec.run or '?'}",
        f"scenario:   {rec.scenario_name or '(not recorded)'}",
        "finalised:  yes" if rec.finalised else f"finalised:  NO - {rec.note}",
        "complete:   yes" if status.complete
        else f"complete:   INCOMPLETE - {'; '.join(status.problems)}",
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
    """Print the summary of `config.file` to `out` (stdout). Returns 0 for a complete
    recording, 9 (RecordingIncompleteError) after the summary of an incomplete one, or the
    RecordingError exit code after printing its message to stderr."""
    stream = out if out is not None else sys.stdout
    try:
        text, status = summarise(config.file)
    except RecordingError as exc:
        print(f"inspect: {exc}", file=sys.stderr)
        return exc.exit_code
    print(text, file=stream)
    if not status.complete:
        print(f"inspect: {config.file}: recording incomplete: {'; '.join(status.problems)}",
              file=sys.stderr)
        return RecordingIncompleteError.exit_code
    return 0
