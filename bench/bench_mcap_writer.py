"""mcap's public Writer against recorder.mcap_fast.FastWriter (which reaches into the
Writer's private state for a cheaper add_message): the time to write one message, paired.

Each round writes the same messages (per simulated tick a Truth, four Poses, four States
and four Commands as JSON of random floats, on 13 channels; the mean payload is printed)
into an in-memory MCAP file the way the recorder does (zstd chunks of 256 KiB, finish()
included, so chunk compression is in both), once with each writer in alternating order
(ABBA: a load change on the shared machine hits both alike), timed as this process's CPU
(time.process_time: on a loaded machine wall time counts the waits). Per round: CPU
microseconds per message of each writer and their ratio; printed: the medians over the
rounds, the median of the paired ratios and its range. `--write BENCHMARKS.md` replaces the
section "MCAP writer (public vs FastWriter)".

Usage: .venv/bin/python -m bench.bench_mcap_writer [--messages 20000] [--rounds 12]
       [--write BENCHMARKS.md]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import time

import mcap
import numpy as np
from mcap.writer import CompressionType, Writer

from bench._md import emit, machine
from recorder.mcap_fast import FastWriter

HEADING = "MCAP writer (public vs FastWriter)"
CHUNK = 256 * 1024  # the recorder's chunk size (recorder/process.py)


def messages(n: int, seed: int = 1) -> list[tuple[int, int, bytes, int, int]]:
    """(channel id, log time [ns], payload, publish time [ns], sequence) of `n` messages:
    per tick a Truth, four Poses, four States and four Commands, JSON of random floats."""
    rng = np.random.default_rng(seed)
    out: list[tuple[int, int, bytes, int, int]] = []
    tick = 0
    while len(out) < n:
        t = 1_000_000_000 + tick * 50_000_000
        truth = {"seq": tick, "stamp": tick / 20, "poses": rng.uniform(-5, 5, (4, 3)).tolist(),
                 "substeps": rng.uniform(-5, 5, (4, 4, 3)).tolist()}
        out.append((1, t, json.dumps(truth).encode(), t, tick))
        for r in range(4):
            pose = {"seq": tick, "robot": f"r{r}", "x": float(rng.uniform()), "y": 0.5}
            state = {"seq": tick, "robot": f"r{r}", "point": rng.uniform(size=2).tolist(),
                     "ellipse": rng.uniform(size=5).tolist(), "consensus": [[0.1] * 4] * 2}
            cmd = {"seq": tick, "robot": f"r{r}", "u": rng.uniform(size=2).tolist(),
                   "h": rng.uniform(size=6).tolist()}
            for base, payload in ((2, pose), (6, state), (10, cmd)):
                out.append((base + r, t + 1 + r, json.dumps(payload).encode(), t, tick))
        tick += 1
    return out[:n]


def write(cls: type[Writer], msgs: list[tuple[int, int, bytes, int, int]]
          ) -> tuple[float, bytes]:
    """CPU seconds (this process) to write `msgs` into a fresh in-memory MCAP file with
    `cls` (start to finish: schema, 13 channels, the messages, the summary), and the file."""
    out = io.BytesIO()
    t0 = time.process_time()
    w = cls(out, chunk_size=CHUNK, compression=CompressionType.ZSTD)
    w.start(profile="", library="bench")
    sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
    for ch in range(1, 14):
        w.register_channel(topic=f"/t{ch}", message_encoding="json", schema_id=sid)
    for ch, log_ns, data, pub_ns, seq in msgs:
        w.add_message(channel_id=ch, log_time=log_ns, data=data, publish_time=pub_ns,
                      sequence=seq)
    w.finish()
    return time.process_time() - t0, out.getvalue()


def run(n: int, rounds: int) -> str:
    msgs = messages(n)
    if write(Writer, msgs)[1] != write(FastWriter, msgs)[1]:
        raise SystemExit("the two writers do not write the same file")
    pub: list[float] = []
    fast: list[float] = []
    for r in range(rounds):
        order = (Writer, FastWriter) if r % 4 in (0, 3) else (FastWriter, Writer)
        got = {cls: write(cls, msgs)[0] / n * 1e6 for cls in order}
        pub.append(got[Writer])
        fast.append(got[FastWriter])
    ratios = sorted(p / f for p, f in zip(pub, fast, strict=True))
    payload = sum(len(m[2]) for m in msgs) / n
    return "\n".join([
        f"Command: `.venv/bin/python -m bench.bench_mcap_writer --messages {n} --rounds "
        f"{rounds}`; {machine()}, {time.strftime('%H:%M')} UTC start; load average at the "
        f"end (1, 5, 15 min) {' '.join(f'{x:.2f}' for x in os.getloadavg())}; mcap "
        f"{getattr(mcap, '__version__', '?')}.",
        "",
        f"{n} messages (mean payload {payload:.0f} bytes, 13 channels), zstd chunks of "
        f"{CHUNK // 1024} KiB, in memory, start to finish; {rounds} rounds ABBA.",
        "",
        "| writer | CPU us per message (median) |",
        "|---|---:|",
        f"| mcap.writer.Writer (public API) | {statistics.median(pub):.2f} |",
        f"| recorder.mcap_fast.FastWriter | {statistics.median(fast):.2f} |",
        "",
        f"Paired ratio public / FastWriter: median {statistics.median(ratios):.2f}x "
        f"(range {ratios[0]:.2f}-{ratios[-1]:.2f}x over the rounds): the public Writer costs "
        f"{(statistics.median(ratios) - 1) * 100:.0f} % more CPU per message. The recorder "
        f"keeps FastWriter while that is notable; mcap is bounded to the minor versions its "
        f"private state was checked on (pyproject.toml), and tests/unit/test_mcap_fast.py "
        f"fails when a release moves that state or the bytes differ.",
    ])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=20000)
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--write", default=None, help="BENCHMARKS.md to update")
    args = ap.parse_args()
    emit(HEADING, run(args.messages, args.rounds), args.write)


if __name__ == "__main__":
    main()
