"""A rogue Zenoh client next to a default (authenticated, access-controlled) lockstep fleet
of paper_s2, reaching the run's router on its `--listen` port as issue 13's attacker did:

- without credentials, or with a wrong password, it cannot open a session;
- with robot a2's own credentials (read from the run directory, as a compromised robot
  process would have them) it cannot publish a1's command or state, b1's ellipse for group
  g2, ground truth, control or a1's metrics, nor declare a1's liveliness token, nor read
  b1's state (b1 is not a2's graph neighbour);
- while it tries, every 50 ms through the run, the run's report is the same as that of a
  clean run (lockstep: goal, safety, QP, every message count), nothing is rejected (the
  forged messages never reached a process), and the observer identity, which reads the
  whole run, saw none of them but did see b1's state;
- no password of the run is in report.json, run.mcap, a log or the output.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from fleet.net import (
    Credentials,
    ZenohEndpoints,
    free_loopback_port,
    load_credentials,
    zenoh_config,
)
from fleet.wire.keys import Keys
from fleet.wire.messages import (
    Command,
    Control,
    Ellipse,
    EllipseState,
    ProcessMetrics,
    State,
    Truth,
    encode,
)
from tests.e2e.conftest import (
    ROOT,
    SCENARIOS,
    differences,
    run_orchestrator,
    strip_wall_clock,
)

pytestmark = pytest.mark.e2e

RUN_ID = "security-e2e"
ARGS = ("run", str(SCENARIOS / "paper_s2.toml"), "--set", "duration_s=6", "--no-figures",
        "--run-id", RUN_ID)
MARK = 987_654_321  # the seq of every forged message: found anywhere, it got through


def _session(ep: str, cred: Credentials | None) -> zenoh.Session:
    """A client session as the fleet opens one, failing at once instead of after 10 s of
    retries."""
    conf = zenoh_config(ZenohEndpoints(mode="client", connect=(ep,)), cred)
    conf.insert_json5("connect/timeout_ms", "0")
    return zenoh.open(conf)


def _forged(k: Keys) -> list[tuple[str, bytes]]:
    """(key, payload) of each forgery: well-formed messages that would matter if they
    arrived (issue 13's attacks)."""
    ell = EllipseState(group="g2", centre=(0.0, 0.0), a=0.6, b=0.4, theta=0.0)
    return [
        # far-future tick: never stale at the plant (issue 13)
        (k.command("g1", "a1"), encode(Command(seq=MARK, stamp=1.0, tick=10**6,
                                               sender="robot-a1", robot="a1", v=0.22,
                                               omega=0.0))),
        (k.state("g1", "a1"), encode(State(seq=MARK, stamp=1.0, tick=20,
                                           sender="robot-a1", robot="a1",
                                           point=(0.5, 0.5)))),
        (k.ellipse("g2"), encode(Ellipse(seq=MARK, stamp=1.0, tick=20, sender="robot-b1",
                                         ellipse=ell))),
        (k.truth(), encode(Truth(seq=MARK, stamp=1.0, tick=20, sender="plant",
                                 robots=["a1", "a2", "b1", "b2"],
                                 poses=[(0.0, 0.0, 0.0)] * 4, commands=[(0.0, 0.0)] * 4,
                                 final=True, goal_reached=True))),
        (k.control(), encode(Control(seq=MARK, stamp=0.0, sender="orchestrator",
                                     command="stop"))),
        (k.metrics("robot-a1"), encode(ProcessMetrics(
            seq=MARK, stamp=0.0, sender="robot-a1", name="robot-a1", role="robot", pid=1,
            traffic=[], samples={}, counters={"qp_solves": 10**6}))),
    ]


def _wait_access(out: Path, proc: subprocess.Popen[str], timeout_s: float = 60.0) -> Path:
    """The run's access folder, once the orchestrator has written it."""
    d = out / "zenoh"
    deadline = time.monotonic() + timeout_s
    pause = threading.Event()
    while not (d / "access.json").is_file():
        assert proc.poll() is None, "the run ended before writing its access files"
        assert time.monotonic() < deadline, "no access files"
        pause.wait(0.05)  # a file written by another process: nothing to wait on
    return d


def _passwords(d: Path) -> list[str]:
    return [load_credentials(f).password for f in sorted(d.glob("*.json5"))
            if f.name not in ("router_config.json5", "access_control.json5")]


def test_rogue_client_is_denied_and_changes_nothing(tmp_path: Path) -> None:
    clean = run_orchestrator(tmp_path / "clean", *ARGS)
    assert clean.code in (0, 4), clean.stderr[-2000:]
    k = Keys(RUN_ID)
    port = free_loopback_port()
    ep = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "attacked"
    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "orchestrator.py"), *ARGS, "--out", str(out),
         "--no-progress", "--listen", ep],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen: list[tuple[str, bytes]] = []
    stolen: list[bytes] = []
    lock = threading.Lock()
    refused: list[str] = []
    try:
        d = _wait_access(out, proc)
        a2 = load_credentials(d / "robot-a2.json5")
        observer = rogue = None
        deadline = time.monotonic() + 60
        while rogue is None:  # the router may not listen yet
            try:
                observer = _session(ep, load_credentials(d / "observer.json5"))
                rogue = _session(ep, a2)
            except zenoh.ZError:
                assert time.monotonic() < deadline and proc.poll() is None
                threading.Event().wait(0.1)
        for who in (None, Credentials("robot-a2", "guessed"), Credentials("mallory", "x")):
            try:
                _session(ep, who).close()
            except zenoh.ZError:
                refused.append(str(who.user if who else None))

        def witness(s: zenoh.Sample) -> None:
            with lock:
                seen.append((str(s.key_expr), s.payload.to_bytes()))

        def steal(s: zenoh.Sample) -> None:
            with lock:
                stolen.append(s.payload.to_bytes())

        assert observer is not None
        observer.declare_subscriber(k.everything(), witness)
        rogue.declare_subscriber(k.state("g2", "b1"), steal)  # not a neighbour of a2
        rogue.liveliness().declare_token(k.alive("robot-a1"))  # a1's token
        forged = _forged(k)
        tick = threading.Event()
        while proc.poll() is None:
            for key, payload in forged:
                rogue.put(key, payload)
            tick.wait(0.05)  # the attack's own pace
        rogue.close()
        observer.close()
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert refused == ["None", "robot-a2", "mallory"]
    assert proc.returncode == clean.code, stderr[-2000:]
    attacked = json.loads((out / "report.json").read_text())
    # the recording's message count includes the timing-dependent shutdown handshake; what
    # it holds is checked below (the recorder reads everything: no forgery in it)
    before, after = (strip_wall_clock({**r, "recording": None}) for r in (clean.report,
                                                                           attacked))
    diffs = differences(before, after)
    assert not diffs, diffs
    mcap = (out / "run.mcap").read_bytes()
    assert str(MARK).encode() not in mcap
    assert attacked["rejected"]["total"] == 0
    with lock:
        assert any(key == k.state("g2", "b1") for key, _ in seen)  # there was data to steal
        assert stolen == []
        marked = [key for key, p in seen if str(MARK).encode() in p]
    assert marked == []
    # secrets: only in the 0600 files of the run's access folder
    passwords = _passwords(d)
    assert len(passwords) == 11
    texts = [stdout, stderr, (out / "report.json").read_text(),
             *(f.read_text(errors="replace") for f in (out / "logs").glob("*.log"))]
    for pw in passwords:
        assert not any(pw in t for t in texts)
        assert pw.encode() not in mcap
