"""Benchmark of the safety filter `agents.cbf.safe_input` against the seed authors' cvxopt QP.

The robot: 3 formation neighbours (6 formation rows), 2 circle obstacles, 1 other-group
ellipse and the box |u_x|, |u_y| <= 0.15 m/s (paper gains: 1000 h^3, 1000 h^3, 0.1 h^3).
Cases: "active" (u_hat infeasible, the QP is really solved) and "feasible" (u_hat already
safe: fast path). All figures come from one run; the machine is shared and noisy, so read
medians and ratios, not single calls.

Usage:  .venv/bin/python -m bench.bench_qp [--calls 20000] [--cvxopt-calls 2000]
        [--write BENCHMARKS.md]   (replaces the section "Safety filter (safe_input)")
--cvxopt-calls 0 leaves the cvxopt arms out (cvxopt need not be installed then).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import piqp

from agents.cbf import QPWorkspace, build_constraints, safe_input
from bench._md import cpu_model, replace_section

SECTION = "## Safety filter (safe_input)"

POINT = np.array([0.0, 0.0])
KW: dict[str, Any] = {
    "neighbours": [
        (np.array([1.0, 0.0]), 1.0),
        (np.array([0.0, 0.5]), 0.5),
        (np.array([1.0, 0.5]), float(np.sqrt(1.25))),
    ],
    "epsilon": 0.05,
    "obstacles": [(np.array([0.35, 0.0]), 0.3), (np.array([-1.0, -1.0]), 0.3)],
    "ellipses": [(np.array([-0.5, 0.9]), 0.6, 0.4, 0.3)],
    "gamma_formation": 1000.0,
    "gamma_obstacle": 1000.0,
    "gamma_group": 0.1,
    "u_box": 0.15,
}
U_ACTIVE = np.array([0.1, 0.0])  # pushes into obstacle 0: its row is active at the optimum
U_FEASIBLE = np.array([-0.05, 0.02])


def _times(fn: Callable[[], object], calls: int) -> np.ndarray:
    pc = time.perf_counter
    out = np.empty(calls)
    for k in range(calls):
        t = pc()
        fn()
        out[k] = pc() - t
    return out * 1e6  # us


def _cvxopt_solver(u_hat: np.ndarray) -> Callable[[], np.ndarray]:
    """The seed authors' choice: cvxopt.solvers.qp on min ||u - u_hat||^2, rows as G u <= h
    (CBF rows negated, box as 4 rows), matrices built from the same rows per call."""
    import cvxopt

    cvxopt.solvers.options["show_progress"] = False
    G, lower, _ = build_constraints(POINT, **KW)  # includes the 4 box rows

    def run() -> np.ndarray:
        P = cvxopt.matrix(2.0 * np.eye(2))
        q = cvxopt.matrix(-2.0 * u_hat)
        sol = cvxopt.solvers.qp(P, q, cvxopt.matrix(-G), cvxopt.matrix(-lower))
        if sol["status"] != "optimal":
            raise RuntimeError(f"cvxopt status {sol['status']}")
        return np.array(sol["x"]).ravel()

    return run


def _piqp_only(u_hat: np.ndarray) -> Callable[[], object]:
    """piqp alone on prebuilt arrays (what safe_input pays for the solver itself)."""
    G, lower, _ = build_constraints(POINT, **{**KW, "u_box": None})
    Gf = np.asfortranarray(G)
    P = np.asfortranarray(2.0 * np.eye(2))
    c = -2.0 * u_hat
    xl, xu = np.full(2, -0.15), np.full(2, 0.15)

    def run() -> object:
        s = piqp.DenseSolver()
        s.settings.eps_abs = 1e-9
        s.settings.eps_rel = 1e-10
        s.setup(P, c, None, None, Gf, lower, None, xl, xu)
        return s.solve()

    return run


def _machine() -> dict[str, str]:
    cpu = cpu_model()
    try:
        nproc = subprocess.run(["nproc"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        nproc = str(os.cpu_count())
    try:
        import cvxopt

        cvx_version = str(cvxopt.__version__)
    except ImportError:
        cvx_version = "not installed"
    return {
        "nproc": nproc.strip(),
        "cpu": cpu,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "piqp": piqp.__version__,
        "cvxopt": cvx_version,
        "date": time.strftime("%Y-%m-%d"),
    }


Arm = tuple[str, str, int, Callable[[], object]]


def _arms(calls: int, cvx_calls: int) -> tuple[list[Arm], float | None]:
    """The timed arms, and how far cvxopt's answers are from ours (None without cvxopt)."""
    ws = QPWorkspace()
    act = safe_input(POINT, U_ACTIVE, **KW)
    fea = safe_input(POINT, U_FEASIBLE, **KW)
    if act.status != "optimal" or act.iterations == 0:
        raise RuntimeError(f"active case did not solve the QP: {act.status}")
    if fea.iterations != 0:
        raise RuntimeError("feasible case did not take the fast path")
    arms: list[Arm] = [
        ("active", "safe_input (piqp, new solver per call)", calls,
         lambda: safe_input(POINT, U_ACTIVE, **KW)),
        ("active", "safe_input (piqp, solver=QPWorkspace)", calls,
         lambda: safe_input(POINT, U_ACTIVE, solver=ws, **KW)),
        ("active", "piqp setup+solve alone (prebuilt arrays)", calls, _piqp_only(U_ACTIVE)),
        ("feasible", "safe_input (fast path, no solver)", calls,
         lambda: safe_input(POINT, U_FEASIBLE, **KW)),
    ]  # fmt: skip
    if cvx_calls <= 0:
        return arms, None
    cvx_act = _cvxopt_solver(U_ACTIVE)
    cvx_fea = _cvxopt_solver(U_FEASIBLE)
    agree = max(float(np.max(np.abs(cvx_act() - act.u))), float(np.max(np.abs(cvx_fea() - fea.u))))
    arms += [
        ("active", "cvxopt.solvers.qp alone (prebuilt rows)", cvx_calls, cvx_act),
        ("feasible", "cvxopt.solvers.qp alone (prebuilt rows)", cvx_calls, cvx_fea),
    ]
    return arms, agree


def _summary(med: dict[str, float], agree: float | None) -> list[str]:
    sa = med["active: safe_input (piqp, new solver per call)"]
    sw = med["active: safe_input (piqp, solver=QPWorkspace)"]
    po = med["active: piqp setup+solve alone (prebuilt arrays)"]
    sf = med["feasible: safe_input (fast path, no solver)"]
    lines = [""]
    if agree is not None:
        cvx_a = med["active: cvxopt.solvers.qp alone (prebuilt rows)"]
        cvx_f = med["feasible: cvxopt.solvers.qp alone (prebuilt rows)"]
        lines += [
            "Ratios of medians (cvxopt solve alone / ours):",
            f"- active: cvxopt / whole safe_input = {cvx_a / sa:.1f}x "
            f"(with QPWorkspace {cvx_a / sw:.1f}x); cvxopt / piqp alone = {cvx_a / po:.1f}x",
            f"- feasible: cvxopt / whole safe_input (fast path) = {cvx_f / sf:.1f}x",
            f"- answers agree with cvxopt to {agree:.1e} m/s (cvxopt's default tolerances)",
        ]
    lines.append(
        f"- target median <= 40 us (active, whole call): new solver per call "
        f"{'met' if sa <= 40 else 'NOT met'} ({sa:.1f} us), with QPWorkspace "
        f"{'met' if sw <= 40 else 'NOT met'} ({sw:.1f} us); piqp itself takes {po:.1f} us"
    )
    return lines


def run(calls: int, cvx_calls: int) -> tuple[str, dict[str, float]]:
    arms, agree = _arms(calls, cvx_calls)
    med: dict[str, float] = {}
    lines = [
        "| case | what | calls | median [us] | p99 [us] |",
        "|---|---|---:|---:|---:|",
    ]
    for case, what, n, fn in sorted(arms, key=lambda a: a[0]):  # stable: active first
        for _ in range(min(200, n)):  # warm-up
            fn()
        t = _times(fn, n)
        m, p99 = float(np.median(t)), float(np.percentile(t, 99))
        med[f"{case}: {what}"] = m
        lines.append(f"| {case} | {what} | {n} | {m:.1f} | {p99:.1f} |")
    return "\n".join(lines + _summary(med, agree)), med


def _section(table: str, info: dict[str, str], calls: int, cvx_calls: int) -> str:
    return f"""{SECTION}

Command: `.venv/bin/python -m bench.bench_qp --calls {calls} --cvxopt-calls {cvx_calls} \\
--write BENCHMARKS.md`

Machine ({info["date"]}): nproc {info["nproc"]}, CPU {info["cpu"]}, Python {info["python"]},
numpy {info["numpy"]}, piqp {info["piqp"]}, cvxopt {info["cvxopt"]}. The machine is shared
and noisy: the figures are from one run; read medians and ratios, not the tails.

Robot: 3 formation neighbours (6 formation rows), 2 circle obstacles, 1 other-group ellipse,
box |u_x|, |u_y| <= 0.15 m/s; gains 1000 h^3 (formation, obstacles) and 0.1 h^3 (group).
"active": u_hat = (0.1, 0) pushes into obstacle 0, the QP is solved (piqp + exact 2-D
polish); "feasible": u_hat = (-0.05, 0.02) already satisfies every row and is returned
without calling the solver. Per-call times include building the rows and the result object;
"alone" rows time only the solver on prebuilt arrays. Target: median <= 40 us per whole
safe_input call in the active case.

{table}
"""


def write_section(path: Path, section: str) -> None:
    heading, _, body = section.partition("\n")
    replace_section(path, heading.removeprefix("## "), body)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--cvxopt-calls", type=int, default=2000)
    ap.add_argument("--write", type=Path, default=None, help="markdown file to update")
    a = ap.parse_args(argv)
    table, _ = run(a.calls, a.cvxopt_calls)
    info = _machine()
    section = _section(table, info, a.calls, a.cvxopt_calls)
    print(section)
    if a.write is not None:
        write_section(a.write, section)
        print(f"updated {a.write}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
