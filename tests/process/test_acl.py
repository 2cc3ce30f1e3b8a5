"""The generated access policy on a real Zenoh router (loopback): who may open a session,
and which puts, subscriptions and liveliness tokens each identity's rules let through.

Each denial is checked against a witness that sees what the router forwards: an allowed
receiver (or the observer identity, which reads the whole run) gets the allowed message
sent in the same breath, so a denied one that is not seen was stopped by the router, not
lost by the test."""

from __future__ import annotations

import json
import os
import stat
import threading
from collections import defaultdict
from pathlib import Path

import pytest
import zenoh

from fleet.errors import ConfigError
from fleet.net import (
    Credentials,
    ZenohEndpoints,
    free_loopback_port,
    load_credentials,
    open_session,
    zenoh_config,
)
from fleet.scenario import load_scenario
from fleet.wire.keys import Keys
from orchestration.security import load_access, write_access

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.process
RUN = "acltest"
WAIT_S = 5.0


class Inbox:
    """Samples received per key, with an event per key to wait on."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.got: dict[str, list[bytes]] = defaultdict(list)
        self.events: dict[str, threading.Event] = defaultdict(threading.Event)

    def __call__(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self.lock:
            self.got[key].append(sample.payload.to_bytes())
            ev = self.events[key]
        ev.set()

    def wait(self, key: str) -> bool:
        with self.lock:
            ev = self.events[key]
        return ev.wait(WAIT_S)

    def has(self, key: str, payload: bytes) -> bool:
        with self.lock:
            return payload in self.got.get(key, [])


@pytest.fixture
def fleet_net(tmp_path: Path):
    """A router under the policy of paper_s2 (run RUN) and a way to open clients."""
    sc = load_scenario(ROOT / "scenarios" / "paper_s2.toml")
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    access = write_access(sc, Keys(RUN), tmp_path, (ep,))
    router = open_session(ZenohEndpoints(mode="router", listen=(ep,)), access=access.router)
    sessions: list[zenoh.Session] = [router]

    def client(name: str | None, password: str | None = None) -> zenoh.Session:
        cred = None
        if name is not None:
            cred = access.credentials(name)
            if password is not None:
                cred = Credentials(name, password)
        s = open_session(ZenohEndpoints(mode="client", connect=(ep,)), cred)
        sessions.append(s)
        return s

    yield access, client
    for s in reversed(sessions):
        s.close()


def test_access_files_are_private_and_load_back(tmp_path: Path) -> None:
    sc = load_scenario(ROOT / "scenarios" / "paper_s2.toml")
    access = write_access(sc, Keys(RUN), tmp_path)
    assert stat.S_IMODE(os.stat(access.dir).st_mode) == 0o700
    secrets_files = [*access.identities.values(), access.dir / "passwords.txt",
                     access.dir / "router_config.json5"]
    for f in secrets_files:
        assert stat.S_IMODE(os.stat(f).st_mode) == 0o600, f
    names = {"robot-a1", "robot-a2", "robot-b1", "robot-b2", "plant", "camera", "recorder",
             "orchestrator", "inject", "observer", "router"}
    assert set(access.identities) == names
    passwords = {load_credentials(p).password for p in access.identities.values()}
    assert len(passwords) == len(names)  # one each
    policy = (access.dir / "access_control.json5").read_text()
    assert not any(p in policy for p in passwords)
    again = load_access(tmp_path, RUN)
    assert again.identities == access.identities
    with pytest.raises(ConfigError, match="made for run id 'acltest', not 'other'"):
        load_access(tmp_path, "other")
    # a new run, new passwords
    assert load_credentials(write_access(sc, Keys(RUN), tmp_path / "b").identities[
        "plant"]).password != load_credentials(access.identities["plant"]).password


def _open_once(ep: str, cred: Credentials | None) -> zenoh.Session:
    """A client session as the fleet opens one, without its 10 s of retries (a refused
    session would take that long to fail)."""
    conf = zenoh_config(ZenohEndpoints(mode="client", connect=(ep,)), cred)
    conf.insert_json5("connect/timeout_ms", "0")
    return zenoh.open(conf)


def test_no_or_wrong_credentials_cannot_open_a_session(fleet_net) -> None:
    access, _ = fleet_net
    ep = json.loads((access.dir / "router_config.json5").read_text())["listen"]["endpoints"][0]
    real = access.credentials("robot-a1")
    for cred in (None, Credentials("robot-a1", "not-the-password"),
                 Credentials("mallory", "x")):  # mallory: not in the dictionary
        with pytest.raises(zenoh.ZError):
            _open_once(ep, cred)
    _open_once(ep, real).close()  # the real identity opens


def test_each_identity_writes_and_reads_only_what_the_design_says(fleet_net) -> None:
    _, client = fleet_net
    k = Keys(RUN)
    rogue = client("robot-a2")  # a process with a2's credentials
    a1, b1, plant = client("robot-a1"), client("robot-b1"), client("plant")
    camera, orch = client("camera"), client("orchestrator")
    seen = Inbox()
    client("observer").declare_subscriber(k.everything(), seen)
    mine, theirs = Inbox(), Inbox()
    a1.declare_subscriber(k.state("g1", "a2"), mine)          # a1 is a2's neighbour
    b1.declare_subscriber(k.state("g1", "a2"), theirs)        # b1 is not: denied
    rogue.declare_subscriber(k.state("g2", "b1"), theirs)     # a2 reading b1: denied
    plant.declare_subscriber(k.command("g1", "a1"), theirs)
    a1.declare_subscriber(k.ellipse("g2"), theirs)
    camera.declare_subscriber(k.truth(), theirs)
    a1.declare_subscriber(k.control(), theirs)
    orch.declare_subscriber(f"{k.root}/metrics/*", theirs)
    forged = b"forged"
    denied_puts = [k.command("g1", "a1"), k.state("g1", "a1"), k.ellipse("g2"), k.truth(),
                   k.control(), k.ack(), k.metrics("robot-a1"), k.pose("g1", "a2")]
    own = k.state("g1", "a2")
    deadline_ok = False
    for _ in range(20):  # the declarations reach the router asynchronously
        for key in denied_puts:
            rogue.put(key, forged)
        rogue.put(own, b"own")
        b1.put(k.state("g2", "b1"), b"b1")
        if seen.wait(own) and mine.wait(own) and seen.wait(k.state("g2", "b1")):
            deadline_ok = True
            break
    assert deadline_ok, "the allowed puts never arrived: the witness is broken"
    assert mine.has(own, b"own") and seen.has(own, b"own")
    for key in denied_puts:
        assert not seen.has(key, forged), f"{key} written with robot-a2's credentials"
    with theirs.lock:
        assert dict(theirs.got) == {}, "a denied subscription received data"


def test_liveliness_tokens_are_per_identity(fleet_net) -> None:
    _, client = fleet_net
    k = Keys(RUN)
    plant = client("plant")
    tokens = Inbox()
    plant.liveliness().declare_subscriber(k.alive_all(), tokens)
    rogue = client("robot-a2")
    rogue.liveliness().declare_token(k.alive("robot-a1"))  # another's: denied
    rogue.liveliness().declare_token(k.alive("robot-a2"))
    assert tokens.wait(k.alive("robot-a2"))
    assert not tokens.events[k.alive("robot-a1")].is_set()


def test_a_robots_one_wildcard_liveliness_watch_sees_robots_only(fleet_net) -> None:
    """agents/peers.py watches every robot with one subscriber on alive/robot-$*: the
    policy lets it through (robots' tokens arrive) and still denies it the services'."""
    _, client = fleet_net
    k = Keys(RUN)
    a1 = client("robot-a1")
    tokens = Inbox()
    a1.liveliness().declare_subscriber(k.alive("robot-$*"), tokens)
    witness = Inbox()
    client("observer").liveliness().declare_subscriber(k.alive_all(), witness)
    client("robot-b1").liveliness().declare_token(k.alive("robot-b1"))
    client("plant").liveliness().declare_token(k.alive("plant"))
    assert tokens.wait(k.alive("robot-b1"))
    assert witness.wait(k.alive("plant"))  # the plant's token exists...
    assert not tokens.events[k.alive("plant")].is_set()  # ...and is no robot's


def test_area_sharing_grants_cell_keys_per_group(tmp_path: Path) -> None:
    """With controller.ellipse_sharing = "area" a robot may put its own group's ellipse
    into any cell and read every group's cells, by two wildcard rules; another group's
    cell key stays closed to it."""
    sc = load_scenario(ROOT / "scenarios" / "paper_s2.toml", ["controller.ellipse_sharing=area"])
    ep = f"tcp/127.0.0.1:{free_loopback_port()}"
    access = write_access(sc, Keys(RUN), tmp_path, (ep,))
    router = open_session(ZenohEndpoints(mode="router", listen=(ep,)), access=access.router)
    sessions = [router]
    try:
        def client(name: str) -> zenoh.Session:
            s = open_session(ZenohEndpoints(mode="client", connect=(ep,)),
                             access.credentials(name))
            sessions.append(s)
            return s

        k = Keys(RUN)
        a1, b1 = client("robot-a1"), client("robot-b1")
        got = Inbox()
        b1.declare_subscriber(k.ellipse_cell_any(-1, 3), got)
        mine, forged = k.ellipse_cell(-1, 3, "g1"), k.ellipse_cell(-1, 3, "g2")
        for _ in range(20):  # the subscription reaches the router asynchronously
            a1.put(forged, b"forged")
            a1.put(mine, b"mine")
            if got.wait(mine):
                break
        assert got.has(mine, b"mine")
        assert not got.has(forged, b"forged"), "a1 wrote g2's cell key"
    finally:
        for s in reversed(sessions):
            s.close()


def test_two_routers_of_a_run_carry_its_traffic_under_its_policy(tmp_path: Path) -> None:
    """Routers on two hosts (here two on loopback) started from the generated configs, the
    second connected to the first: a1 on one, a2 and the plant on the other; a1's state
    crosses, robot-a2's forgeries sent through the other router do not."""
    sc = load_scenario(ROOT / "scenarios" / "paper_s2.toml")
    k = Keys(RUN)
    ea, eb = (f"tcp/127.0.0.1:{free_loopback_port()}" for _ in range(2))
    access = write_access(sc, k, tmp_path, (ea,), routers=2)
    first = zenoh.Config.from_file(str(access.dir / "router_config.json5"))
    second = zenoh.Config.from_file(str(access.dir / "router_config-2.json5"))
    second.insert_json5("listen/endpoints", json.dumps([eb]))
    second.insert_json5("connect/endpoints", json.dumps([ea]))
    sessions = [zenoh.open(first), zenoh.open(second)]
    try:
        def client(ep: str, name: str) -> zenoh.Session:
            s = open_session(ZenohEndpoints(mode="client", connect=(ep,)),
                             access.credentials(name))
            sessions.append(s)
            return s

        a1, a2, rogue, plant = (client(eb, "robot-a1"), client(ea, "robot-a2"),
                                client(eb, "robot-a2"), client(ea, "plant"))
        got, forged = Inbox(), Inbox()
        a2.declare_subscriber(k.state("g1", "a1"), got)
        plant.declare_subscriber(k.command("g1", "a1"), forged)
        for _ in range(20):
            rogue.put(k.state("g1", "a1"), b"forged")
            rogue.put(k.command("g1", "a1"), b"forged")
            a1.put(k.state("g1", "a1"), b"real")
            if got.wait(k.state("g1", "a1")):
                break
        assert got.has(k.state("g1", "a1"), b"real"), "nothing crossed the routers"
        assert not got.has(k.state("g1", "a1"), b"forged")
        with forged.lock:
            assert dict(forged.got) == {}
    finally:
        for s in reversed(sessions):
            s.close()
