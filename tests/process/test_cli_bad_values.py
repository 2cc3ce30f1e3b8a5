"""Every command-line entry point, given each bad value of issue 22 (cases 5 and 6), prints
one line naming the argument and exits 2, before anything is launched or written, leaving
nothing running: `formation-fleet` (orchestrator.py) and its subcommands, and the fleet
processes' own command lines (`python -m agents`, `plant_sim`, `camera_sim`, `recorder`,
`ros2_bridge`, `ros2_sim`). One real subprocess per case, in a session of its own.

At 65c3a39 each of these was a traceback (RecursionError, Zenoh's parser,
FileExistsError, NotADirectoryError, PermissionError), an exit 5 with the cause only in
report.json or in Zenoh's words, accepted (`--run-id a/b`, `duration_s = 1e300`, a 50 MB
file), or, for a fleet process given /dev/zero as its scenario, a read until killed."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from fleet.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
S1 = str(ROOT / "scenarios" / "paper_s1.toml")
DEEP = "[" * 3000 + "]" * 3000
RUN_IDS = ("**", "x$y", "a?b", "a/b")
ENDPOINTS = ("garbage", "tcp/127.0.0.1", "tcp/127.0.0.1:99999", "foo/1.2.3.4:5")
TIMEOUTS = ("nan", "-1", "0", "inf", "1e300")

# The places every case may name: created once, outside the cases' working folders.
_FILES = ("file", "under_file", "ro", "deep", "big", "deep_json", "resolved", "rec_out")


@pytest.fixture(scope="module")
def places(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    d = tmp_path_factory.mktemp("cli")
    (d / "a_file").write_text("x")
    (d / "deep.toml").write_text(f'name = "deep"\nx = {DEEP}\n')
    (d / "deep.json").write_text('{"a":' * 3000 + "1" + "}" * 3000)
    (d / "resolved.json").write_text(load_scenario(S1).model_dump_json())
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
           "deep": str(d / "deep.toml"), "big": str(d / "big.toml"),
           "deep_json": str(d / "deep.json"), "resolved": str(d / "resolved.json"),
           "rec_out": str(d / "rec_out")}
    if mounted:
        subprocess.run(["umount", "-l", str(ro)], check=False)


def _p(name: str) -> str:
    """A placeholder for places[name], filled in when the case runs."""
    return f"<{name}>"


OUTS = (("file", "is an existing file"), ("under_file", "is a file, not a folder"),
        ("ro", "not writable"))


def _orchestrator_cases() -> list[tuple[str, list[str], str]]:
    """(id, orchestrator.py arguments, what the one line must name)."""
    cases: list[tuple[str, list[str], str]] = []
    for where, why in OUTS:
        for cmd in (["run", S1], ["report", "x.mcap"], ["access", S1, "--run-id", "r1"],
                    ["compare", S1], ["sweep"], ["suite"]):
            cases.append((f"{cmd[0]} --out {where}", [*cmd, "--out", _p(where)], why))
    for rid in (*RUN_IDS, "a b", ""):
        cases += [(f"run --run-id {rid!r}", ["run", S1, "--run-id", rid], "--run-id"),
                  (f"access --run-id {rid!r}",
                   ["access", S1, "--run-id", rid, "--out", "unused"], "--run-id"),
                  (f"inject --run {rid!r}", ["inject", "--connect", "tcp/127.0.0.1:1",
                                             "--run", rid, "link_outage:edge=r1-r2,at=1,for=1"],
                   "--run")]
    for bad in ENDPOINTS:
        for cmd in (["router"], ["run", S1]):
            for opt in ("--listen", "--connect"):
                cases.append((f"{cmd[0]} {opt} {bad}", [*cmd, opt, bad], opt))
        cases.append((f"inject --connect {bad}",
                      ["inject", "--connect", bad, "--run", "r", "kill:robot=r1,at=1"],
                      "--connect"))
    for bad in TIMEOUTS:
        cases.append((f"run --lockstep-timeout {bad}", ["run", S1, "--lockstep-timeout", bad],
                      "--lockstep-timeout"))
    cases += [
        ("run --rate-factor nan", ["run", S1, "--rate-factor", "nan"], "--rate-factor"),
        ("run --wall-budget -1", ["run", S1, "--wall-budget", "-1"], "--wall-budget"),
        ("run --wall-budget inf", ["run", S1, "--wall-budget", "inf"], "--wall-budget"),
        ("run --max-restarts -1", ["run", S1, "--max-restarts", "-1"], "--max-restarts"),
        ("suite --seeds 0", ["suite", "--seeds", "0"], "--seeds"),
        ("suite --jobs 0", ["suite", "--jobs", "0"], "--jobs"),
        ("sweep --duration nan", ["sweep", "--duration", "nan"], "--duration"),
        ("access --routers 0",
         ["access", S1, "--run-id", "r", "--out", "unused", "--routers", "0"], "--routers"),
        # deep nesting and absurd sizes (case 6)
        ("check deep", ["check", _p("deep")], "nested 3000 levels deep: must be at most 32"),
        ("run deep", ["run", _p("deep")], "nested 3000 levels deep"),
        ("compare deep", ["compare", _p("deep")], "nested 3000 levels deep"),
        ("check --set deep", ["check", S1, "--set", f"duration_s={DEEP}"], "--set value"),
        ("run --set deep", ["run", S1, "--set", f"duration_s={DEEP}"], "--set value"),
        ("check duration 1e300", ["check", S1, "--set", "duration_s=1e300"],
         "duration_s = 1e+300: must be <= 86400"),
        ("run duration 1e300", ["run", S1, "--set", "duration_s=1e300"], "must be <= 86400"),
        ("check plant_hz 1e9", ["check", S1, "--set", "rates.plant_hz=1e9"],
         "must be <= 10000"),
        ("check big", ["check", _p("big")], "larger than 1048576 bytes"),
        ("check /dev/zero", ["check", "/dev/zero"], "larger than 1048576 bytes"),
        ("run /dev/zero", ["run", "/dev/zero"], "larger than 1048576 bytes"),
    ]
    return cases


# module -> its own required arguments (besides --run and --scenario-json)
PROCESSES = {"agents": ["--id", "r1"], "plant_sim": [], "camera_sim": [],
             "recorder": ["--out", _p("rec_out")], "ros2_bridge": ["--mode", "realtime"]}


def _process_cases() -> list[tuple[str, list[str], str]]:
    """(id, `-m MODULE` arguments, what the one line must name)."""
    cases: list[tuple[str, list[str], str]] = []
    for mod, own in PROCESSES.items():
        def args(*extra: str, run: str = "r1", scen: str = _p("resolved"),
                 mod: str = mod, own: list[str] = own) -> list[str]:
            return ["-m", mod, "--run", run, "--scenario-json", scen, *own, *extra]
        for rid in RUN_IDS:
            cases.append((f"{mod} --run {rid!r}", args(run=rid), "--run"))
        for bad in ENDPOINTS:
            for opt in ("--connect", "--listen"):
                cases.append((f"{mod} {opt} {bad}", args(opt, bad), opt))
        for bad in TIMEOUTS:
            cases.append((f"{mod} --lockstep-timeout {bad}", args("--lockstep-timeout", bad),
                          "--lockstep-timeout"))
        for bad in ("nan", "1e300"):
            cases.append((f"{mod} --rate-factor {bad}", args("--rate-factor", bad),
                          "--rate-factor"))
        cases += [(f"{mod} --scenario-json deep", args(scen=_p("deep_json")),
                   "nested 3000 levels deep"),
                  (f"{mod} --scenario-json /dev/zero", args(scen="/dev/zero"),
                   "--scenario-json /dev/zero: larger than")]
        for where, why in OUTS:
            cases.append((f"{mod} --publish-log {where}", args("--publish-log", _p(where)),
                          why))
    rec = ["-m", "recorder", "--run", "r1", "--scenario-json", _p("resolved")]
    for where, why in OUTS:
        cases.append((f"recorder --out {where}", [*rec, "--out", _p(where)], why))
    rec.extend(["--out", _p("rec_out")])
    cases += [(f"recorder {opt} {v}", [*rec, opt, v], opt)
              for opt, v in (("--scene-hz", "nan"), ("--linger", "-1"), ("--quiet", "inf"),
                             ("--poll", "nan"), ("--flush", "-1"), ("--nice", "1000000"))]
    cases.append(("recorder --progress under_file",
                  [*rec, "--progress", _p("under_file")], "--progress"))
    sim = ["-m", "ros2_sim", S1, "--listen", "tcp/127.0.0.1:1"]
    cases += [
        ("ros2_sim deep", ["-m", "ros2_sim", _p("deep"), "--listen", "tcp/127.0.0.1:1"],
         "nested 3000 levels deep"),
        ("ros2_sim /dev/zero", ["-m", "ros2_sim", "/dev/zero", "--listen", "tcp/127.0.0.1:1"],
         "larger than 1048576 bytes"),
        ("ros2_sim --step-hz nan", [*sim, "--step-hz", "nan"], "--step-hz"),
        ("ros2_sim --noise inf", [*sim, "--noise", "inf"], "--noise"),
        ("ros2_sim --noise 1e300", [*sim, "--noise", "1e300"], "--noise"),
        ("ros2_sim --pose-hz -1", [*sim, "--pose-hz", "-1"], "--pose-hz"),
        ("ros2_sim --set deep", [*sim, "--set", f"duration_s={DEEP}"], "--set value"),
    ]
    for bad in ENDPOINTS:
        cases.append((f"ros2_sim --listen {bad}", ["-m", "ros2_sim", S1, "--listen", bad],
                      "--listen"))
    return cases


def _param(cid: str, argv: list[str], names: str) -> object:
    return pytest.param(argv, names, id=cid)


CASES = [_param(i, [str(ROOT / "orchestrator.py"), *a], n) for i, a, n in _orchestrator_cases()]
CASES += [_param(i, a, n) for i, a, n in _process_cases()]


def _fill(argv: list[str], places: dict[str, str]) -> list[str]:
    out = []
    for a in argv:
        for name in _FILES:
            a = a.replace(_p(name), places[name])
        out.append(a)
    return out


def _left_behind(session: int, cwd: Path) -> list[str]:
    """Processes still running in the case's session or working folder (a fleet process
    forked by a zygote leads a session of its own; it keeps the folder)."""
    left = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        pid = int(entry)
        try:
            if os.getsid(pid) == session or os.readlink(f"/proc/{pid}/cwd") == str(cwd):
                left.append(Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
                            .decode(errors="replace")[:200])
        except OSError:  # gone meanwhile, or not ours to read
            continue
    return left


@pytest.mark.parametrize(("argv", "names"), CASES)
def test_a_bad_value_is_one_line_naming_it_and_exit_2(
        argv: list[str], names: str, places: dict[str, str], tmp_path: Path) -> None:
    if any(_p("ro") in a for a in argv) and not places["ro"]:
        pytest.skip("no read-only place: cannot mount one")
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    proc = subprocess.Popen([sys.executable, *_fill(argv, places)], cwd=cwd,
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 9)
            proc.wait()
    lines = err.strip().splitlines()
    assert "Traceback" not in err, err[-2000:]
    assert proc.returncode == 2, err[-500:]
    assert len(lines) == 1, err[-500:]
    assert names in lines[0], lines[0]
    assert _left_behind(proc.pid, cwd) == []
    assert sorted(p.name for p in cwd.iterdir()) == []  # nothing written
