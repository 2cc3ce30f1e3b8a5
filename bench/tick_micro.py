"""In-process timings of the per-tick pieces of the plant and the camera (bench_tick
--micro), paper_s1's sizes (4 robots, 5 plant steps and one Truth with 4 substeps per
control tick), old way (base revision 9e19987) vs this one, and
what a fixed-layout binary Truth would cost against today's JSON (a proposal: the wire
format is not changed here)."""

from __future__ import annotations

import math
import struct
import timeit
from collections.abc import Callable

import numpy as np
import pydantic_core
from pydantic import BaseModel, ConfigDict

from fleet.geometry import lookahead_points
from fleet.scenario import Scenario, load_scenario
from fleet.wire.checks import Bounds, truth_values
from fleet.wire.messages import Pose, Truth, decode_or_reason, encode
from plant_sim.dynamics import Unicycle, saturate, step_unicycle
from plant_sim.process import pose_blocks, pose_rows


def _us(*fns: Callable[[], object], number: int = 200, rounds: int = 40) -> list[float]:
    """Per-call time [us] of each of `fns`: the best of `rounds` short runs, the functions
    interleaved run by run (on this shared machine a minimum of short, alternated runs is
    what stays put from one invocation to the next)."""
    best = [math.inf] * len(fns)
    for _ in range(rounds):
        for i, fn in enumerate(fns):
            best[i] = min(best[i], timeit.timeit(fn, number=number) / number * 1e6)
    return best


def _old_saturate(u: np.ndarray, v_max: float, w_max: float) -> np.ndarray:
    out = np.nan_to_num(u, nan=0.0, posinf=0.0, neginf=0.0)
    np.clip(out[:, 0], -v_max, v_max, out=out[:, 0])
    np.clip(out[:, 1], -w_max, w_max, out=out[:, 1])
    return out


class _CameraView(BaseModel):
    """What the camera reads of a Truth (a measurement only: not used by the camera)."""

    model_config = ConfigDict(extra="ignore", frozen=True, allow_inf_nan=False)
    seq: int
    stamp: float
    tick: int
    sender: str
    robots: list[str]
    poses: list[tuple[float, float, float]]
    final: bool = False


def _plant_line(sc: Scenario, poses: np.ndarray, raw: np.ndarray, goals: np.ndarray,
                spc: int) -> str:
    """One control tick of the plant's maths, the base way against today's.
    poses: (n, 3) [x m, y m, phi rad]; raw: (n, 2) commands [v m/s, omega rad/s];
    goals: (n, 2) look-ahead goals [m]."""
    n, dt, ell = len(poses), 1.0 / sc.rates.plant_hz, sc.robot.lookahead_m
    integ = Unicycle(poses, dt)
    sub = np.empty((spc, n, 3))

    def old_tick() -> object:
        u = _old_saturate(raw, sc.robot.v_max, sc.robot.omega_max)
        p, subs = poses, []
        for _ in range(spc):
            p = step_unicycle(p, u, dt)
            subs.append(pose_rows(p))
        err = np.hypot(*(lookahead_points(p, ell) - goals).T)
        return bool((err <= 0.05).all()), subs[:-1]

    def new_tick() -> object:
        integ.set_commands(saturate(raw, sc.robot.v_max, sc.robot.omega_max))
        p = integ.poses
        for j in range(spc):
            integ.step()
            sub[j] = p
        err = np.hypot(p[:, 0] + ell * np.cos(p[:, 2]) - goals[:, 0],
                       p[:, 1] + ell * np.sin(p[:, 2]) - goals[:, 1])
        return bool((err <= 0.05).all()), pose_blocks(sub[: spc - 1])

    tick_old, tick_new = _us(old_tick, new_tick)
    return (f"- plant, one control tick's maths (saturate, 5 plant steps, the substeps, the "
            f"goal check): {tick_old:.1f} us the base way, {tick_new:.1f} us now "
            f"({tick_new / tick_old:.2f}x).")


def _wire_lines(sc: Scenario, poses: np.ndarray, raw: np.ndarray, spc: int) -> list[str]:
    """The Truth and the Poses on the wire: through the models, as plain JSON, and as the
    proposed binary layout. poses: (n, 3) [x m, y m, phi rad]; raw: (n, 2) [v m/s, omega
    rad/s]."""
    ids, n, dt = sc.robot_ids(), len(poses), 1.0 / sc.rates.plant_hz
    substeps = [pose_rows(poses + 0.001 * j) for j in range(spc - 1)]
    fields = dict(seq=7, stamp=12.3, tick=246, sender="plant", robots=ids,
                  poses=pose_rows(poses), commands=[(v, w) for v, w in raw.tolist()],
                  substeps=substeps, plant_dt=dt, braked=[], control_tick=True,
                  final=False, goal_reached=False)
    payload = encode(Truth(**fields))  # type: ignore[arg-type]
    if pydantic_core.to_json(fields) != payload:
        raise SystemExit("to_json of the fields is not the model's encoding")
    bounds = Bounds.from_scenario(sc)
    truth = Truth.model_validate_json(payload)
    pose = dict(seq=3, stamp=12.3, tick=246, sender="camera", robot="r1", x=0.5, y=-0.25,
                phi=1.0)
    # the proposal: header (seq, tick, stamp, plant_dt, flags, n, steps) + float64 poses
    head = struct.Struct("<qqddBHH")
    block = np.stack([*map(np.asarray, substeps), np.asarray(fields["poses"])])
    binary = head.pack(7, 246, 12.3, dt, 1, n, spc) + block.tobytes()
    sub = np.empty((spc, n, 3))  # the plant's substep block, as it packs it

    def bin_decode() -> object:
        h = head.unpack_from(binary)
        arr = np.frombuffer(binary, dtype="<f8", offset=head.size).reshape(h[6], h[5], 3)
        return bool(np.isfinite(arr).all()), arr

    def bin_encode() -> bytes:
        return head.pack(7, 246, 12.3, dt, 1, n, spc) + sub.tobytes()

    truth_model, construct, truth_dict = _us(
        lambda: encode(Truth(**fields)),  # type: ignore[arg-type]
        lambda: encode(Truth.model_construct(**fields)),  # type: ignore[arg-type]
        lambda: pydantic_core.to_json(fields))
    poses_model, poses_dict = _us(
        lambda: [encode(Pose(**pose)) for _ in range(n)],  # type: ignore[arg-type]
        lambda: [pydantic_core.to_json(pose) for _ in range(n)])
    dec, chk, binary_us, binary_enc, view = _us(
        lambda: decode_or_reason(Truth, payload), lambda: truth_values(bounds, truth),
        bin_decode, bin_encode, lambda: _CameraView.model_validate_json(payload))
    return [
        f"- Truth ({len(payload)} bytes of JSON): built and encoded through the model "
        f"{truth_model:.1f} us (`model_construct` instead: {construct:.1f} us); the same "
        f"bytes from `pydantic_core.to_json` of the fields {truth_dict:.1f} us (that needs a "
        f"put of encoded bytes in fleet/net/node.py: not done). Decoded in {dec:.1f} us and "
        f"checked (`truth_values`) in {chk:.1f} us, by each of the camera and the "
        f"orchestrator; a fixed binary layout of the same content ({len(binary)} bytes) is "
        f"packed from the plant's arrays in {binary_enc:.1f} us and unpacked and checked "
        f"finite in {binary_us:.1f} us (a proposal). A model of only what the camera reads "
        f"(header, robots, poses, final; extra fields ignored) decodes the same JSON in "
        f"{view:.1f} us.",
        f"- camera, {n} Poses built and encoded: {poses_model:.1f} us through the model, "
        f"{poses_dict:.1f} us as `pydantic_core.to_json` of the fields (same bytes).",
    ]


def report() -> str:
    sc = load_scenario("scenarios/paper_s1.toml")
    n, spc = len(sc.robot_ids()), 5
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.uniform(-2, 2, (n, 2)), rng.uniform(-3, 3, n)])
    raw = np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-3, 3, n)])
    goals = rng.uniform(-1, 1, (n, 2))
    return "\n".join(["Per-tick pieces in one process (paper_s1 sizes; per call, the best of "
                      "40 short interleaved runs; us):", "",
                      _plant_line(sc, poses, raw, goals, spc), *_wire_lines(sc, poses, raw, spc)])


if __name__ == "__main__":
    print(report())
