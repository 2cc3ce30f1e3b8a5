"""`orchestrator.py suite [DIR]`: every scenario of a folder x seed x group-avoidance rule.

Each run is a normal lockstep `orchestrator.py run` (orchestration.runner.main) into
OUT/<scenario>/<rule>/seed<K>/ with `--set seed=K controller.group_avoidance=<rule>` after
the user's own `--set`s; the seed changes the camera noise (and fault draws). The run is
recorded (run.mcap, scene at 1 Hz) because the suite reads ground truth back from it to find
deadlock episodes and arrival times (analysis.suite_report). Afterwards OUT/suite.json holds
every run and one row per (scenario, rule), OUT/suite.md the table and verdict, and
OUT/suite_<rule>.png the trajectory panels.

`--random K --seed S` first writes K seeded random scenarios, solvable by construction
(fleet.scenario.random_suite), into OUT/scenarios/ and then runs that folder like any other:
a user can rerun one of them from its file.

Lockstep keeps each run deterministic whatever else the machine does, so `--jobs J` runs J
fleets at once (separate processes and routers) only to use spare cores; on 2 cores keep 1.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from analysis.report_model import Report
from analysis.suite_report import (
    aggregate,
    boundary_margin,
    formation_folds,
    group_motion,
    summarise_run,
    truth_from_recording,
)
from fleet.errors import EXIT_PROCESS_FAILED, ConfigError, FleetError
from fleet.files import write_atomic
from fleet.scenario import Scenario, load_scenario
from orchestration.console import worst_exit
from orchestration.runner import RunConfig
from orchestration.runner import main as run_main

RULES = ("moving", "paper")


@dataclass(frozen=True)
class SuiteConfig:
    """directory: the scenario folder (every *.toml in it, sorted); seeds: seeds 1..seeds
    per scenario and rule; overrides: `PATH=VALUE` for every run (seed and
    controller.group_avoidance are set by the suite); rules: group-avoidance rules; out_dir:
    default runs/suite-<time>; jobs: fleets run at once; figures: draw suite_<rule>.png;
    resume: keep the runs of an earlier (interrupted) suite into the same out_dir that left
    a report.json and a complete recording, run only the others; random: instead of a
    folder, generate this many random scenarios (seeded by random_seed) into
    out_dir/scenarios and run those (directory must then be None)."""

    directory: str | None = None
    seeds: int = 1
    overrides: tuple[str, ...] = ()
    rules: tuple[str, ...] = RULES
    out_dir: str | None = None
    jobs: int = 1
    figures: bool = True
    resume: bool = False
    random: int | None = None
    random_seed: int = 0


DEFAULT_DIR = "scenarios/suite"


@dataclass(frozen=True)
class Job:
    """One run of the matrix."""

    name: str
    path: str
    rule: str
    seed: int
    out: Path


def parse_rules(text: str) -> tuple[str, ...]:
    """'moving,paper' -> ('moving', 'paper'); ConfigError naming a bad item."""
    rules = tuple(r.strip() for r in text.split(",") if r.strip())
    bad = [r for r in rules if r not in RULES]
    if bad or not rules:
        raise ConfigError(f"--rules = {text!r}: each item must be one of {', '.join(RULES)}")
    return rules


def _check(cfg: SuiteConfig) -> None:
    if cfg.seeds < 1:
        raise ConfigError(f"--seeds = {cfg.seeds}: must be >= 1")
    if cfg.jobs < 1:
        raise ConfigError(f"--jobs = {cfg.jobs}: must be >= 1")
    for o in cfg.overrides:
        key = o.split("=", 1)[0].strip()
        if key in ("seed", "controller.group_avoidance"):
            raise ConfigError(f"--set {o}: {key} is set by the suite (--seeds, --rules)")
    if cfg.random is not None:
        if cfg.random < 1:
            raise ConfigError(f"--random = {cfg.random}: must be >= 1")
        if cfg.directory is not None:
            raise ConfigError(f"suite directory {cfg.directory} with --random {cfg.random}: "
                              "give one or the other (--random writes its own folder)")
    if cfg.random_seed < 0:
        raise ConfigError(f"--seed = {cfg.random_seed}: must be >= 0")


def load_suite(cfg: SuiteConfig) -> list[tuple[str, Scenario]]:
    """(path, resolved scenario) of every *.toml in the folder, sorted by file name; each is
    validated with the user's overrides before anything runs."""
    folder = Path(cfg.directory or DEFAULT_DIR)
    if not folder.is_dir():
        raise ConfigError(f"suite directory {folder}: not a directory")
    paths = sorted(folder.glob("*.toml"))
    if not paths:
        raise ConfigError(f"suite directory {folder}: no *.toml scenario in it")
    return [(str(p), load_scenario(str(p), cfg.overrides)) for p in paths]


def what_it_tests(path: str) -> str:
    """The scenario file's leading comment paragraph (up to the first empty comment line or
    the first non-comment line) as one line: the suite's scenarios say there what they
    test."""
    lines: list[str] = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        text = line.lstrip("#").strip()
        if not line.startswith("#") or (not text and lines):
            break
        lines.append(text)
    return " ".join(x for x in lines if x)


def finished(job: Job) -> int | None:
    """The exit code of a run an earlier suite left complete in job.out (report.json with
    its exit code, and a recording the report calls complete), else None."""
    rp = job.out / "report.json"
    if not rp.exists() or not (job.out / "run.mcap").exists():
        return None
    try:
        rep = json.loads(rp.read_text())
        code = int(rep["exit"]["code"])
        complete = bool((rep.get("recording") or {}).get("complete", True))
    except (ValueError, KeyError, TypeError):
        return None
    return code if complete else None


def run_guarded(job: Job, overrides: tuple[str, ...]) -> int | str:
    """run_one, with a crash of the run's own code turned into the entry's error (the rest
    of the suite goes on, as with --jobs > 1)."""
    try:
        return run_one(job, overrides)
    except Exception as exc:  # a runner crash must not lose the suite's other runs
        return f"run failed: {exc!r}"


def _watch_parent(parent: int) -> None:
    """A pool worker's start: when the suite process `parent` (pid) is gone (SIGTERM or
    SIGKILL of the suite alone, as a scheduler or a CI timeout sends), the worker sends
    itself SIGTERM, so its run stops as a run stops on SIGTERM (fleet stopped, recording
    finalised, report written) instead of running on as an orphan."""
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="suite-parent-watch", daemon=True).start()


def run_in_worker(job: Job, overrides: tuple[str, ...], parent: int) -> int:
    """run_one in a pool worker, unless the suite process `parent` is gone: a job the
    worker had already taken off the queue then never starts."""
    if os.getppid() != parent:
        return EXIT_PROCESS_FAILED
    return run_one(job, overrides)


def run_one(job: Job, overrides: tuple[str, ...]) -> int:
    """Run one job (its stdout summary into OUT/summary.txt); returns the run's exit code."""
    job.out.mkdir(parents=True, exist_ok=True)
    cfg = RunConfig(scenario=job.path, overrides=(*overrides, f"seed={job.seed}",
                                                  f"controller.group_avoidance={job.rule}"),
                    out_dir=str(job.out), record=True, progress=False, figures=False,
                    recorder_args=("--scene-hz=1",), startup_timeout_s=60.0)
    with open(job.out / "summary.txt", "w", encoding="utf-8") as f, \
            contextlib.redirect_stdout(f):
        try:
            return run_main(cfg)
        except FleetError as exc:
            print(f"error: {exc}")
            return exc.exit_code


def _entry(job: Job, sc: Scenario, code: int) -> dict[str, Any]:
    """suite.json's entry of a finished job, from its report.json and recording."""
    base = {"scenario": job.name, "rule": job.rule, "seed": job.seed, "exit_code": code,
            "dir": str(job.out)}
    rp = job.out / "report.json"
    if not rp.exists():
        return {**base, "error": f"no report.json (exit code {code})"}
    report = Report.model_validate(json.loads(rp.read_text()))
    try:
        t, poses = truth_from_recording(job.out / "run.mcap")
    except FleetError as exc:
        return {**base, "error": f"ground truth not readable: {exc}"}
    # the scenario as this run saw it (the rule and seed do not change the geometry)
    motion = group_motion(sc, t, poses)
    return {**base, **summarise_run(sc, report, motion, boundary_margin(sc, poses),
                                    formation_folds(sc, t, poses))}


def _progress(k: int, total: int, e: dict[str, Any], t0: float) -> None:
    if "error" in e:
        what = e["error"]
    else:
        what = "success" if e["success"] else ", ".join(
            x for x in (
                "goal not reached" if not e["goal_reached"] else "",
                "violation" if any(e["violations"].values()) else "",
                f"{len(e['deadlocks'])} deadlock(s)" if e["deadlocks"] else "",
            ) if x) or "failed"
        what += f" (sim {e['sim_time_s']:.1f} s)"
    el = time.monotonic() - t0
    eta = el / k * (total - k)
    code = "-" if e.get("exit_code") is None else e["exit_code"]
    print(f"suite [{k}/{total}] {e['scenario']} {e['rule']} seed {e['seed']}: exit {code}, "
          f"{what}; "
          f"elapsed {el / 60:.1f} min, left ~{eta / 60:.1f} min", file=sys.stderr, flush=True)


def run_matrix(cfg: SuiteConfig, out: Path,
               suite: list[tuple[str, Scenario]]) -> list[dict[str, Any]]:
    """Run every scenario x rule x seed (jobs at once); entries in matrix order."""
    jobs = [Job(sc.name, path, rule, seed, out / sc.name / rule / f"seed{seed}")
            for path, sc in suite for rule in cfg.rules for seed in range(1, cfg.seeds + 1)]
    scen = {sc.name: sc for _, sc in suite}
    entries: dict[int, dict[str, Any]] = {}
    t0 = time.monotonic()
    done = {i: code for i, job in enumerate(jobs)
            if cfg.resume and (code := finished(job)) is not None}
    for k, (i, code) in enumerate(sorted(done.items()), start=1):
        entries[i] = _entry(jobs[i], scen[jobs[i].name], code)
        _progress(k, len(jobs), entries[i], t0)
    todo = [i for i in range(len(jobs)) if i not in done]
    if cfg.jobs == 1:
        for k, i in enumerate(todo, start=len(done) + 1):
            got = run_guarded(jobs[i], cfg.overrides)
            entries[i] = _entry(jobs[i], scen[jobs[i].name], got) if isinstance(got, int) \
                else {"scenario": jobs[i].name, "rule": jobs[i].rule, "seed": jobs[i].seed,
                      "exit_code": None, "dir": str(jobs[i].out), "error": got}
            _progress(k, len(jobs), entries[i], t0)
        return [entries[i] for i in range(len(jobs))]
    # separate processes: the runner installs signal handlers, which only a main thread may
    with ProcessPoolExecutor(max_workers=cfg.jobs, mp_context=get_context("spawn"),
                             initializer=_watch_parent, initargs=(os.getpid(),)) as pool:
        futs: dict[Future[int], int] = {
            pool.submit(run_in_worker, jobs[i], cfg.overrides, os.getpid()): i for i in todo}
        from concurrent.futures import as_completed

        for n_done, fut in enumerate(as_completed(futs), start=len(done) + 1):
            i = futs[fut]
            try:
                code = fut.result()
            except Exception as exc:  # a crashed worker: the entry says so, the rest go on
                entries[i] = {"scenario": jobs[i].name, "rule": jobs[i].rule,
                              "seed": jobs[i].seed, "exit_code": None,
                              "dir": str(jobs[i].out), "error": f"worker failed: {exc!r}"}
            else:
                entries[i] = _entry(jobs[i], scen[jobs[i].name], code)
            _progress(n_done, len(jobs), entries[i], t0)
    return [entries[i] for i in range(len(jobs))]


def build_result(cfg: SuiteConfig, suite: list[tuple[str, Scenario]],
                 entries: list[dict[str, Any]], wall_s: float) -> dict[str, Any]:
    """The suite.json dictionary."""
    rows = []
    for _path, sc in suite:
        for rule in cfg.rules:
            mine = [e for e in entries if e["scenario"] == sc.name and e["rule"] == rule]
            rows.append({"scenario": sc.name, "rule": rule, **aggregate(mine)})
    return {
        "directory": cfg.directory or DEFAULT_DIR,
        "random": None if cfg.random is None else {"k": cfg.random, "seed": cfg.random_seed},
        "seeds": list(range(1, cfg.seeds + 1)),
        "rules": list(cfg.rules),
        "overrides": list(cfg.overrides),
        "mode": "lockstep",
        "wall_time_s": round(wall_s, 1),
        "scenarios": [{"name": sc.name, "file": path, "description": sc.description,
                       "tests": what_it_tests(path), "groups": len(sc.groups),
                       "robots": len(sc.robot_ids()), "obstacles": len(sc.obstacles),
                       "duration_s": sc.duration_s} for path, sc in suite],
        "rows": rows,
        "runs": entries,
    }


def write_outputs(out: Path, result: dict[str, Any], figures: bool = True) -> list[Path]:
    """suite.json, suite.md and (figures) suite_<rule>.png in out; returns the files."""
    from analysis.suite_report import markdown

    written = [out / "suite.json"]
    write_atomic(written[0], json.dumps(result, indent=2))
    pngs: list[str] = []
    if figures:
        try:
            from analysis.suite_figure import plot_grid

            for rule in result["rules"]:
                p = plot_grid(result, rule, out / f"suite_{rule}.png")
                if p is not None:
                    written.append(p)
                    pngs.append(p.name)
        except Exception as exc:  # the numbers are written; a drawing failure is a warning
            print(f"warning: suite figures not drawn: {exc!r}", file=sys.stderr)
    md = out / "suite.md"
    write_atomic(md, markdown(result, pngs))
    written.append(md)
    return written


def main(cfg: SuiteConfig) -> int:
    """Run the suite; returns the worst of the runs' exit codes
    (orchestration.console.worst_exit; a run that left no code counts as 5), 0 when every
    run reached its goal safely."""
    _check(cfg)
    out = Path(cfg.out_dir or f"runs/suite-{time.strftime('%Y%m%d-%H%M%S')}")
    if cfg.random is not None:
        from fleet.scenario.random_suite import write_random_suite

        # the same K and seed write the same files, so --resume finds its runs again
        paths = write_random_suite(cfg.random, cfg.random_seed, out / "scenarios")
        print(f"suite: {len(paths)} random scenario(s) of seed {cfg.random_seed} written to "
              f"{out / 'scenarios'}", file=sys.stderr, flush=True)
        cfg = replace(cfg, directory=str(out / "scenarios"))
    suite = load_suite(cfg)
    out.mkdir(parents=True, exist_ok=True)
    total = len(suite) * len(cfg.rules) * cfg.seeds
    print(f"suite: {len(suite)} scenario(s) x {len(cfg.rules)} rule(s) x {cfg.seeds} seed(s)"
          f" = {total} lockstep run(s), {cfg.jobs} at a time, into {out}", file=sys.stderr,
          flush=True)
    t0 = time.monotonic()
    entries = run_matrix(cfg, out, suite)
    result = build_result(replace(cfg, out_dir=str(out)), suite, entries,
                          time.monotonic() - t0)
    written = write_outputs(out, result, cfg.figures)
    ok = sum(r["successes"] for r in result["rows"])
    print(f"suite: {ok}/{total} run(s) succeeded; written: "
          + ", ".join(str(p) for p in written))
    code = worst_exit(e.get("exit_code") for e in entries)
    if code == 0 and any("error" in e for e in entries):
        code = EXIT_PROCESS_FAILED  # a run that left no readable ground truth
    print(f"exit {code}: the worst of the runs' codes")
    return code
