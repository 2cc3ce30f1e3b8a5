"""Helpers for benchmark scripts: machine facts and replacing one section of BENCHMARKS.md."""

from __future__ import annotations

import os
import platform
import re
import time
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo ("unknown" elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def machine() -> str:
    """One line: date, cores, CPU model, Python, load average at the start."""
    cpu = cpu_model()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{time.strftime('%Y-%m-%d')}, {os.cpu_count()} cores, {cpu}, Python "
            f"{platform.python_version()}, load average {load:.2f} at start")


def replace_section(path: Path, heading: str, body: str) -> None:
    """Replace (or append) the markdown section `## heading` of `path` with `body`."""
    section = f"## {heading}\n\n{body.strip()}\n"
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    pat = re.compile(rf"^## {re.escape(heading)}\n.*?(?=^## |\Z)", re.S | re.M)
    if pat.search(text):
        text = pat.sub(lambda _m: section + "\n", text)
    else:
        text = text.rstrip("\n") + "\n\n" + section
    path.write_text(text.rstrip("\n") + "\n")


def emit(heading: str, body: str, write: str | Path | None) -> None:
    """Print the section `## heading` with `body`, and replace it in the file `write`
    (BENCHMARKS.md) when one is given."""
    print(f"## {heading}\n\n{body}")
    if write:
        replace_section(Path(write), heading, body)
