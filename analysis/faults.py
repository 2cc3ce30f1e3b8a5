"""The faults section of report.json: fault windows, drops per link, per-fault counts with
the binomial check of random losses, safety margins inside and outside the windows
(docs/FAULTS.md, "Report"). Pure functions of the run's data; what is particular to a kind
(its window's end, its extra report fields such as random_loss's binomial check) is asked of
the fault (fleet.faults.base.FaultSpec: end_s, report)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from fleet.faults import AnyFault, format_spec

if TYPE_CHECKING:
    from fleet.wire.messages import ProcessMetrics

FloatArray = NDArray[np.float64]


def fault_windows(faults: Sequence[AnyFault], sim_end_s: float,
                  starts: Mapping[int, float] | None = None) -> list[dict[str, Any]]:
    """Every fault's window {index, kind, spec, start_s, end_s} [s], clipped to the run
    (end_s = sim_end_s for open-ended faults and kills). `starts` overrides start times
    (runtime injections start when they were received)."""
    out = []
    for i, f in enumerate(faults):
        start = f.at_s if starts is None or i not in starts else max(f.at_s, starts[i])
        end = min(f.end_s(), sim_end_s)  # inf (a kill, an open-ended fault): the run's end
        out.append({"index": i, "kind": f.kind, "spec": format_spec(f),
                    "start_s": round(start, 9), "end_s": round(max(start, end), 9)})
    return out


def in_windows(t: FloatArray, windows: Sequence[Mapping[str, Any]]) -> NDArray[np.bool_]:
    """Mask (T,) of the times t (T,) [s] inside any window [start_s, end_s]."""
    mask = np.zeros(np.shape(t), dtype=bool)
    for w in windows:
        mask |= (t >= w["start_s"]) & (t <= w["end_s"])
    return mask


def split_margins(t: FloatArray, min_h: Mapping[str, FloatArray], edge_error: FloatArray,
                  windows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Safety margins inside and outside the fault windows, from the SafetyMonitor's series:
    t (T,) [s], min_h family -> (T,) (NaN where absent), edge_error (T, E) = |d - a| [m].
    Returns {"inside"|"outside": {samples, duration_s, min_h: {family: min or None},
    formation_max_abs_error_m}}."""
    mask = in_windows(t, windows)
    out: dict[str, dict[str, Any]] = {}
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    for name, m in (("inside", mask), ("outside", ~mask)):
        fam = {}
        for k, v in min_h.items():
            vals = np.asarray(v)[m]
            vals = vals[np.isfinite(vals)]
            fam[k] = float(vals.min()) if vals.size else None
        err = np.asarray(edge_error)[m]
        err = err[np.isfinite(err)] if err.size else err
        out[name] = {
            "samples": int(m.sum()),
            "duration_s": round(float(m.sum()) * dt, 6),
            "min_h": fam,
            "formation_max_abs_error_m": float(err.max()) if err.size else None,
        }
    return out


def dropped_by_link(metrics: Mapping[str, ProcessMetrics]) -> dict[str, dict[str, int]]:
    """'sender->receiver' -> {category: dropped messages}, from every process's counters."""
    out: dict[str, dict[str, int]] = {}
    for name, m in sorted(metrics.items()):
        for tc in m.traffic:
            if tc.direction == "dropped" and tc.messages:
                slot = out.setdefault(f"{tc.peer}->{name}", {})
                slot[tc.category] = slot.get(tc.category, 0) + tc.messages
    return out


def faults_report(faults: Sequence[AnyFault], metrics: Mapping[str, ProcessMetrics],
                  series: Mapping[str, Any], edge_a: FloatArray, sim_end_s: float,
                  starts: Mapping[int, float] | None = None) -> dict[str, Any]:
    """report.json's `faults` section: windows, drops per link, per-fault counts (summed over
    processes) with the binomial check of random losses, margins inside/outside windows.
    series: SafetyMonitor.time_series(); edge_a (E,) desired distances [m]."""
    windows = fault_windows(faults, sim_end_s, starts)
    totals: dict[int, dict[str, int]] = {}
    names = ("considered", "dropped", "delayed")
    for m in metrics.values():
        for s in m.extra.get("faults", []) or []:
            tot = totals.setdefault(int(s["index"]), dict.fromkeys(names, 0))
            for k in names:
                tot[k] += int(s.get(k, 0))
            # messages stamped at the run's end race with the stop: left out (deterministic)
            for stamp, *counts in s.get("recent", []):
                if stamp >= sim_end_s - 1e-6:
                    for k, c in zip(names, counts, strict=True):
                        tot[k] -= int(c)
    per_fault = []
    for i, f in enumerate(faults):
        tot = totals.get(i, {"considered": 0, "dropped": 0, "delayed": 0})
        entry: dict[str, Any] = {"index": i, "kind": f.kind, "spec": format_spec(f), **tot}
        entry.update(f.report(tot["considered"], tot["dropped"], tot["delayed"]))
        per_fault.append(entry)
    t = np.asarray(series.get("t", np.zeros(0)), dtype=float)
    ed = np.asarray(series.get("edge_distance", np.zeros((len(t), 0))), dtype=float)
    err = np.abs(ed - np.asarray(edge_a, dtype=float)[None, :]) if ed.size else ed
    margins = split_margins(t, series.get("min_h", {}), err, windows) if len(t) else {}
    return {
        "count": len(faults),
        "windows": windows,
        "per_fault": per_fault,
        "dropped_by_link": dropped_by_link(metrics),
        "margins": margins,
    }
