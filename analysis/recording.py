"""Is a run's recording complete? (report.json's `recording` section, `inspect`, `report`)

A recording is complete when it was finalised (summary and footer written: a recorder that
was killed leaves none), its recorder dropped no message (the count it wrote into the file's
"recording" metadata) and the simulated time it covers (the stamps of the fleet messages it
holds) reaches the run's end, within one ground-truth period, the spacing of the plant's
Truth messages. Anything else is reported as incomplete with the reasons, never silently:
measured on a busy host, recordings cut at shutdown lost up to 22 % of the run.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from analysis.report_model import RecordingStatus
from fleet.errors import RecordingError

if TYPE_CHECKING:
    from recorder.mcap_io import Recording


def _dropped(rec: Recording) -> int | None:
    """The recorder's own count of messages it could not queue (None when not written)."""
    text = rec.metadata.get("recording", {}).get("dropped")
    try:
        return int(text) if text is not None else None
    except ValueError:
        return None


def recording_status(rec: Recording, run_sim_time_s: float | None,
                     truth_period_s: float) -> RecordingStatus:
    """The status of a recording that could be read.

    run_sim_time_s: the run's last ground-truth stamp [s] as the orchestrator saw it (None
    when unknown, as for a rebuild: then only finalisation and drops are judged);
    truth_period_s: the spacing of Truth messages [s] (1 / camera_hz), the tolerance."""
    if not truth_period_s > 0:
        raise ValueError(f"truth_period_s = {truth_period_s}: must be > 0")
    problems: list[str] = []
    if not rec.finalised:
        problems.append(rec.note or "not finalised")
    dropped = _dropped(rec)
    if dropped:
        problems.append(f"the recorder dropped {dropped} message(s)")
    hi = rec.sim_end_s
    if run_sim_time_s is not None:
        if hi is None:
            problems.append(f"no fleet message recorded (the run reached t = "
                            f"{run_sim_time_s:.3f} s)")
        elif hi < run_sim_time_s - truth_period_s - 1e-9:
            problems.append(f"covers simulated time up to {hi:.3f} s of the run's "
                            f"{run_sim_time_s:.3f} s")
    return RecordingStatus(
        file=str(rec.path),
        complete=not problems,
        finalised=rec.finalised,
        covered_from_s=rec.sim_start_s,
        covered_to_s=hi,
        run_sim_time_s=run_sim_time_s,
        messages=rec.message_count,
        dropped=dropped,
        problems=problems,
    )


def check_recording(path: Path, run_sim_time_s: float | None,
                    truth_period_s: float) -> RecordingStatus:
    """The status of the recording at `path`; a file that is missing or cannot be read at
    all is incomplete too (with the reader's error as the problem), never an exception."""
    from recorder.mcap_io import read_recording  # the mcap package only where needed

    try:
        rec = read_recording(path)
    except RecordingError as exc:
        return RecordingStatus(
            file=str(path), complete=False, finalised=False, covered_from_s=None,
            covered_to_s=None, run_sim_time_s=run_sim_time_s, messages=0, dropped=None,
            problems=[str(exc)],
        )
    return recording_status(rec, run_sim_time_s, truth_period_s)


def describe(status: RecordingStatus) -> str:
    """One line for the console: 'recording complete: ...' or 'recording INCOMPLETE: ...'."""
    span = (f"{status.covered_from_s:.2f}..{status.covered_to_s:.2f} s"
            if status.covered_from_s is not None and status.covered_to_s is not None
            else "no simulated time")
    if status.complete:
        return f"recording complete: {status.messages} messages, {span} ({status.file})"
    return (f"recording INCOMPLETE: {'; '.join(status.problems)} ({status.messages} "
            f"messages, {span}; {status.file})")
