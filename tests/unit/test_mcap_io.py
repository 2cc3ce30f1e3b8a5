"""MCAP recordings: write with RecordingWriter / Recorder, read back with read_recording."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest

from fleet.errors import RecordingError, RecordingIncompleteError
from fleet.scenario import Scenario, load_scenario
from fleet.wire.keys import Category, Keys
from fleet.wire.messages import Command, Control, Message, Pose, Telemetry, Truth
from recorder import foxglove
from recorder.mcap_io import RecordingWriter, read_recording
from recorder.process import Recorder, stamp_of

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
RUN = "t1"
KEYS = Keys(RUN)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(SCENARIOS / "paper_s1.toml")


def _stream(scn: Scenario, steps: int = 30) -> list[tuple[str, Message]]:
    """A plausible message stream: truth every step, poses/commands/telemetry every 5th."""
    robots = scn.robot_ids()
    out: list[tuple[str, Message]] = [
        (KEYS.control(), Control(seq=0, stamp=0.0, sender="orchestrator", command="start"))
    ]
    for s in range(steps):
        t = s / 100
        poses = [
            (scn.robot_by_id(r).start[0] + 0.001 * s, scn.robot_by_id(r).start[1], 0.0)
            for r in robots
        ]
        out.append(
            (
                KEYS.truth(),
                Truth(
                    seq=s,
                    stamp=t,
                    tick=s // 5,
                    sender="plant",
                    robots=robots,
                    poses=poses,
                    commands=[(0.1, 0.0)] * len(robots),
                    control_tick=s % 5 == 0,
                    final=s == steps - 1,
                ),
            )
        )
        if s % 5:
            continue
        for k, r in enumerate(robots):
            g = scn.group_of(r).id
            x, y, phi = poses[k]
            out.append(
                (
                    KEYS.pose(g, r),
                    Pose(
                        seq=s // 5,
                        stamp=t,
                        tick=s // 5,
                        sender="camera",
                        robot=r,
                        x=x,
                        y=y,
                        phi=phi,
                    ),
                )
            )
            out.append(
                (
                    KEYS.command(g, r),
                    Command(
                        seq=s // 5,
                        stamp=t,
                        tick=s // 5,
                        sender=f"robot-{r}",
                        robot=r,
                        v=0.1,
                        omega=0.0,
                    ),
                )
            )
            out.append(
                (
                    KEYS.telemetry(g, r),
                    Telemetry(
                        seq=s // 5,
                        stamp=t,
                        tick=s // 5,
                        sender=f"robot-{r}",
                        robot=r,
                        status="optimal",
                        u=(0.1, 0.0),
                        u_nominal=(0.1, 0.0),
                        slack=0.0,
                        h={"formation": [0.01], "obstacle": [0.5]},
                        solve_time_us=50.0,
                        point=(x, y),
                    ),
                )
            )
    return out


def _write(
    path: Path,
    scn: Scenario,
    msgs: list[tuple[str, Message]],
    *,
    finish: bool = True,
    chunk_size: int = 1024 * 1024,
) -> RecordingWriter:
    w = RecordingWriter(path, run=RUN, scenario_json=scn.model_dump_json(), chunk_size=chunk_size)
    for k, (key, msg) in enumerate(msgs):
        w.write_model(key, msg, log_ns=1_000_000_000 + 1000 * k)
    if finish:
        w.finish()
    else:
        w.close_unfinished()
    return w


def test_round_trip_models_equal(tmp_path: Path, scenario: Scenario) -> None:
    msgs = _stream(scenario)
    path = tmp_path / "run.mcap"
    _write(path, scenario, msgs)
    rec = read_recording(path)
    assert rec.finalised
    assert rec.run == RUN
    assert rec.scenario_name == "paper_s1"
    assert rec.scenario() == scenario
    assert "scenario.json" in rec.attachments
    assert rec.message_count == len(msgs)
    back = list(rec.iter_messages())
    assert back == msgs
    truths = [m for _, m in rec.iter_messages(category=Category.TRUTH)]
    assert truths == [m for k, m in msgs if k == KEYS.truth()]
    assert rec.counts_by_category[Category.POSE] == sum(isinstance(m, Pose) for _, m in msgs)
    assert rec.sim_start_s == 0.0
    assert rec.sim_end_s == pytest.approx(0.29)
    assert rec.wall_duration_s == pytest.approx((len(msgs) - 1) * 1e-6)
    ch = rec.channels[KEYS.truth()]
    assert ch.schema == "fleet.Truth"
    assert json.loads(rec.schema_text(KEYS.truth()) or b"{}") == Truth.model_json_schema()


def test_publish_time_is_sim_stamp(tmp_path: Path, scenario: Scenario) -> None:
    path = tmp_path / "run.mcap"
    _write(path, scenario, _stream(scenario))
    rec = read_recording(path)
    for raw in rec.iter_raw([KEYS.truth()]):
        stamp = json.loads(raw.data)["stamp"]
        assert raw.publish_time == round(stamp * 1e9)


def test_truncated_file_is_recovered(tmp_path: Path, scenario: Scenario) -> None:
    msgs = _stream(scenario, steps=200)
    full = tmp_path / "full.mcap"
    _write(full, scenario, msgs, chunk_size=4096)
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rec = read_recording(cut)
    assert not rec.finalised
    assert "not finalised" in rec.note
    assert rec.scenario_name == "paper_s1"
    got = list(rec.iter_messages())
    assert 0 < len(got) < len(msgs)
    assert got == msgs[: len(got)]  # a prefix, decoded exactly


def test_unfinished_file_without_summary(tmp_path: Path, scenario: Scenario) -> None:
    msgs = _stream(scenario, steps=50)
    path = tmp_path / "run.mcap"
    _write(path, scenario, msgs, finish=False, chunk_size=2048)
    rec = read_recording(path)
    assert not rec.finalised
    assert rec.message_count > 0
    assert list(rec.iter_messages()) == msgs[: rec.message_count]


def test_only_a_finalised_recording_has_the_name(tmp_path: Path, scenario: Scenario) -> None:
    """run.mcap is written as run.mcap.part and renamed when finish() has written its
    summary and footer; an older run's run.mcap is gone from the start, so the name never
    stands for a cut-off file or for another run."""
    path = tmp_path / "run.mcap"
    path.write_bytes(b"an older run's recording")
    msgs = _stream(scenario, steps=20)
    w = _write(path, scenario, msgs, finish=False)  # closed as a killed writer leaves it
    assert not path.exists() and w.part == tmp_path / "run.mcap.part" and w.part.exists()
    rec = read_recording(path)  # the name still finds what was left, marked
    assert not rec.finalised and rec.path == w.part
    assert "run.mcap.part" in rec.note and "not finalised" in rec.note
    assert list(rec.iter_messages()) == msgs[: rec.message_count]
    _write(path, scenario, msgs)
    assert path.exists() and not w.part.exists()
    assert read_recording(path).finalised


def test_a_finish_that_fails_leaves_the_part_marked(tmp_path: Path,
                                                    scenario: Scenario) -> None:
    """A finish that fails (here the part was removed under the writer, so the rename has
    nothing to move) raises and leaves no run.mcap that looks whole."""
    path = tmp_path / "run.mcap"
    w = RecordingWriter(path, run=RUN, scenario_json=scenario.model_dump_json())
    for key, msg in _stream(scenario, steps=5):
        w.write_model(key, msg, log_ns=1)
    w.part.unlink()
    with pytest.raises(FileNotFoundError):
        w.finish()
    assert not path.exists()


def test_missing_and_corrupt_files(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="cannot open"):
        read_recording(tmp_path / "nope.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not mcap at all")
    with pytest.raises(RecordingError, match="not an MCAP"):
        read_recording(bad)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError):
        read_recording(empty)


def test_recorder_handle_writes_views(tmp_path: Path, scenario: Scenario) -> None:
    """The writer-thread logic without Zenoh: views are derived and validate."""
    msgs = _stream(scenario, steps=60)
    w = RecordingWriter(tmp_path / "run.mcap", run=RUN, scenario_json=scenario.model_dump_json())
    rec = Recorder(w, foxglove.SceneBuilder(scenario), scene_hz=10.0, queue_max=100)
    for k, (key, msg) in enumerate(msgs):
        rec.handle(key, msg.model_dump_json().encode(), 1_000 + k)
    rec.close()
    back = read_recording(w.path)
    assert list(back.iter_messages()) == msgs
    scenes = list(back.iter_json(foxglove.SCENE_TOPIC))
    # truth at 0.00 .. 0.59 s, 10 Hz -> 0.0, 0.1, ..., 0.5 plus the final sample
    assert len(scenes) == 7
    sv = jsonschema.Draft202012Validator(json.loads(foxglove.scene_schema_bytes()))
    for _, s in scenes:
        sv.validate(s)
    assert back.channels[foxglove.SCENE_TOPIC].schema == foxglove.SCENE_SCHEMA_NAME
    assert back.schema_text(foxglove.SCENE_TOPIC) == foxglove.scene_schema_bytes()
    ev = jsonschema.Draft202012Validator(foxglove.EDGES_PLOT_SCHEMA)
    for _, e in back.iter_json(foxglove.EDGES_TOPIC):
        ev.validate(e)
    hv = jsonschema.Draft202012Validator(foxglove.H_PLOT_SCHEMA)
    for r in scenario.robot_ids():
        plots = list(back.iter_json(foxglove.h_topic(r)))
        assert len(plots) == 12
        for _, p in plots:
            hv.validate(p)


def test_stamp_of() -> None:
    msg = Pose(seq=1, stamp=12.345, sender="camera", robot="r1", x=0, y=0, phi=0)
    assert stamp_of(msg.model_dump_json().encode()) == 12.345
    assert stamp_of(b'{"x": 1}') is None


def test_inspect_summary(
    tmp_path: Path, scenario: Scenario, capsys: pytest.CaptureFixture[str]
) -> None:
    from analysis.inspect import InspectConfig, main

    msgs = _stream(scenario, steps=200)
    full = tmp_path / "run.mcap"
    _write(full, scenario, msgs, chunk_size=4096)
    assert main(InspectConfig(file=str(full))) == 0
    out = capsys.readouterr().out
    assert "scenario:   paper_s1" in out
    assert "finalised:  yes" in out
    assert f"messages:   {len(msgs)}" in out
    assert KEYS.truth() in out and "fleet.Truth" in out
    assert "0.000 .. 1.990 s" in out

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    # a cut-off file is summarised, and the exit code says it is incomplete (issue 12)
    assert main(InspectConfig(file=str(cut))) == RecordingIncompleteError.exit_code == 9
    captured = capsys.readouterr()
    assert "finalised:  NO" in captured.out
    assert "complete:   INCOMPLETE" in captured.out and "incomplete" in captured.err

    assert main(InspectConfig(file=str(tmp_path / "missing.mcap"))) == RecordingError.exit_code
    assert "cannot open recording" in capsys.readouterr().err
