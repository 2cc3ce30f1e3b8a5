"""Shared helpers of the end-to-end tier: run `orchestrator.py` as a user would."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"

# Fields of report.json that depend on the wall clock or the OS, not on the simulation.
WALL_CLOCK_FIELDS = {"wall_time_s", "startup_s", "run_wall_s", "processes", "run_id",
                     "solve_time_us", "control_latency_ms", "lockstep_wait_s", "cpu_s",
                     "detection_latency_s", "paths", "out_dir", "figures", "memory",
                     "realtime_factor"}


@dataclass
class Run:
    code: int
    stdout: str
    stderr: str
    out: Path

    @property
    def report(self) -> dict[str, Any]:
        return json.loads((self.out / "report.json").read_text())


def run_orchestrator(out: Path, *args: str, timeout: float = 600.0) -> Run:
    """`python orchestrator.py run ...` in a subprocess; never raises on a non-zero exit."""
    cmd = [sys.executable, str(ROOT / "orchestrator.py"), *args]
    if args and args[0] == "run":
        cmd += ["--out", str(out), "--no-progress"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    return Run(p.returncode, p.stdout, p.stderr, out)


# Categories whose payloads carry wall-clock measurements (telemetry: solve times; metrics:
# latency samples), so their byte counts (not their message counts) vary between runs.
WALL_CLOCK_PAYLOADS = ("telemetry", "metrics")
# The shutdown handshake (acks of final metrics) happens after the run; how many acks reach
# each process before it exits depends on timing, so it is left out of comparisons.
AFTER_THE_RUN = ("shutdown",)
# The plant's final Truth races with the camera's stop: whether the camera receives it is
# timing (seen: 121 vs 120 deliveries between two identical lockstep runs), so only the
# sender's count of this category is compared.
LAST_TICK_RACES = ("ground_truth",)


def strip_wall_clock(obj: Any, _top: bool = True) -> Any:
    """A copy of a report without the fields that legitimately differ between two runs."""
    if _top and isinstance(obj, dict) and "communication" in obj:
        obj = dict(obj)
        comm = dict(obj["communication"])
        comm["by_category"] = {
            c: ({k: v for k, v in d.items() if "bytes" not in k}
                if c in WALL_CLOCK_PAYLOADS else
                {k: v for k, v in d.items() if "delivered" not in k}
                if c in LAST_TICK_RACES else d)
            for c, d in comm["by_category"].items() if c not in AFTER_THE_RUN
        }
        # totals include the handshake: compare the per-category figures instead
        comm.pop("total", None)
        comm.pop("per_second", None)
        comm["by_edge"] = {e: {k: v for k, v in d.items()
                               if k != "bytes" and not any(a in k for a in AFTER_THE_RUN)
                               and k not in LAST_TICK_RACES}
                           for e, d in comm.get("by_edge", {}).items()}
        obj["communication"] = comm
    if isinstance(obj, dict):
        return {k: strip_wall_clock(v, False) for k, v in obj.items()
                if k not in WALL_CLOCK_FIELDS}
    if isinstance(obj, list):
        return [strip_wall_clock(v, False) for v in obj]
    return obj


def differences(a: Any, b: Any, path: str = "") -> list[str]:
    """Every path at which two JSON-like values differ, with both values (for messages)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b), key=str)
                for d in differences(a.get(k), b.get(k), f"{path}/{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True))
                for d in differences(x, y, f"{path}[{i}]")]
    return [] if a == b else [f"{path}: {str(a)[:200]} != {str(b)[:200]}"]


# Camera noise (sigma per axis) moves a believed distance by up to ~3 sqrt(2) sigma; the CBF
# works on believed positions, so ground truth may leave a band by that much: formation
# h = (a + eps)^2 - d^2 changes by 2 (a + eps) delta [m^2], an obstacle's h = |p - c|^2 - R^2
# by 2 R delta [m^2]; group avoidance gets no allowance.
CAMERA_SIGMA_M = 0.002


def beyond_noise(report: dict[str, Any], scenario: str,
                 sigma: float = CAMERA_SIGMA_M) -> list[dict[str, Any]]:
    """Violation episodes of a report deeper than camera noise can explain."""
    from fleet.scenario import load_scenario

    delta = 3 * 2**0.5 * sigma
    sc = load_scenario(SCENARIOS / scenario)
    a_max = max(max(g.distances or [0.0]) + g.epsilon for g in sc.groups)
    r_max = max((o.radius or 0.0 for o in sc.obstacles), default=0.0)
    tol = {"formation": 2 * a_max * delta, "obstacle": 2 * r_max * delta,
           "group": 0.0, "boundary": delta}
    return [v for v in report["safety"]["violations"] if v["worst"] < -tol[v["family"]]]


@pytest.fixture
def run_fleet(tmp_path: Path):  # type: ignore[no-untyped-def]
    counter = iter(range(1000))

    def _run(*args: str, timeout: float = 600.0) -> Run:
        return run_orchestrator(tmp_path / f"run{next(counter)}", *args, timeout=timeout)

    return _run
