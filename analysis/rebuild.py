"""`orchestrator.py report FILE --out DIR`: the report and figures of a run from its recording
alone.

The recording holds the resolved scenario (metadata), every ground-truth message (each with
the plant substeps since the previous one: fed to a fresh `SafetyMonitor` exactly as the
runner does), every process's final ProcessMetrics (communication, QP, goal) and the control
messages (the orchestrator's own publications). From these `DIR/report.json` is rebuilt with
the runner's `build_report`, plus the figures and `DIR/report.md`. Wall-clock figures that a
recording cannot know (start-up, process exit codes) are null; `rebuilt_from` names the file.
A recording that is incomplete (analysis.recording: not finalised, messages dropped, or short
of the plant's own final time when its metrics were recorded) still gives its report, with
`recording.complete` false; the command then says so on stderr and exits 9
(fleet.errors.RecordingIncompleteError).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from analysis.figures import Trajectory
from analysis.fmt import num, secs
from analysis.recording import describe, recording_status
from analysis.report import (
    Observations,
    Outcome,
    RunInfo,
    WallTimes,
    build_report,
    plant_metrics,
)
from analysis.report_md import write_outputs
from analysis.report_model import RebuiltReport
from analysis.safety import SafetyMonitor, SafetySample
from fleet.errors import ConfigError, RecordingError, RecordingIncompleteError
from fleet.files import write_atomic
from fleet.scenario import Scenario
from fleet.wire.keys import Category
from fleet.wire.messages import ProcessMetrics, TrafficCount, Truth


@dataclass(frozen=True)
class RebuildConfig:
    """file: a run.mcap; out_dir: where report.json, report.md and the PNGs go (must not be
    the recording's own run directory if that holds the original report.json)."""

    file: str
    out_dir: str
    figures: bool = True


def rebuild(file: str) -> tuple[RebuiltReport, Scenario, dict[str, Any], Trajectory]:
    """(report, scenario, safety time series, trajectory) from a recording."""
    from recorder.mcap_io import read_recording

    rec = read_recording(file)
    sc = rec.scenario()
    if sc is None:
        raise RecordingError(f"{file}: no scenario metadata in the recording")
    monitor = SafetyMonitor(sc)
    traj = Trajectory()
    final: Truth | None = None
    last: Truth | None = None
    last_sample: SafetySample | None = None
    # a junk record (recorded by a subscriber from a forger) is counted and skipped
    bad: dict[str, dict[str, int]] = {}
    for _topic, msg in _decoded(rec, Category.TRUTH, bad):
        if not isinstance(msg, Truth):
            continue
        if last is not None and msg.stamp <= last.stamp:
            continue  # a duplicate delivery must not run time backwards
        ts, poses = msg.samples()
        last_sample = monitor.update_many(ts, poses)
        traj.add(msg)
        last = msg
        if msg.final:
            final = msg
    metrics: dict[str, ProcessMetrics] = {}
    for topic, m in _decoded(rec, Category.METRICS, bad):
        # as the orchestrator does (orchestration.observer): each process's first account
        # on its own key and naming itself; a later one cannot replace it
        if (isinstance(m, ProcessMetrics) and m.sender == m.name
                and topic.rsplit("/", 1)[-1] == m.name):
            metrics.setdefault(m.name, m)
    ctl = [r for r in rec.iter_raw(rec.topics(Category.CONTROL))]
    own = [TrafficCount(direction="sent", category=Category.CONTROL, peer="all",
                        messages=len(ctl), bytes=sum(len(r.data) for r in ctl))] if ctl else []
    plant = plant_metrics(metrics)
    # the recording does not know the orchestrator's options; the plant reports its mode
    mode = str(plant.extra["mode"]) if plant is not None and "mode" in plant.extra else "unknown"
    seen = Observations(monitor=monitor, metrics=metrics, final=final, last_truth=last,
                        last_sample=last_sample, orchestrator_traffic=own,
                        reader_rejected=bad,
                        recording=recording_status(rec, _plant_end(plant),
                                                   1.0 / sc.rates.camera_hz))
    built = build_report(sc, RunInfo(run_id=rec.run or "?", mode=mode, rate_factor=None),
                         seen, WallTimes(wall_time_s=rec.wall_duration_s),
                         Outcome(interrupted=not rec.finalised))
    report = RebuiltReport(**dict(built), rebuilt_from=str(Path(file)),
                           recording_finalised=rec.finalised)
    return report, sc, monitor.time_series(), traj


def _decoded(rec: Any, category: str,
             bad: dict[str, dict[str, int]]) -> Iterator[tuple[str, BaseModel]]:
    """(topic, message) of the recording's `category` channels (a `Recording`); a record
    that does not decode into its model is skipped and counted in `bad` (topic -> reason
    -> n): a recording made by a subscriber may hold a forger's junk."""
    from recorder.mcap_io import MODEL_BY_SCHEMA

    topics = [t for t, c in rec.channels.items()
              if c.category == category and c.schema in MODEL_BY_SCHEMA]
    for raw in rec.iter_raw(topics) if topics else ():
        try:
            yield raw.topic, MODEL_BY_SCHEMA[rec.channels[raw.topic].schema].model_validate_json(
                raw.data)
        except ValidationError:
            by = bad.setdefault(raw.topic, {})
            by["schema"] = by.get("schema", 0) + 1


def _plant_end(plant: ProcessMetrics | None) -> float | None:
    """The plant's own final simulated time [s] from its recorded metrics, if any."""
    t = plant.extra.get("sim_time_s") if plant is not None else None
    return float(t) if isinstance(t, int | float) else None


def main(cfg: RebuildConfig) -> int:
    """Rebuild; writes DIR/report.json (+ report.md, figures). Returns 0, 9 when the
    recording is incomplete (the report is written all the same), or the error's exit code
    (the CLI prints `error: ...`)."""
    src = Path(cfg.file)
    out = Path(cfg.out_dir)
    if out.resolve() == src.resolve().parent and (out / "report.json").exists():
        raise ConfigError(
            f"--out {out}: holds the run's own report.json; choose another directory"
        )
    report, sc, series, traj = rebuild(cfg.file)
    out.mkdir(parents=True, exist_ok=True)
    data = report.model_dump()
    write_atomic(out / "report.json", json.dumps(data, indent=2))
    written = write_outputs(out, sc, data, series, traj.arrays(), figures=cfg.figures)
    s = report.safety
    group = num(s.min_h_group, "(no unit)") if len(sc.groups) > 1 else "- (one group)"
    print(f"rebuilt {report.run_id} ({report.scenario}) from {src}: {secs(report.sim_time_s)} "
          f"simulated, min h formation {num(s.min_h_formation, 'm^2')}, other groups "
          f"{group}, {len(s.violations)} violation episode(s); "
          f"{report.communication.total.messages} messages")
    print(f"written: {out / 'report.json'}" + "".join(f", {p.name}" for p in written))
    if report.recording is not None and not report.recording.complete:
        print(f"warning: {describe(report.recording)}; the report covers only what it holds",
              file=sys.stderr)
        return RecordingIncompleteError.exit_code
    return 0
