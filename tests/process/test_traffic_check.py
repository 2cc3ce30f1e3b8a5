"""Independent check of the communication counts: a plain Zenoh subscriber counts every
message and byte on the run's key space `fleet/<run>/**` by category; report.json's
publication counts must agree exactly. The run is secured as a default run is, with routers
started by hand: `orchestrator.py access` writes the run's identities and policy, the test
opens the router from the generated router_config.json5 and subscribes under the observer
identity, and the run connects with `--connect ... --identities DIR`.

Metrics are excluded: each process snapshots its counters into the metrics message it is
about to publish, so that message cannot count itself."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from collections import defaultdict
from pathlib import Path

import pytest
import zenoh

from fleet.net import ZenohEndpoints, free_loopback_port, load_credentials, open_session
from fleet.wire.keys import Category, Keys, category_of

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.process


@pytest.mark.parametrize("scheme", ["leaders", "all_pairs"])
def test_report_counts_match_a_plain_subscriber(tmp_path: Path, scheme: str) -> None:
    port = free_loopback_port()
    ep = f"tcp/127.0.0.1:{port}"
    run_id = f"trafficcheck-{scheme.replace('_', '')}"
    keys = Keys(run_id)
    seen: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    unknown: list[str] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        cat = category_of(keys, key)
        n = len(sample.payload.to_bytes())
        with lock:
            if cat is None:
                unknown.append(key)
                return
            slot = seen[cat]
            slot[0] += 1
            slot[1] += n

    scenario = [str(ROOT / "scenarios" / "paper_s2.toml"), "--set", "duration_s=1.5",
                "--set", f"controller.inter_group={scheme}"]
    made = subprocess.run(
        [sys.executable, str(ROOT / "orchestrator.py"), "access", *scenario, "--run-id",
         run_id, "--out", str(tmp_path), "--listen", ep],
        cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    access = tmp_path / "zenoh"
    router = zenoh.open(zenoh.Config.from_file(str(access / "router_config.json5")))
    session = open_session(ZenohEndpoints(mode="client", connect=(ep,)),
                           load_credentials(access / "observer.json5"))
    try:
        sub = session.declare_subscriber(keys.everything(), on_sample)
        out = tmp_path / "run"
        proc = subprocess.run(
            [sys.executable, str(ROOT / "orchestrator.py"), "run", *scenario,
             "--connect", ep, "--identities", str(access),
             "--run-id", run_id, "--out", str(out), "--no-record", "--no-figures",
             "--no-progress"],
            cwd=ROOT, capture_output=True, text=True, timeout=180,
        )
        assert proc.returncode in (0, 4), proc.stdout + proc.stderr  # 4: goal not reached
        report = json.loads((out / "report.json").read_text())
        sub.undeclare()
    finally:
        session.close()
        router.close()

    by_cat = report["communication"]["by_category"]
    published = {c: (v["messages"], v["bytes"]) for c, v in by_cat.items() if "messages" in v}
    with lock:
        observed = {c: (v[0], v[1]) for c, v in seen.items() if c != Category.METRICS}
    assert not unknown
    expected_cats = {Category.TRUTH, Category.POSE, Category.STATE, Category.COMMAND,
                     Category.TELEMETRY, Category.CONTROL, Category.SHUTDOWN}
    # paper_s2's groups disseminate directly: round 0 of their centroid consensus rides in
    # the State (agents/robot.py), so no Consensus message of its own goes out
    expected_cats |= ({Category.ALL_PAIRS} if scheme == "all_pairs"
                      else {Category.ELLIPSE, Category.DISSEMINATION})
    assert set(observed) == expected_cats
    assert observed == published
    # every message reached at least its receivers' counters or was counted missing/dropped
    assert report["communication"]["inter_group"]["matches_expected"]
