"""The recorder as a real OS process on a loopback Zenoh router started by the test."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import zenoh

from fleet.net import ZenohEndpoints, free_loopback_port, open_session
from fleet.scenario import Scenario, load_scenario
from fleet.wire.keys import Category, Keys, category_of, qos
from fleet.wire.messages import Command, Control, Message, Pose, Telemetry, Truth, encode
from recorder import foxglove, frames
from recorder.mcap_io import read_recording

pytestmark = [pytest.mark.process, pytest.mark.timeout(20)]

ROOT = Path(__file__).resolve().parents[2]
UP_TIMEOUT_S = 10.0


@dataclass
class Router:
    session: zenoh.Session
    endpoint: str


@pytest.fixture
def router() -> Iterator[Router]:
    port = free_loopback_port()
    ep = f"tcp/127.0.0.1:{port}"
    session = open_session(ZenohEndpoints(mode="router", listen=(ep,)))
    try:
        yield Router(session, ep)
    finally:
        session.close()


@pytest.fixture
def children() -> Iterator[list[subprocess.Popen[bytes]]]:
    procs: list[subprocess.Popen[bytes]] = []
    yield procs
    for p in procs:
        if p.poll() is None:
            p.kill()
        with contextlib.suppress(Exception):
            p.wait(timeout=5)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(ROOT / "scenarios" / "paper_s1.toml")


def _start_recorder(
    router: Router,
    children: list[subprocess.Popen[bytes]],
    tmp_path: Path,
    scenario: Scenario,
    run: str,
    extra: tuple[str, ...] = (),
) -> tuple[subprocess.Popen[bytes], Path]:
    scn_file = tmp_path / "scenario.json"
    scn_file.write_text(scenario.model_dump_json())
    out = tmp_path / "rec"
    up = threading.Event()
    alive_key = Keys(run).alive("recorder")

    def on_token(sample: zenoh.Sample) -> None:
        if str(sample.key_expr) == alive_key and sample.kind == zenoh.SampleKind.PUT:
            up.set()

    sub = router.session.liveliness().declare_subscriber(alive_key, on_token, history=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "recorder",
            "--run",
            run,
            "--scenario-json",
            str(scn_file),
            "--connect",
            router.endpoint,
            "--out",
            str(out),
            *extra,
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    children.append(proc)
    ok = up.wait(UP_TIMEOUT_S)
    sub.undeclare()
    if not ok:
        proc.kill()
        output = proc.communicate(timeout=5)[0].decode(errors="replace")
        pytest.fail(f"recorder did not declare liveliness in {UP_TIMEOUT_S} s:\n{output}")
    return proc, out / "run.mcap"


class Feed:
    """Publishes a message stream from the test's session with the fleet QoS."""

    def __init__(self, session: zenoh.Session) -> None:
        self._session = session
        self._pubs: dict[str, zenoh.Publisher] = {}

    def put(self, key: str, category: Category, msg: Message) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            q = qos(category)
            pub = self._session.declare_publisher(
                key,
                priority=q.priority,
                congestion_control=q.congestion_control,
                express=q.express,
            )
            self._pubs[key] = pub
        pub.put(encode(msg))

    def close(self) -> None:
        for p in self._pubs.values():
            p.undeclare()


def _stream(scn: Scenario, keys: Keys, steps: int) -> Iterator[tuple[str, Category, Message]]:
    robots = scn.robot_ids()
    for s in range(steps):
        t = s / 100
        poses = [
            (scn.robot_by_id(r).start[0] + 0.002 * s, scn.robot_by_id(r).start[1], 0.0)
            for r in robots
        ]
        yield (
            keys.truth(),
            Category.TRUTH,
            Truth(
                seq=s,
                stamp=t,
                tick=s // 5,
                sender="plant",
                robots=robots,
                poses=poses,
                commands=[(0.2, 0.0)] * len(robots),
                control_tick=s % 5 == 0,
            ),
        )
        if s % 5:
            continue
        for r in robots:
            g = scn.group_of(r).id
            k = s // 5
            x, y, phi = poses[robots.index(r)]
            yield (
                keys.pose(g, r),
                Category.POSE,
                Pose(seq=k, stamp=t, tick=k, sender="camera", robot=r, x=x, y=y, phi=phi),
            )
            yield (
                keys.command(g, r),
                Category.COMMAND,
                Command(seq=k, stamp=t, tick=k, sender=f"robot-{r}", robot=r, v=0.2, omega=0.0),
            )
            yield (
                keys.telemetry(g, r),
                Category.TELEMETRY,
                Telemetry(
                    seq=k,
                    stamp=t,
                    tick=k,
                    sender=f"robot-{r}",
                    robot=r,
                    status="optimal",
                    u=(0.2, 0.0),
                    u_nominal=(0.2, 0.0),
                    slack=0.0,
                    h={"formation": [0.01, 0.02], "obstacle": [0.4]},
                    solve_time_us=40.0,
                    point=(x, y),
                ),
            )


def _stop(feed: Feed, keys: Keys) -> None:
    feed.put(
        keys.control(),
        Category.CONTROL,
        Control(seq=0, stamp=0.0, sender="orchestrator", command="stop"),
    )


def _metrics_listener(
    session: zenoh.Session, keys: Keys
) -> tuple[threading.Event, list[bytes], zenoh.Subscriber]:
    """Collects the recorder's ProcessMetrics; the caller keeps the subscriber alive."""
    got = threading.Event()
    box: list[bytes] = []

    def cb(sample: zenoh.Sample) -> None:
        box.append(sample.payload.to_bytes())
        got.set()

    sub = session.declare_subscriber(keys.metrics("recorder"), cb)
    return got, box, sub


def _feed_and_stop(
    router: Router, proc: subprocess.Popen[bytes], scenario: Scenario, keys: Keys, ticks: int
) -> tuple[list[tuple[str, Message]], list[bytes]]:
    """Publish `ticks` ticks of the stream to a running recorder, stop it, wait for its exit
    (code 0) and its final metrics; returns what was sent and the metrics payloads."""
    got_metrics, metrics, metrics_sub = _metrics_listener(router.session, keys)
    feed = Feed(router.session)
    sent: list[tuple[str, Message]] = []
    for key, cat, msg in _stream(scenario, keys, ticks):
        feed.put(key, cat, msg)
        sent.append((key, msg))
    _stop(feed, keys)
    assert proc.wait(timeout=10) == 0, proc.communicate()[0].decode(errors="replace")
    feed.close()
    assert got_metrics.wait(5), "recorder published no metrics"
    metrics_sub.undeclare()
    return sent, metrics


def test_records_every_message_and_finalises_on_stop(
    router: Router, children: list[subprocess.Popen[bytes]], tmp_path: Path, scenario: Scenario
) -> None:
    run = "rec1"
    keys = Keys(run)
    proc, path = _start_recorder(router, children, tmp_path, scenario, run)
    sent, metrics = _feed_and_stop(router, proc, scenario, keys, 150)

    rec = read_recording(path)
    assert rec.finalised and rec.run == run and rec.scenario_name == scenario.name
    fleet_msgs = [(t, m) for t, m in rec.iter_messages() if not isinstance(m, Control)]
    # Per key, order is preserved end to end; across keys Zenoh may interleave.
    for key in {k for k, _ in sent}:
        assert [m for t, m in fleet_msgs if t == key] == [m for k, m in sent if k == key], key
    assert len(fleet_msgs) == len(sent)
    counts = rec.counts_by_category
    for cat in (Category.TRUTH, Category.POSE, Category.COMMAND, Category.TELEMETRY):
        assert counts[cat] == sum(1 for k, _ in sent if category_of(keys, k) == cat)
    assert counts[Category.CONTROL] == 1

    sv = jsonschema.Draft202012Validator(json.loads(foxglove.scene_schema_bytes()))
    scenes = list(rec.iter_json(foxglove.SCENE_TOPIC))
    assert len(scenes) >= 14  # 1.5 s of sim time at 10 Hz
    for _, s in scenes:
        sv.validate(s)
    hv = jsonschema.Draft202012Validator(foxglove.H_PLOT_SCHEMA)
    for r in scenario.robot_ids():
        plots = list(rec.iter_json(foxglove.h_topic(r)))
        assert len(plots) == 30
        for _, p in plots:
            hv.validate(p)
    # frame transforms and speeds alongside each scene, stamped like the scene's entities
    tv = jsonschema.Draft202012Validator(frames.TF_SCHEMA)
    tfs = list(rec.iter_json(frames.TF_TOPIC))
    assert len(tfs) == len(scenes)
    for (log_ns, tf), (_, scene) in zip(tfs, scenes, strict=True):
        tv.validate(tf)
        assert [t["child_frame_id"] for t in tf["transforms"]] == [
            frames.robot_frame(r) for r in scenario.robot_ids()]
        stamp = tf["transforms"][0]["timestamp"]
        assert stamp == scene["entities"][0]["timestamp"]
        assert stamp["sec"] * 10**9 + stamp["nsec"] == log_ns
    spv = jsonschema.Draft202012Validator(frames.SPEED_SCHEMA)
    for r in scenario.robot_ids():
        speeds = list(rec.iter_json(frames.speed_topic(r)))
        assert len(speeds) == len(scenes)
        for _, p in speeds:
            spv.validate(p)

    final = json.loads(metrics[-1])
    assert final["name"] == "recorder"
    assert final["extra"]["recorded"][Category.TRUTH]["messages"] == 150

    # log time = simulated time (the live view's clock), the receive times kept as a range
    truth_key = keys.truth()
    raws = [r for r in rec.iter_raw() if r.topic == truth_key]
    assert [r.log_time for r in raws] == [round(json.loads(r.data)["stamp"] * 1e9)
                                          for r in raws]
    assert rec.metadata["recording"]["log_time"] == "sim"
    assert rec.metadata["run"]["log_time"] == "sim"
    assert 0.0 < rec.wall_duration_s < 60.0
    assert rec.log_end_ns <= round(rec.sim_end_s * 1e9)  # type: ignore[operator]


def test_log_time_wall_keeps_the_receive_times(
    router: Router, children: list[subprocess.Popen[bytes]], tmp_path: Path, scenario: Scenario
) -> None:
    run = "rec1w"
    keys = Keys(run)
    t0 = time.time_ns()
    proc, path = _start_recorder(router, children, tmp_path, scenario, run,
                                 ("--log-time", "wall"))
    _feed_and_stop(router, proc, scenario, keys, 20)
    rec = read_recording(path)
    assert rec.finalised and rec.metadata["recording"]["log_time"] == "wall"
    raws = [r for r in rec.iter_raw() if r.topic == keys.truth()]
    assert len(raws) == 20
    assert all(t0 <= r.log_time <= time.time_ns() for r in raws)
    assert rec.wall_duration_s == pytest.approx((rec.log_end_ns - rec.log_start_ns) / 1e9)


def test_discard_intake_receives_everything_and_records_nothing(
    router: Router, children: list[subprocess.Popen[bytes]], tmp_path: Path, scenario: Scenario
) -> None:
    # the benchmark's "subscription alone" arm: the stream reaches the recorder (Zenoh
    # delivers to its subscriber: the publisher sees it matched), and nothing is written
    run = "rec_discard"
    keys = Keys(run)
    proc, path = _start_recorder(router, children, tmp_path, scenario, run,
                                 ("--intake", "discard"))
    probe = router.session.declare_publisher(keys.truth())
    status: Any = probe.matching_status  # typed bool by the stubs, a MatchingStatus at run time
    assert status.matching, "the discarding recorder is not subscribed"
    probe.undeclare()
    _, metrics = _feed_and_stop(router, proc, scenario, keys, 50)
    rec = read_recording(path)
    assert rec.finalised and rec.run == run
    assert rec.message_count == 0
    final = json.loads(metrics[-1])
    assert final["counters"]["recorded_messages"] == 0


def test_sigterm_mid_stream_leaves_a_readable_file(
    router: Router, children: list[subprocess.Popen[bytes]], tmp_path: Path, scenario: Scenario
) -> None:
    run = "rec2"
    keys = Keys(run)
    proc, path = _start_recorder(router, children, tmp_path, scenario, run)
    feed = Feed(router.session)
    stop = threading.Event()
    sent = [0]

    def pump() -> None:
        for key, cat, msg in _stream(scenario, keys, 100_000):
            if stop.is_set():
                return
            feed.put(key, cat, msg)
            sent[0] += 1

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    deadline = time.monotonic() + 5
    while sent[0] < 2000 and time.monotonic() < deadline:
        time.sleep(0.01)  # waiting for the publisher thread's progress, not for the recorder
    proc.send_signal(signal.SIGTERM)
    code = proc.wait(timeout=10)
    stop.set()
    th.join(timeout=5)
    feed.close()
    assert code == 0, proc.communicate()[0].decode(errors="replace")
    rec = read_recording(path)
    assert rec.finalised
    n = rec.counts_by_category.get(Category.TRUTH, 0)
    assert n > 100
    truths = [m for _, m in rec.iter_messages(category=Category.TRUTH)]
    assert [m.seq for m in truths] == list(range(len(truths)))  # a gap-free prefix


def test_other_process_dying_does_not_stop_the_recorder(
    router: Router, children: list[subprocess.Popen[bytes]], tmp_path: Path, scenario: Scenario
) -> None:
    """SIGKILL a different fleet process (a Zenoh client publishing truth); the recorder keeps
    recording and still finalises on Control(stop)."""
    run = "rec3"
    keys = Keys(run)
    proc, path = _start_recorder(router, children, tmp_path, scenario, run)
    script = (
        "import sys, time\n"
        "from fleet.wire.keys import Category, Keys, category_of, qos\n"
        "from fleet.wire.messages import Truth, encode\n"
        "from fleet.net import ZenohEndpoints, open_session\n"
        "s = open_session(ZenohEndpoints(mode='client', connect=(sys.argv[1],)))\n"
        "q = qos(Category.TRUTH)\n"
        "p = s.declare_publisher(Keys(sys.argv[2]).truth(), priority=q.priority,\n"
        "    congestion_control=q.congestion_control, express=q.express)\n"
        "i = 0\n"
        "while True:\n"
        "    p.put(encode(Truth(seq=i, stamp=i/100, sender='plant', robots=['r1'],\n"
        "        poses=[(0.0, 0.0, 0.0)], commands=[(0.0, 0.0)])))\n"
        "    if i == 20: print('going', flush=True)\n"
        "    i += 1\n"
        "    time.sleep(0.002)\n"
    )
    victim = subprocess.Popen(
        [sys.executable, "-c", script, router.endpoint, run],
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    children.append(victim)
    assert victim.stdout is not None
    assert victim.stdout.readline().strip() == b"going"
    victim.kill()
    victim.wait(timeout=5)
    assert proc.poll() is None, "recorder exited when another process died"
    feed = Feed(router.session)
    after = Truth(  # a new plant's first truth (a recorder that subscribes records only
        seq=0,      # what the key's writer, the plant, sends: recorder.screen)
        stamp=9.0,
        sender="plant",
        robots=["r1"],
        poses=[(0.0, 0.0, 0.0)],
        commands=[(0.0, 0.0)],
    )
    feed.put(keys.truth(), Category.TRUTH, after)
    _stop(feed, keys)
    assert proc.wait(timeout=10) == 0
    feed.close()
    rec = read_recording(path)
    assert rec.finalised
    truths = [m for _, m in rec.iter_messages(category=Category.TRUTH)]
    assert len(truths) >= 21
    assert truths[-1] == after


@pytest.mark.parametrize(
    ("sched", "nice", "expected"),
    [("idle", 10, "idle"), ("nice", 5, "nice+5"), ("nice", 0, "unchanged")],
)
def test_lower_priority_takes_effect_in_a_fresh_process(
    sched: str, nice: int, expected: str
) -> None:
    """The recorder lowers its own priority before any thread starts; checked in a child
    process (the test process must keep its own)."""
    code = (
        "import os, sys; from recorder.process import lower_priority;"
        f"got = lower_priority({sched!r}, {nice});"
        "print(got, os.sched_getscheduler(0) == os.SCHED_IDLE, os.nice(0))"
    )
    base_nice = os.nice(0)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.split()
    assert out[0] == expected
    assert out[1] == str(expected == "idle")
    assert int(out[2]) == base_nice + (nice if expected.startswith("nice") else 0)
