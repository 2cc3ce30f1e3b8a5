"""Shares of a robot's Python time by function, from a py-spy profile taken with --gil (so
only samples of threads holding the GIL count: Python work, not waits).

    .venv/bin/pip install py-spy
    py-spy record --gil --subprocesses --format raw --rate 200 -o /tmp/prof.txt -- \\
        .venv/bin/python orchestrator.py run scenarios/paper_s1.toml --no-record --no-figures
    .venv/bin/python -m bench.gil_shares /tmp/prof.txt --process "-m agents" --top 40

Prints, for the processes whose command line contains --process, the share of samples in
which each function is on the stack (inclusive) and at the top (self).
"""

from __future__ import annotations

import argparse
import re
from collections import Counter
from pathlib import Path

_LINE = re.compile(r" \((.*?):\d+\)")
_SKIP = ("runpy", "zygote", "_bootstrap", "(<frozen")


def shares(path: Path, process: str) -> tuple[int, Counter[str], Counter[str]]:
    """(samples, inclusive counts, self counts) of the matching processes' stacks."""
    incl: Counter[str] = Counter()
    own: Counter[str] = Counter()
    total = 0
    for line in path.read_text().splitlines():
        stack, _, n = line.rpartition(" ")
        frames = stack.split(";")
        if len(frames) < 2 or process not in frames[1]:
            continue
        fr = [_LINE.sub(r" (\1)", f) for f in frames if not f.startswith("process ")]
        if not fr:
            continue
        total += int(n)
        for f in set(fr):
            incl[f] += int(n)
        own[fr[-1]] += int(n)
    return total, incl, own


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("profile", type=Path, help="py-spy --format raw output")
    ap.add_argument("--process", default="-m agents", help="command-line substring")
    ap.add_argument("--top", type=int, default=40)
    a = ap.parse_args(argv)
    total, incl, own = shares(a.profile, a.process)
    if total == 0:
        raise SystemExit(f"no samples of a process matching {a.process!r} in {a.profile}")
    print(f"{total} samples; inclusive share, then self share")
    for f, n in incl.most_common(a.top):
        if not any(s in f for s in _SKIP):
            print(f"{n / total:6.1%}  {f}")
    print("-- self")
    for f, n in own.most_common(a.top // 2):
        print(f"{n / total:6.1%}  {f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
