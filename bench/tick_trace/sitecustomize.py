"""Tick tracer for bench/bench_tick.py --trace (not part of the fleet): with this folder on
PYTHONPATH and TICK_TRACE=DIR set, every process of a run (the zygote's children too)
timestamps every `Publisher.put` (P0 before, P1 after) and every Node callback entry and
exit (C0, C1), with the key, into DIR/<pid>.trc. CLOCK_MONOTONIC is one clock for all the
processes of the machine, so one tick can be followed across them. Events are buffered and
written 32 at a time (a few us each); the tail of a process's events may be lost (forked
processes end with os._exit), which the analysis tolerates."""

import os
import sys

if os.environ.get("TICK_TRACE"):
    import importlib.abc
    import importlib.util
    import threading
    import time

    _DIR = os.environ["TICK_TRACE"]
    _LOCK = threading.Lock()
    _STATE: dict = {"pid": None, "fd": None, "buf": []}

    def _log(ev, key):
        with _LOCK:
            pid = os.getpid()
            if _STATE["pid"] != pid:  # first event of this (possibly forked) process
                fd = os.open(f"{_DIR}/{pid}.trc", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
                with open(f"/proc/{pid}/cmdline") as f:
                    argv = f.read().split("\0")
                if len(argv) > 2 and argv[1] == "-m":
                    role = argv[2]
                else:
                    role = os.path.basename(argv[1] if len(argv) > 1 else argv[0])
                os.write(fd, f"# {role}\n".encode())
                _STATE.update(pid=pid, fd=fd, buf=[])
            buf = _STATE["buf"]
            buf.append(f"{time.monotonic_ns()} {ev} {key}\n")
            if len(buf) >= 32:
                os.write(_STATE["fd"], "".join(buf).encode())
                buf.clear()

    def _patch(mod):
        put0 = mod.Publisher.put

        def put(self, msg):
            _log("P0", self.key)
            try:
                return put0(self, msg)
            finally:
                _log("P1", self.key)

        mod.Publisher.put = put
        guarded0 = mod.Node._guarded

        def _guarded(self, key, fn):
            def traced(arg):
                _log("C0", key)
                try:
                    fn(arg)
                finally:
                    _log("C1", key)

            return guarded0(self, key, traced)

        mod.Node._guarded = _guarded

    class _Finder(importlib.abc.MetaPathFinder):
        """Patches fleet.net.node right after it is first imported."""

        def find_spec(self, name, path, target=None):
            if name != "fleet.net.node":
                return None
            sys.meta_path.remove(self)
            try:
                spec = importlib.util.find_spec(name)
            finally:
                sys.meta_path.insert(0, self)
            if spec is None or spec.loader is None:
                return spec
            exec0 = spec.loader.exec_module

            def exec_module(module):
                exec0(module)
                _patch(module)

            spec.loader.exec_module = exec_module  # type: ignore[method-assign]
            return spec

    sys.meta_path.insert(0, _Finder())
