"""A fork server (zygote) for the fleet's processes: numpy, zenoh, piqp, pydantic and the
project are imported once, and every robot, plant and camera process is forked from that
pre-imported interpreter instead of starting (and importing) its own.

Why it pays: an exec'd robot spends about a second of CPU importing and holds its own copy
of every module; a forked one starts at once and shares the imported pages (code, module
objects) with the zygote and its siblings, copy-on-write. `gc.freeze()` before the first
fork keeps the cyclic collector of a child from touching (and so copying) those objects.

Why fork is safe here: the zygote never opens a Zenoh session, never starts a Python thread
and runs OpenBLAS single-threaded (OPENBLAS_NUM_THREADS=1, set before numpy is imported;
otherwise OpenBLAS starts a worker thread at import). So at every fork the process has
exactly one OS thread (checked before each fork: `threading.active_count()` and
/proc/self/task; the zygote refuses to fork otherwise and the orchestrator then execs the
process as before), no lock can be held by a thread that the child would lack, and no Tokio
runtime exists yet: the child opens its own Zenoh session, which starts Zenoh's threads in
the child only.

Process tree: the zygote forks an intermediate, which forks the fleet process and exits; the
orphan is re-parented to the orchestrator, which made itself a child subreaper
(prctl(PR_SET_CHILD_SUBREAPER)). The orchestrator is therefore the real parent of every
fleet process: it gets their exit codes from the kernel (waitpid), signals them by pid and
reads /proc/PID as for an exec'd child, whatever becomes of the zygote. The fleet process
calls setsid() (its own session and process group, as `start_new_session` gives an exec'd
child), points stdin at /dev/null and stdout/stderr at its log, takes the environment and
working directory it would have been exec'd with, and runs `python -m MODULE ARGS...`
(runpy) with the same argv: each child's own configuration (identity file, endpoints, run
id) is on its own command line.

A forked process also shows its own argv in /proc/PID/cmdline and ps (written over the
zygote's argument area, which the orchestrator pads for it), so tools that find a fleet
process by its command line find it whichever way it started.

Protocol (the zygote's stdin/stdout, one JSON object per line): the zygote first writes
{"ready": true, "threads": N}; then for each {"argv": [...], "log": PATH, "cwd": DIR,
"env": {...}} it answers {"pid": PID, "threads": N} or {"error": TEXT}. EOF on stdin (the
orchestrator closed it, or died) ends the zygote; its fleet processes are not affected.

Linux only (the subreaper is a Linux prctl); `fork_supported()` says whether it applies.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import json
import logging
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

log = logging.getLogger(__name__)

# What every forked process needs, imported once in the zygote (in this order).
PRELOAD = ("numpy", "zenoh", "piqp", "pydantic", "fleet.runtime", "agents.process",
           "plant_sim.process", "camera_sim.process")
# `python -m MODULE` processes that are forked; any other argv is exec'd as before. The
# recorder is forked too, though not preloaded: its own modules (mcap, zstandard, the
# Foxglove views) are imported after the fork, so the robots' shared pages do not grow.
FORKABLE = frozenset({"agents", "plant_sim", "camera_sim", "recorder"})
_PR_SET_CHILD_SUBREAPER = 36
# How long the zygote may take to import everything and say it is ready [s] (about 1.5 s
# idle on this machine; generous for a loaded one).
READY_TIMEOUT_S = 120.0
# How long one fork request may take to be answered [s].
SPAWN_TIMEOUT_S = 30.0
# Bytes of the zygote's command line kept free for a forked process's own (_set_cmdline);
# a robot's argv is about 300 bytes (paths of the run folder), with credentials more.
CMDLINE_ROOM = 4096
# What ps shows of the zygote itself, written over the placeholder as it starts (the
# placeholder alone would show as CMDLINE_ROOM `#` characters).
TITLE = "formation-fleet zygote: fork server of process {ppid}"


def thread_count() -> int:
    """OS threads of this process (/proc/self/task), or Python's count where /proc is
    missing."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


def fork_supported() -> bool:
    """True where the fork start can work: Linux (child subreaper) with os.fork."""
    return sys.platform.startswith("linux") and hasattr(os, "fork")


def set_subreaper(on: bool) -> bool:
    """Make this process a child subreaper (orphaned descendants become its children) or
    stop being one. Returns False when the kernel refuses or libc cannot be loaded."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_CHILD_SUBREAPER, int(on), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def forkable(argv: Sequence[str]) -> bool:
    """True for `PYTHON -m MODULE ...` with MODULE in FORKABLE."""
    return len(argv) >= 3 and argv[1] == "-m" and argv[2] in FORKABLE


# ------------------------------------------------------------------ the zygote process


def _run_child(req: Mapping[str, Any], protocol_fds: Sequence[int], pid_fd: int) -> int:
    """In the forked fleet process: set up as an exec'd child would be, run the module;
    returns its exit code. protocol_fds: the zygote's ends of its pipes to the orchestrator
    (closed here: a fleet process holding them would hide the zygote's exit from the
    orchestrator); pid_fd: where it writes its pid once it leads its own session and shows
    its own command line (so the orchestrator never sees a pid that still shares the
    zygote's process group or name)."""
    import runpy
    import traceback

    for pfd in protocol_fds:
        with contextlib.suppress(OSError):
            os.close(pfd)
    os.setsid()
    _set_cmdline(req["argv"])
    os.write(pid_fd, b"%d" % os.getpid())
    os.close(pid_fd)
    code = 0
    try:
        _redirect(req)
        argv = list(req["argv"])
        sys.argv = [argv[2], *argv[3:]]
        runpy.run_module(argv[2], run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:  # what an exec'd interpreter would print before exiting 1
        code = 1
        with contextlib.suppress(OSError):  # a log on a full disk takes nothing
            traceback.print_exc()
    logging.shutdown()
    for f in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            f.flush()
    return code


def _set_cmdline(argv: Sequence[str]) -> None:
    """Show `argv` as this process's command line (/proc/PID/cmdline, ps), as if it had been
    exec'd: written over the zygote's own argument area, which the orchestrator makes room
    for with a placeholder argument (CMDLINE_ROOM bytes); a longer argv is cut. Best
    effort: where /proc/self/stat has no argument addresses nothing changes."""
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end (stat 48, 49)
    except (OSError, IndexError, ValueError):
        return
    room = end - start
    if room <= 1:
        return
    data = b"\0".join(a.encode(errors="replace") for a in argv)[: room - 1]
    ctypes.memmove(start, data.ljust(room, b"\0"), room)


def _redirect(req: Mapping[str, Any]) -> None:
    """Signals, stdio, working directory, environment and collector as an exec'd child."""
    for sig, handler in ((signal.SIGINT, signal.default_int_handler),
                         (signal.SIGTERM, signal.SIG_DFL)):
        signal.signal(sig, handler)
    fd = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    os.close(null)
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    gc.enable()


def _fork(req: Mapping[str, Any], protocol_fds: Sequence[int]) -> dict[str, Any]:
    """Fork the process `req` asks for (through an intermediate that exits, so that the
    orchestrator, a subreaper, becomes its parent); the reply to send."""
    threads = thread_count()
    if threads != 1 or threading.active_count() != 1:
        return {"error": f"the zygote has {threads} OS threads ({threading.active_count()} "
                         "Python threads); it forks only with one"}
    r, w = os.pipe()
    mid = os.fork()
    if mid == 0:  # intermediate
        os.close(r)
        code = 0  # the intermediate's; the fleet process's own is its module's
        try:
            if os.fork() == 0:
                # whatever escapes (a traceback that cannot be printed on a full disk) is
                # exit 1, never this finally's 0
                code = 1
                code = _run_child(req, protocol_fds, w)
        finally:
            os._exit(code)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        text = f.read()
    os.waitpid(mid, 0)  # once it is reaped, the fleet process has been re-parented
    if not text:
        return {"error": "the fleet process exited before it was set up"}
    return {"pid": int(text), "threads": threads}


def serve(rfile: IO[bytes], wfd: int) -> int:
    """Answer fork requests read from `rfile` on `wfd` until EOF. Returns 0."""
    def send(obj: Mapping[str, Any]) -> None:
        os.write(wfd, (json.dumps(obj) + "\n").encode())

    send({"ready": True, "threads": thread_count()})
    for line in rfile:
        try:
            req = json.loads(line)
            reply = _fork(req, (rfile.fileno(), wfd))
        except (ValueError, KeyError, TypeError, OSError) as exc:
            reply = {"error": f"{type(exc).__name__}: {exc}"}
        send(reply)
    return 0


def main() -> int:
    """The zygote: import PRELOAD, freeze the heap, serve fork requests on stdin/stdout."""
    import importlib

    _set_cmdline([TITLE.format(ppid=os.getppid())])

    # before numpy: OpenBLAS would start a worker thread at import (fork needs one thread)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    # keep the protocol off sys.stdout: a child's prints go to its log, never to the pipe
    rfile = os.fdopen(os.dup(0), "rb")
    wfd = os.dup(1)
    null = os.open(os.devnull, os.O_RDWR)
    os.dup2(null, 0)
    os.dup2(2, 1)  # anything a preloaded module prints goes to the zygote's log
    os.close(null)
    gc.disable()
    for name in PRELOAD:
        importlib.import_module(name)
    gc.collect()
    gc.freeze()  # imported objects move to the permanent generation: children leave them be
    return serve(rfile, wfd)


# ------------------------------------------------------------- the orchestrator's side


class ForkedProc:
    """A fleet process forked by the zygote and re-parented to this process: the parts of
    subprocess.Popen the orchestrator uses (pid, returncode, poll, wait, terminate, kill,
    send_signal), on waitpid."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: its code is lost
                self.returncode = -255
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Block until the process exits (subprocess.TimeoutExpired after `timeout` [s])."""
        deadline = None if timeout is None else time.monotonic() + timeout
        fd = _pidfd(self.pid)
        try:
            while self.poll() is None:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
                if fd is not None:  # readable when the process exits
                    select.select([fd], [], [], left)
                else:
                    time.sleep(0.01 if left is None else min(0.01, left))
        finally:
            if fd is not None:
                os.close(fd)
        return self.returncode if self.returncode is not None else -255

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:  # never signal a pid that may have been reused
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _pidfd(pid: int) -> int | None:
    try:
        return os.pidfd_open(pid)
    except (AttributeError, OSError):
        return None


class ForkServer:
    """The orchestrator's handle on a zygote process (module docstring).

    start(): launch it (it imports in the background); spawn(): one fleet process, waiting
    for the zygote to be ready the first time; close(): end the zygote (its fleet processes
    live on) and stop being a subreaper."""

    def __init__(self, log_path: Path, env: Mapping[str, str], cwd: Path) -> None:
        self._log_path = log_path
        self._env = dict(env)
        self._cwd = cwd
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None
        self._ready = False
        self.threads_at_fork: list[int] = []

    @property
    def pid(self) -> int | None:
        """The zygote's pid (None before start)."""
        return self._proc.pid if self._proc is not None else None

    def start(self) -> bool:
        """Become a subreaper and launch the zygote. False (nothing started) where that is
        not possible: the caller then execs every process."""
        if not fork_supported() or not set_subreaper(True):
            return False
        env = {**self._env, "OPENBLAS_NUM_THREADS": "1"}
        self._log = open(self._log_path, "ab")  # noqa: SIM115 (open for the zygote's life)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "orchestration.zygote", "#" * CMDLINE_ROOM],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=self._log, env=env, cwd=str(self._cwd),
            start_new_session=True)
        return True

    def _reply(self, timeout_s: float) -> dict[str, Any]:
        proc = self._proc
        if proc is None or proc.stdout is None:
            raise OSError("the zygote is not running")
        ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
        line = proc.stdout.readline() if ready else b""
        if not line:
            raise OSError(f"the zygote did not answer within {timeout_s:g} s (exit code "
                          f"{proc.poll()}; log {self._log_path})")
        return dict(json.loads(line))

    def spawn(self, argv: Sequence[str], log_path: Path, env: Mapping[str, str]) -> ForkedProc:
        """Fork `argv` (PYTHON -m MODULE ...) with its output appended to `log_path` and
        environment `env`. OSError when the zygote cannot (the caller execs instead)."""
        proc = self._proc
        if proc is None or proc.stdin is None:
            raise OSError("the zygote is not running")
        if not self._ready:
            hello = self._reply(READY_TIMEOUT_S)
            if not hello.get("ready"):
                raise OSError(f"the zygote did not start: {hello}")
            self._ready = True
        req = {"argv": list(argv), "log": str(log_path), "cwd": str(self._cwd), "env": dict(env)}
        try:
            proc.stdin.write((json.dumps(req) + "\n").encode())
            proc.stdin.flush()
        except BrokenPipeError as exc:
            raise OSError(f"the zygote has gone (log {self._log_path})") from exc
        reply = self._reply(SPAWN_TIMEOUT_S)
        if "pid" not in reply:
            raise OSError(f"the zygote refused to fork {argv[2:3]}: {reply.get('error')}")
        self.threads_at_fork.append(int(reply["threads"]))
        return ForkedProc(int(reply["pid"]))

    def close(self) -> None:
        """End the zygote (EOF on its stdin) and stop being a subreaper."""
        proc = self._proc
        if proc is not None:
            with contextlib.suppress(OSError):
                if proc.stdin is not None:
                    proc.stdin.close()
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)
            if proc.stdout is not None:
                proc.stdout.close()
            self._proc = None
        if self._log is not None:
            self._log.close()
            self._log = None
        set_subreaper(False)


if __name__ == "__main__":
    sys.exit(main())
