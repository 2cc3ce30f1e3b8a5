"""Every command-line entry point, given each bad value of issue 22 (cases 5 and 6), prints
one line naming the argument and exits 2, before anything is launched or written, leaving
nothing running. At 65c3a39 each of these was a traceback (RecursionError, Zenoh's
parser, FileExistsError, NotADirectoryError, PermissionError), an exit 5 with the cause
only in report.json, or accepted (`--run-id a/b`, `duration_s = 1e300`, a 50 MB file)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
S1 = str(ROOT / "scenarios" / "paper_s1.toml")
DEEP = "[" * 3000 + "]" * 3000


@pytest.fixture(scope="module")
def places(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    d = tmp_path_factory.mktemp("cli")
    (d / "a_file").write_text("x")
    (d / "deep.toml").write_text(f'name = "deep"\nx = {DEEP}\n')
    with open(d / "big.toml", "wb") as f:
        f.write(b"# padding\n" * 200_000)  # 2 MB of comments: valid TOML, no scenario
    ro = d / "ro"
    ro.mkdir()
    mounted = False
    if os.geteuid() == 0:  # root writes through any mode bits: a read-only mount instead
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs",
                                  str(ro)], capture_output=True).returncode == 0
    else:
        ro.chmod(0o555)
    yield {"file": str(d / "a_file"), "under_file": str(d / "a_file" / "out"),
           "ro": str(ro / "out") if mounted or os.geteuid() != 0 else "",
           "deep": str(d / "deep.toml"), "big": str(d / "big.toml")}
    if mounted:
        subprocess.run(["umount", "-l", str(ro)], check=False)


def _cases(p: dict[str, str]) -> list[tuple[list[str], str]]:
    """(arguments, what the one line must name)."""
    outs = [("file", "is an existing file"), ("under_file", "is a file, not a folder")]
    if p["ro"]:
        outs.append(("ro", "not writable"))
    cases: list[tuple[list[str], str]] = []
    for where, why in outs:
        cases += [
            (["run", S1, "--out", p[where]], why),
            (["report", "x.mcap", "--out", p[where]], why),
            (["access", S1, "--run-id", "r1", "--out", p[where]], why),
            (["compare", S1, "--out", p[where]], why),
        ]
    for rid in ("**", "x$y", "a?b", "a/b", "a b", ""):
        cases += [(["run", S1, "--run-id", rid], "--run-id"),
                  (["access", S1, "--run-id", rid, "--out", "unused"], "--run-id"),
                  (["inject", "--connect", "tcp/127.0.0.1:1", "--run", rid,
                    "link_outage:edge=r1-r2,at=1,for=1"], "--run")]
    for bad in ("garbage", "tcp/127.0.0.1", "tcp/127.0.0.1:99999", "foo/1.2.3.4:5"):
        cases += [(["router", "--listen", bad], "--listen"),
                  (["router", "--connect", bad], "--connect"),
                  (["run", S1, "--listen", bad], "--listen"),
                  (["run", S1, "--connect", bad], "--connect"),
                  (["inject", "--connect", bad, "--run", "r", "kill:robot=r1,at=1"],
                   "--connect")]
    for bad in ("nan", "-1", "0", "inf", "1e300"):
        cases.append((["run", S1, "--lockstep-timeout", bad], "--lockstep-timeout"))
    cases += [
        (["run", S1, "--rate-factor", "nan"], "--rate-factor"),
        (["run", S1, "--wall-budget", "-1"], "--wall-budget"),
        (["run", S1, "--max-restarts", "-1"], "--max-restarts"),
        (["suite", "--seeds", "0"], "--seeds"),
        (["suite", "--jobs", "0"], "--jobs"),
        (["sweep", "--duration", "nan"], "--duration"),
        (["access", S1, "--run-id", "r", "--out", "unused", "--routers", "0"], "--routers"),
        # deep nesting and absurd sizes (case 6)
        (["check", p["deep"]], "nested 3000 levels deep: must be at most 32"),
        (["run", p["deep"]], "nested 3000 levels deep"),
        (["check", S1, "--set", f"duration_s={DEEP}"], "--set value"),
        (["run", S1, "--set", f"duration_s={DEEP}"], "--set value"),
        (["check", S1, "--set", "duration_s=1e300"], "duration_s = 1e+300: must be <= 86400"),
        (["run", S1, "--set", "duration_s=1e300"], "must be <= 86400"),
        (["check", S1, "--set", "rates.plant_hz=1e9"], "must be <= 10000"),
        (["check", p["big"]], "larger than 1048576 bytes"),
        (["check", "/dev/zero"], "larger than 1048576 bytes"),
    ]
    return cases


def test_every_bad_value_is_one_line_and_exit_2(places: dict[str, str],
                                               tmp_path: Path) -> None:
    bad = []
    for args, names in _cases(places):
        proc = subprocess.run([sys.executable, str(ROOT / "orchestrator.py"), *args],
                              cwd=tmp_path, capture_output=True, text=True, timeout=120)
        lines = proc.stderr.strip().splitlines()
        ok = (proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: ")
              and names in lines[0] and "Traceback" not in proc.stderr)
        if not ok:
            bad.append((args[:4], proc.returncode, proc.stderr[-300:]))
    assert not bad, "\n".join(map(str, bad))
    # nothing was launched, nothing written
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    left = subprocess.run(["pgrep", "-f", "scenario-json"], capture_output=True, text=True)
    assert left.stdout.strip() == "" or _not_ours(left.stdout)


def _not_ours(pids: str) -> bool:
    """Fleet processes running now belong to other runs (a shared machine), not to ours:
    none has our working directory."""
    for pid in pids.split():
        try:
            cwd = os.readlink(f"/proc/{pid}/cwd")
        except OSError:
            continue
        if "test_every_bad_value" in cwd:
            return False
    return True
