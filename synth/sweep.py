"""The design envelope as a campaign: one Theorem 2 design per (d-bar, fault range), each a task.

:func:`sweep_point` is the task: a plain function of its parameters (the vehicle as its
tables), deterministic, returning JSON. Per point it gives the certified gamma of the
design, the delay margins of the designed gain at the fault levels asked for, and the
ride it buys: the RMS body acceleration per unit of white road velocity (the H2 norm
w -> z1 of the frozen closed loop at the nominal masses, no delay) over the passive car's,
healthy (m_a = 1) and at the range's worst fault (m_a = its minimum). Analytic, not a
simulation: the trade-off between the designs, not a road score.

:func:`tasks` builds the grid (every d-bar with every fault range), :func:`rows` the tidy
table, :func:`figures` the PNGs (matplotlib, the ``report`` extra).
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from qcar_model.vehicle import Vehicle, vehicle_from_tables
from qcar_rt.campaign import Task
from synth.lmis import Spec

COLUMNS = ("dbar_ms", "fault_min", "fault_max", "gamma", "seconds", "rms_healthy", "rms_faulty",
           "margin_ms_at")


def _h2(A: np.ndarray, B1: np.ndarray, C: np.ndarray) -> float:
    from scipy.linalg import solve_continuous_lyapunov

    if np.max(np.linalg.eigvals(A).real) >= 0:
        return math.inf
    W = solve_continuous_lyapunov(A, -B1 @ B1.T)
    return float(np.sqrt(np.trace(C @ W @ C.T)))


def ride_ratio(v: Vehicle, K: np.ndarray, m_a: float) -> float:
    """H2(w -> z1) of u = m_a K x at the nominal masses, over the passive car's (below 1: a better ride)."""
    from qcar_model.vertices import plant_matrices

    p = plant_matrices(v, 0.5 * (v.ms_min + v.ms_max), 0.5 * (v.mu_min + v.mu_max))
    act = _h2(p.A + m_a * p.B @ K, p.B1, p.C1 + m_a * p.D1 @ K)
    return act / _h2(p.A, p.B1, p.C1)


def sweep_point(vehicle: dict[str, Any], dbar: float, lo: float, hi: float, delay_rate_max: float, rho: float,
                solver: str, m_as: tuple[float, ...]) -> dict[str, Any]:
    """One point of the sweep (a campaign task): gamma, delay margins, healthy and faulty ride."""
    from qcar_model.vertices import vertices
    from synth.design import DesignError, design
    from synth.report import delay_margin

    v = vehicle_from_tables(vehicle, "sweep")
    spec = Spec("reliable", dbar, delay_rate_max, lo, hi, rho)
    t0 = time.perf_counter()
    out: dict[str, Any] = {"dbar_ms": dbar * 1e3, "fault_min": lo, "fault_max": hi}
    try:
        res = design(v, spec, solver=solver, slack=0.0, log=lambda m: None)
    except DesignError as exc:
        return out | {"gamma": None, "seconds": time.perf_counter() - t0, "error": str(exc), "margins_ms": {},
                      "rms_healthy": None, "rms_faulty": None}
    K = np.asarray(res.K, dtype=float)
    margins = {f"{m:g}": 1e3 * min(delay_margin(p.A, p.B, K[i:i + 1], m) for i, p in enumerate(vertices(v)))
               for m in m_as}
    return out | {"gamma": res.gamma, "seconds": time.perf_counter() - t0, "margins_ms": margins,
                  "rms_healthy": ride_ratio(v, K[0:1], 1.0), "rms_faulty": ride_ratio(v, K[0:1], lo)}


def tasks(v: Vehicle, dbars: list[float], faults: list[tuple[float, float]], delay_rate_max: float, rho: float,
          solver: str, m_as: tuple[float, ...]) -> list[Task]:
    """Every d-bar with every fault range, d-bar first."""
    vt = {"vehicle": {k: getattr(v, k) for k in ("name", "ks", "kt", "cs", "ct", "zmax", "g")},
          "premise": {"ms_min": v.ms_min, "ms_max": v.ms_max, "mu_min": v.mu_min, "mu_max": v.mu_max}}
    out = []
    for d in dbars:
        for lo, hi in faults:
            key = {"kind": "sweep", "vehicle": vt, "dbar": d, "fault": [lo, hi], "delay_rate_max": delay_rate_max,
                   "rho": rho, "solver": solver, "m_a": list(m_as)}
            out.append(Task(key, sweep_point, (vt, d, lo, hi, delay_rate_max, rho, solver, tuple(m_as)),
                            f"d-bar {d * 1e3:g} ms, m_a [{lo:g}, {hi:g}]"))
    return out


def write_csv(points: list[dict[str, Any]], path: Path) -> None:
    """The tidy table: one row per point and fault level of the margins."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["dbar_ms", "fault_min", "fault_max", "gamma", "seconds", "rms_healthy", "rms_faulty", "m_a",
                    "delay_margin_ms"])
        for p in points:
            for m, dm in (p["margins_ms"] or {"": None}).items():
                w.writerow([p["dbar_ms"], p["fault_min"], p["fault_max"], p["gamma"], round(p["seconds"], 3),
                            p["rms_healthy"], p["rms_faulty"], m, dm])
    tmp.replace(path)


def figures(points: list[dict[str, Any]], out: Path) -> list[Path]:
    """gamma over (d-bar, fault range), the delay margins, the healthy-against-faulty ride: three PNGs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dbars = sorted({p["dbar_ms"] for p in points})
    faults = sorted({(p["fault_min"], p["fault_max"]) for p in points})
    by = {(p["dbar_ms"], p["fault_min"], p["fault_max"]): p for p in points}
    paths = []
    fig, ax = plt.subplots(figsize=(7, 3.6))
    G = np.array([[by[(d, lo, hi)]["gamma"] or np.nan for d in dbars] for lo, hi in faults], dtype=float)
    im = ax.imshow(G, aspect="auto", cmap="viridis", origin="lower")
    ax.set(xticks=range(len(dbars)), xticklabels=[f"{d:g}" for d in dbars], yticks=range(len(faults)),
           yticklabels=[f"[{lo:g}, {hi:g}]" for lo, hi in faults], xlabel="d-bar (ms)", ylabel="fault range m_a",
           title="Certified gamma (Theorem 2); blank: infeasible")
    for i in range(len(faults)):
        for j in range(len(dbars)):
            if np.isfinite(G[i, j]):
                ax.text(j, i, f"{G[i, j]:.1f}", ha="center", va="center", color="w", fontsize=8)
    fig.colorbar(im, ax=ax)
    paths.append(_save(fig, out / "sweep-gamma.png"))
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for p in points:
        if p["margins_ms"]:
            ms = sorted(p["margins_ms"].items(), key=lambda kv: float(kv[0]))
            ax.plot([float(m) for m, _ in ms], [d for _, d in ms], marker="o", lw=1,
                    label=f"{p['dbar_ms']:g} ms, [{p['fault_min']:g}, {p['fault_max']:g}]")
    ax.set(xlabel="m_a", ylabel="constant-delay margin (ms)", title="Delay margins of the designed gains")
    ax.legend(fontsize=6, ncol=2)
    paths.append(_save(fig, out / "sweep-margins.png"))
    fig, ax = plt.subplots(figsize=(6, 4))
    for p in points:
        if p["rms_healthy"] is not None:
            ax.plot(p["rms_healthy"], p["rms_faulty"], "o")
            ax.annotate(f"{p['dbar_ms']:g} ms [{p['fault_min']:g}, {p['fault_max']:g}]",
                        (p["rms_healthy"], p["rms_faulty"]), fontsize=6)
    ax.set(xlabel="RMS accel / passive, healthy (m_a = 1)", ylabel="at the range's worst fault",
           title="Healthy against faulty ride of the designs swept (H2, nominal masses)")
    paths.append(_save(fig, out / "sweep-tradeoff.png"))
    return paths


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
