"""`orchestrator.py sweep`: inter-group traffic vs fleet size, both schemes.

For each size c x n (c groups of n robots, `fleet.scenario.generate.generate_grid_scenario`) the
scenario is written to DIR/scenarios/grid_<c>x<n>.toml and run in lockstep under
`inter_group = leaders` and `all_pairs` (DIR/grid_<c>x<n>/<scheme>/). Short runs are enough:
the number of inter-group deliveries per control step is fixed by the scheme.

Expected growth (deliveries per control step, N = c n robots, direct dissemination):
- leaders:   c(c-1) leader-to-leader ellipses + c(n-1) disseminations  ~ O(c^2 + N)
- all_pairs: N(N-n) robot-to-robot states                               ~ O(N^2)
`sweep.json` holds measured and expected counts per size; `sweep.png` plots both.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from analysis.report_model import Report
from fleet.errors import EXIT_PROCESS_FAILED, ConfigError
from fleet.files import save_figure, write_atomic
from fleet.scenario.generate import generate_grid_scenario, write_scenario_toml
from orchestration.console import num, run_line, worst_exit
from orchestration.runner import RunConfig
from orchestration.runner import main as run_main

SCHEMES = ("leaders", "all_pairs")
_SIZE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


@dataclass(frozen=True)
class SweepConfig:
    """sizes: (c groups, n robots per group) pairs; duration_s: simulated seconds per run;
    out_dir: default runs/sweep-<time>; seed: generator seed; startup_timeout_s: per run,
    None = 30 s + 1 s per process (64 robots start slowly on 2 cores)."""

    sizes: tuple[tuple[int, int], ...] = ((2, 2), (4, 4), (8, 4))
    duration_s: float = 2.0
    out_dir: str | None = None
    seed: int = 0
    startup_timeout_s: float | None = None


def parse_sizes(text: str) -> tuple[tuple[int, int], ...]:
    """'2x2,4x4' -> ((2, 2), (4, 4)); raises ConfigError naming the bad item."""
    out = []
    for item in text.split(","):
        m = _SIZE.match(item)
        if m is None:
            raise ConfigError(f"--sizes item {item!r}: expected CxN, e.g. 4x4")
        c, n = int(m.group(1)), int(m.group(2))
        if c < 2 or n < 1:
            raise ConfigError(f"--sizes item {item!r}: need c >= 2 groups and n >= 1 robots")
        out.append((c, n))
    if not out:
        raise ConfigError("--sizes is empty")
    return tuple(out)


def expected_per_step(scheme: str, c: int, n: int) -> int:
    """The formulas of the module docstring (equal groups, direct dissemination)."""
    big_n = c * n
    if scheme == "all_pairs":
        return big_n * (big_n - n)
    return c * (c - 1) + c * (n - 1)


def run_sweep(
    cfg: SweepConfig, out: Path, runner: Callable[[RunConfig], int] = run_main
) -> dict[str, Any]:
    """Run every size under both schemes; returns the sweep.json dictionary."""
    if cfg.duration_s <= 0:
        raise ConfigError(f"--duration = {cfg.duration_s}: must be > 0")
    (out / "scenarios").mkdir(parents=True, exist_ok=True)
    rows = []
    for c, n in cfg.sizes:
        name = f"grid_{c}x{n}"
        path = write_scenario_toml(
            generate_grid_scenario(c, n, seed=cfg.seed, duration_s=cfg.duration_s),
            out / "scenarios" / f"{name}.toml",
        )
        row: dict[str, Any] = {"size": f"{c}x{n}", "groups": c, "robots_per_group": n,
                               "robots": c * n, "scenario": str(path), "schemes": {}}
        for scheme in SCHEMES:
            run_dir = out / name / scheme
            timeout = cfg.startup_timeout_s or 30.0 + 1.0 * (c * n + 3)
            t0 = time.monotonic()
            rc = runner(RunConfig(
                scenario=str(path), overrides=(f"controller.inter_group={scheme}",),
                out_dir=str(run_dir), record=False, progress=False, figures=False,
                startup_timeout_s=timeout, console=False,
            ))
            wall = time.monotonic() - t0
            rp = run_dir / "report.json"
            rep = Report.model_validate(json.loads(rp.read_text())) if rp.exists() else None
            print(f"  {run_line(f'{c}x{n} {scheme}', rep, rc)}", flush=True)
            ig = rep.communication.inter_group if rep is not None else None
            row["schemes"][scheme] = {
                "exit_code": rc,
                "failure": rep.failure if rep is not None else "no report.json",
                "control_steps": ig.control_steps if ig else None,
                "measured_per_control_step": ig.per_control_step if ig else None,
                "expected_per_control_step": expected_per_step(scheme, c, n),
                "matches_expected": ig.matches_expected if ig else None,
                "bytes_per_control_step": ig.bytes_per_control_step if ig else None,
                "deliveries": ig.deliveries if ig else None,
                "violations": len(rep.safety.violations) if rep is not None else 0,
                "wall_s": round(wall, 2),
            }
        lm = row["schemes"]["leaders"]["measured_per_control_step"]
        am = row["schemes"]["all_pairs"]["measured_per_control_step"]
        row["ratio_all_pairs_over_leaders"] = round(am / lm, 3) if lm and am else None
        rows.append(row)
        print(f"sweep {c}x{n}: leaders {num(lm, none='no figure')} / all_pairs "
              f"{num(am, none='no figure')} inter-group deliveries per "
              f"control step (expected {expected_per_step('leaders', c, n)} / "
              f"{expected_per_step('all_pairs', c, n)})", flush=True)
    return {
        "duration_s": cfg.duration_s,
        "seed": cfg.seed,
        "formulas": {
            "leaders": "c(c-1) + c(n-1)",
            "all_pairs": "N(N-n), N = c n",
        },
        "sizes": rows,
    }


def plot_sweep(result: dict[str, Any], path: Path) -> Path:
    """Measured (markers) and expected (lines) inter-group deliveries per control step vs
    the number of robots, log-log."""
    from matplotlib.figure import Figure

    rows = sorted(result["sizes"], key=lambda r: r["robots"])
    fig = Figure(figsize=(8, 5))
    ax = fig.add_subplot(1, 1, 1)
    x = [r["robots"] for r in rows]
    style = {"leaders": ("tab:blue", "o", "c(c-1) + c(n-1)"),
             "all_pairs": ("tab:red", "s", "N(N-n)")}
    for scheme in SCHEMES:
        col, marker, formula = style[scheme]
        exp = [r["schemes"][scheme]["expected_per_control_step"] for r in rows]
        meas = [r["schemes"][scheme]["measured_per_control_step"] for r in rows]
        ax.plot(x, exp, "--", color=col, lw=1.2, label=f"{scheme} expected: {formula}")
        ax.plot([xi for xi, m in zip(x, meas, strict=True) if m],
                [m for m in meas if m], marker, color=col, ms=7, ls="none",
                label=f"{scheme} measured")
    for r in rows:
        ax.annotate(f"{r['size']}", (r["robots"], r["schemes"]["leaders"]
                                     ["expected_per_control_step"]),
                    textcoords="offset points", xytext=(4, -12), fontsize=8)
        ratio = r.get("ratio_all_pairs_over_leaders")
        if ratio:
            ax.annotate(f"{ratio:.1f}x", (r["robots"], r["schemes"]["all_pairs"]
                                          ["expected_per_control_step"]),
                        textcoords="offset points", xytext=(7, -3), fontsize=8, color="tab:red")
    ax.set_xscale("log")
    ax.set_yscale("log")
    from matplotlib.ticker import NullFormatter

    ax.set_xticks(x)
    ax.set_xticklabels([str(v) for v in x])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("robots N = c groups x n robots (labels: c x n)")
    ax.set_ylabel("inter-group deliveries per control step")
    ax.set_title("Inter-group traffic vs fleet size (red numbers: all_pairs / leaders)",
                 fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    save_figure(fig, path, dpi=100, bbox_inches="tight")
    return path


def format_table(result: dict[str, Any]) -> str:
    lines = [f"{'size':>6} {'N':>4} {'leaders meas':>13} {'expected':>9} "
             f"{'all_pairs meas':>15} {'expected':>9} {'ratio':>7}"]
    for r in result["sizes"]:
        lv, av = r["schemes"]["leaders"], r["schemes"]["all_pairs"]
        ratio = r.get("ratio_all_pairs_over_leaders")
        lines.append(
            f"{r['size']:>6} {r['robots']:>4} {num(lv['measured_per_control_step']):>13} "
            f"{lv['expected_per_control_step']:>9} {num(av['measured_per_control_step']):>15} "
            f"{av['expected_per_control_step']:>9} {(f'{ratio:.2f}x' if ratio else '-'):>7}"
        )
    return "\n".join(lines)


def main(cfg: SweepConfig) -> int:
    """Run the sweep, write DIR/sweep.json and DIR/sweep.png, print the table. Returns the
    worst of the runs' exit codes (orchestration.console.worst_exit; the short runs of a
    sweep usually end before the goal: 4), or 5 when a run left no numbers."""
    out = Path(cfg.out_dir or f"runs/sweep-{time.strftime('%Y%m%d-%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    result = run_sweep(cfg, out)
    write_atomic(out / "sweep.json", json.dumps(result, indent=2))
    try:
        plot_sweep(result, out / "sweep.png")
    except Exception as exc:  # the numbers are written; a drawing failure is a warning
        print(f"warning: sweep.png not drawn: {exc!r}")
    print(format_table(result))
    print(f"written: {out / 'sweep.json'}, {out / 'sweep.png'}")
    complete = all(
        s["measured_per_control_step"] is not None
        for r in result["sizes"] for s in r["schemes"].values()
    )
    code = worst_exit(s["exit_code"] for r in result["sizes"] for s in r["schemes"].values())
    if not complete and code in (0, 3, 4):
        code = EXIT_PROCESS_FAILED
    print(f"exit {code}: the worst of the runs' codes")
    return code
