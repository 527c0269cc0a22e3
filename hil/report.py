"""``qcar-report OUT``: a bench run as one self-contained HTML page with figures (the ``report`` extra).

    qcar-report out/ [--html out/report.html]

Reads what ``qcar-bench`` left in ``OUT`` (``bench.json``, ``bus.log``, the gains file it
names) and writes ``OUT/report.html`` with its figures embedded, and each figure as
``OUT/report-*.png`` too:

1. body acceleration, passive against active, over time (the offline runs of the
   run's scenario: the bus carries no acceleration; the bus run's RMS is in the table);
2. its power spectral density, passive and active, with ISO 2631-1's Wk weighting
   applied (the frequency-weighted RMS in the legend);
3. stroke / zmax and tyre-load ratio from the bus's STATE frames, with their limits;
4. commanded (FORCE_CMD) against applied force (the plant's PLANT_STATUS);
5. the actuator-effectiveness estimate (CTRL_HEALTH) and its confidence against the
   plant's truth m_a (PLANT_STATUS);
6. the controller's mode over time (FORCE_CMD);
7. state-to-command latency, from the bus (STATE stamp to its first FORCE_CMD echo);
8. the membership weights h1..h4 from the MASS frames and the gains' premise ranges.

Then the scores table, the gains and their certificate's summary, and the versions.
matplotlib is imported only here (``pip install 'qcar[report]'``).
"""

from __future__ import annotations

import argparse
import base64
import html
import io
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from hil.verdict import PLANT_UNEXPLAINED_MAX
from qcar_rt.files import FileProblemError, writable_output
from qcar_rt.helptext import summary

INSTALL_HINT = "pip install 'qcar[report]'"


class ReportError(ValueError):
    """A bench folder the report cannot use (one line naming the file)."""


def wk_weight(f: np.ndarray) -> np.ndarray:
    """|W_k(j 2 pi f)| of ISO 2631-1:1997 (vertical whole-body vibration), band limits included.

    Band limiting (high pass f1 = 0.4 Hz, low pass f2 = 100 Hz, Butterworth, Q = 1/sqrt 2),
    acceleration-velocity transition (f3 = f4 = 12.5 Hz, Q4 = 0.63) and upward step
    (f5 = 2.37 Hz, Q5 = 0.91, f6 = 3.35 Hz, Q6 = 0.91), Table A.2.
    """
    s = 2j * np.pi * np.asarray(f, dtype=float)
    w = {k: 2 * np.pi * v for k, v in {"1": 0.4, "2": 100.0, "3": 12.5, "4": 12.5, "5": 2.37, "6": 3.35}.items()}
    q1 = q2 = 1 / math.sqrt(2)
    high = 1 / (1 + w["1"] / (q1 * s) + (w["1"] / s) ** 2)
    low = 1 / (1 + s / (q2 * w["2"]) + (s / w["2"]) ** 2)
    t = (1 + s / w["3"]) / (1 + s / (0.63 * w["4"]) + (s / w["4"]) ** 2)
    u = ((1 + s / (0.91 * w["5"]) + (s / w["5"]) ** 2) / (1 + s / (0.91 * w["6"]) + (s / w["6"]) ** 2)
         * (w["5"] / w["6"]) ** 2)
    gain: np.ndarray = np.abs(high * low * t * u)
    return gain


def psd(x: np.ndarray, dt: float, nseg: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Welch PSD (Hann, 50 % overlap) of ``x`` sampled every ``dt`` s: (f Hz, (m/s^2)^2/Hz)."""
    n = min(nseg, len(x))
    win = np.hanning(n)
    step = n // 2
    segs = [x[i:i + n] for i in range(0, len(x) - n + 1, step)]
    spec = np.mean([np.abs(np.fft.rfft((s - s.mean()) * win)) ** 2 for s in segs], axis=0)
    p = spec * dt / np.sum(win ** 2)
    p[1:-1] *= 2
    return np.fft.rfftfreq(n, dt), p


def _bus(log: Path, corner: Any) -> dict[str, np.ndarray]:
    """Time series from the bus log: STATE, FORCE_CMD, PLANT_STATUS, MASS of ``corner``; latency."""
    import can

    from can_db import Kind, decode

    ids = {k: k.frame_id(corner) for k in (Kind.STATE, Kind.FORCE_CMD, Kind.PLANT_STATUS, Kind.MASS,
                                           Kind.CTRL_HEALTH)}
    rows: dict[Any, list[tuple[float, Any]]] = {k: [] for k in ids}
    state_t: dict[int, float] = {}
    latency: list[float] = []
    for m in can.LogReader(str(log)):
        for k, fid in ids.items():
            if m.arbitration_id == fid:
                try:
                    v = decode(fid, bytes(m.data))[2]
                except ValueError:
                    break
                rows[k].append((m.timestamp, v))
                if k is Kind.STATE:
                    state_t[m.data[1] & 0x0F] = m.timestamp
                elif k is Kind.FORCE_CMD:
                    sent = state_t.pop(v.state_counter, None)  # type: ignore[union-attr]
                    if sent is not None and 0 <= m.timestamp - sent < 0.1:
                        latency.append(m.timestamp - sent)
                break
    if not rows[Kind.STATE] or not rows[Kind.FORCE_CMD]:
        raise ReportError(f"{log}: no STATE or FORCE_CMD frames of corner {corner.name}")
    t0 = rows[Kind.STATE][0][0]
    out: dict[str, np.ndarray] = {"latency_us": np.array(latency) * 1e6}
    st = rows[Kind.STATE]
    out["state_t"] = np.array([t for t, _ in st]) - t0
    out["x"] = np.array([[v.x1, v.x2, v.x3, v.x4] for _, v in st])
    fc = rows[Kind.FORCE_CMD]
    out["cmd_t"] = np.array([t for t, _ in fc]) - t0
    out["cmd_force"] = np.array([v.force for _, v in fc])
    out["cmd_mode"] = np.array([int(v.mode) for _, v in fc])
    ps = rows[Kind.PLANT_STATUS]
    out["ps_t"] = np.array([t for t, _ in ps]) - t0
    out["applied"] = np.array([v.applied_force for _, v in ps])
    out["m_a_true"] = np.array([v.fault_gain for _, v in ps])
    hl = rows[Kind.CTRL_HEALTH]
    out["health_t"] = np.array([t for t, _ in hl]) - t0
    out["m_a_est"] = np.array([v.m_a for _, v in hl])
    out["m_a_conf"] = np.array([v.confidence for _, v in hl])
    out["bank"] = np.array(bool(hl) and bool(hl[-1][1].bank))
    out["member"] = np.array([-1 if v.member == 15 else v.member for _, v in hl])
    out["supervisor"] = np.array([bool(v.supervisor) for _, v in hl])
    ms = rows[Kind.MASS]
    out["mass_t"] = np.array([t for t, _ in ms]) - t0
    out["masses"] = np.array([[v.ms, v.mu] for _, v in ms]) if ms else np.zeros((0, 2))
    return out


def _png(fig: Any, path: Path) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    data = buf.getvalue()
    path.write_bytes(data)
    return base64.b64encode(data).decode()


def build(out: Path, html_path: Path) -> list[Path]:
    """Write the report and its PNGs; returns the PNG paths."""
    try:
        import matplotlib
    except ImportError:
        raise ReportError(f"the report needs matplotlib: {INSTALL_HINT}") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from can_db import Corner, Mode
    from plant_emulator.offline import Passive, Pdc, simulate
    from plant_emulator.scenario import ScenarioError, load_scenario
    from qcar_model.gainsfile import GainsFileError, load_gains
    from qcar_model.membership import memberships
    from qcar_rt.version import versions_text

    bench_file, log = out / "bench.json", out / "bus.log"
    try:
        bench = json.loads(bench_file.read_text())
    except (OSError, ValueError) as exc:
        raise ReportError(f"{bench_file}: not a bench result ({exc})") from None
    if not log.is_file():
        raise ReportError(f"{log}: no bus log (qcar-bench writes one)")
    try:
        g = load_gains(bench["gains"])
        sc = load_scenario(bench.get("scenario_source") or bench["scenario"])
    except (KeyError, GainsFileError, ScenarioError) as exc:
        raise ReportError(f"{bench_file}: {exc}") from None
    from dataclasses import replace

    setup = replace(sc.setup, period=1.0 / float(bench.get("rate_hz", 1.0 / sc.setup.period)))
    _, tp = simulate(setup, Passive(1), trace=True)
    if g.bank:
        from hil.inloop import ServiceLaw

        _, ta = simulate(setup, ServiceLaw(g, rate=1.0 / setup.period), trace=True)
    else:
        _, ta = simulate(setup, Pdc.from_files([g]), trace=True)
    assert tp is not None and ta is not None
    ap, aa = np.asarray(tp.arrays()["accel"])[:, 0], np.asarray(ta.arrays()["accel"])[:, 0]
    tt = np.asarray(tp.arrays()["t"])
    bus = _bus(log, Corner.FL)
    run_end = float(bus["state_t"][-1])
    v = g.vehicle
    figs: list[tuple[str, str, Any]] = []

    fig, ax = plt.subplots(figsize=(9, 3.2))
    ax.plot(tt, ap, lw=0.6, color="0.55", label=f"passive, RMS {np.sqrt(np.mean(ap ** 2)):.3f} m/s²")
    ax.plot(tt, aa, lw=0.6, color="C0", label=f"active, RMS {np.sqrt(np.mean(aa ** 2)):.3f} m/s²")
    ax.set(xlabel="time (s)", ylabel="body acceleration (m/s²)",
           title="Body acceleration z̈s: passive vs active (offline runs of the run's scenario)")
    ax.legend(loc="upper right")
    figs.append(("accel", "Body acceleration over time", fig))

    fig, ax = plt.subplots(figsize=(9, 3.2))
    dt = setup.period
    for a, name, color in ((ap, "passive", "0.55"), (aa, "active", "C0")):
        f, p = psd(a, dt)
        wk = wk_weight(np.maximum(f, 1e-3))
        wrms = math.sqrt(float(np.sum(p * wk ** 2) * (f[1] - f[0])))
        ax.loglog(f[1:], p[1:], color=color, lw=0.9, label=f"{name} (Wk-weighted RMS {wrms:.3f} m/s²)")
        ax.loglog(f[1:], (p * wk ** 2)[1:], color=color, lw=0.9, ls="--")
    top = ax.get_ylim()[1]
    ax.set(xlabel="frequency (Hz)", ylabel="PSD ((m/s²)²/Hz)", xlim=(0.1, 1 / (2 * dt)), ylim=(top * 1e-9, top),
           title="Body acceleration PSD; dashed: with ISO 2631-1 Wk weighting")
    ax.legend(loc="lower left")
    figs.append(("psd", "Body acceleration spectrum", fig))

    fig, ax = plt.subplots(figsize=(9, 3.2))
    x, ms_mu = bus["x"], bus["masses"]
    ms_i = np.interp(bus["state_t"], bus["mass_t"], ms_mu[:, 0]) if len(ms_mu) else np.full(len(x), v.ms_min)
    mu_i = np.interp(bus["state_t"], bus["mass_t"], ms_mu[:, 1]) if len(ms_mu) else np.full(len(x), v.mu_min)
    ax.plot(bus["state_t"], x[:, 0] / v.zmax, lw=0.7, label="stroke x1 / zmax")
    ax.plot(bus["state_t"], v.kt * x[:, 1] / ((ms_i + mu_i) * v.g), lw=0.7, label="tyre load kt x2 / (m g)")
    for y in (-1, 1):
        ax.axhline(y, color="C3", lw=1, ls="--")
    ax.set(xlabel="time (s)", ylabel="ratio", ylim=(-1.2, 1.2),
           title="Constraints (3), (4) on the bus: |ratio| < 1 (dashed)")
    ax.legend(loc="upper right")
    figs.append(("constraints", "Stroke and tyre load against their limits", fig))

    fig, ax = plt.subplots(figsize=(9, 3.2))
    ax.plot(bus["cmd_t"], bus["cmd_force"], lw=0.6, label="commanded (FORCE_CMD)")
    if len(bus["ps_t"]):
        ax.plot(bus["ps_t"], bus["applied"], lw=1.0, marker=".", ms=2,
                label="applied (PLANT_STATUS: after delay, fault)")
    ax.set(xlabel="time (s, from the plant's first STATE)", ylabel="force (N)", xlim=(-0.05, run_end + 0.05),
           title="Commanded vs applied force")
    ax.legend(loc="upper right")
    figs.append(("force", "Commanded and applied force", fig))

    fig, ax = plt.subplots(figsize=(9, 3.0))
    if len(bus["ps_t"]):
        ax.step(bus["ps_t"], bus["m_a_true"], where="post", lw=1.2, color="k", label="truth m_a (PLANT_STATUS)")
    if len(bus["health_t"]):
        ax.plot(bus["health_t"], bus["m_a_est"], lw=1.0, color="C3", label="controller's estimate (CTRL_HEALTH)")
        ax.plot(bus["health_t"], bus["m_a_conf"], lw=0.7, color="C7", ls=":", label="its confidence")
    ax.set(xlabel="time (s)", ylabel="m_a (1)", ylim=(-0.05, 1.25), xlim=(-0.05, run_end + 0.05),
           title="Actuator effectiveness: estimate (from STATE, MASS, commands) against the plant's truth")
    ax.legend(loc="lower left", fontsize=8)
    figs.append(("health", "Actuator health: estimate against truth", fig))

    if bool(bus["bank"]) and len(bus["health_t"]):  # a design bank: which member acted, the safe one as -1
        fig, ax = plt.subplots(figsize=(9, 2.6))
        ax.step(bus["health_t"], bus["member"], where="post", lw=1.2, color="C0", label="member acting (-1: safe)")
        sup = bus["supervisor"]
        if sup.any():
            ax.plot(bus["health_t"][sup], bus["member"][sup], "x", color="C3", ms=4, label="supervisor holds safe")
        ax.set(xlabel="time (s)", ylabel="member", xlim=(-0.05, run_end + 0.05), ylim=(-1.5, len(g.bank) - 0.5),
               title=f"Design bank: the member the estimate selected ({len(g.bank)} members; CTRL_HEALTH)")
        ax.legend(loc="upper right", fontsize=8)
        figs.append(("bank", "Design bank: members over time", fig))

    fig, ax = plt.subplots(figsize=(9, 2.2))
    ax.step(bus["cmd_t"], bus["cmd_mode"], where="post", lw=1)
    ax.set_yticks([m.value for m in Mode], [m.name for m in Mode])
    ax.set(xlabel="time (s, from the plant's first STATE; before it the controller waits in INIT)",
           xlim=(-0.05, run_end + 0.05), title="Controller mode (from FORCE_CMD)")
    figs.append(("modes", "Mode timeline", fig))

    fig, ax = plt.subplots(figsize=(9, 3.0))
    lat = bus["latency_us"]
    if len(lat):
        bins = np.logspace(np.log10(max(float(lat.min()), 10.0)), np.log10(float(lat.max()) + 1.0), 60)
        ax.hist(lat, bins=list(bins), color="C2")
        ax.set_xscale("log")
        p50, p99 = np.percentile(lat, [50, 99])
        for q, name in ((p50, "p50"), (p99, "p99")):
            ax.axvline(q, color="k", lw=0.8, ls="--")
            ax.text(q, ax.get_ylim()[1] * 0.9, f" {name} {q:.0f} µs", fontsize=8)
    ax.set(xlabel="STATE to its first FORCE_CMD (µs, from the bus log)", ylabel="frames",
           title="State-to-command latency")
    figs.append(("latency", "Latency histogram", fig))

    fig, ax = plt.subplots(figsize=(9, 3.0))
    if len(ms_mu):
        h = np.array([memberships(a, b, v.ms_min, v.ms_max, v.mu_min, v.mu_max).h for a, b in ms_mu])
        for j in range(4):
            ax.plot(bus["mass_t"], h[:, j], lw=1, label=f"h{j + 1}")
    ax.set(xlabel="time (s)", ylabel="weight", ylim=(-0.05, 1.05),
           title="Membership weights h1..h4 (from MASS frames and the premise ranges)")
    ax.legend(loc="upper right", ncol=4)
    figs.append(("memberships", "Membership weights", fig))

    pngs: list[Path] = []
    blocks: list[str] = []
    for key, title, fig in figs:
        path = out / f"report-{key}.png"
        data = _png(fig, path)
        plt.close(fig)
        pngs.append(path)
        blocks.append(f'<h2>{html.escape(title)}</h2>\n<img alt="{html.escape(title)}" '
                      f'src="data:image/png;base64,{data}">')
    html_path.write_text(_page(bench, g, blocks, versions_text()))
    return pngs


def _page(bench: dict[str, Any], g: Any, blocks: list[str], versions: str) -> str:
    rows = [("passive (offline)", bench["passive"]), ("active, offline", bench["active_offline"]),
            ("active, on the bus", bench["active_bus"])]
    keys = [("rms_accel", "RMS accel (m/s²)", 4), ("peak_accel", "peak accel", 3), ("rms_stroke", "RMS stroke (m)", 5),
            ("peak_stroke_ratio", "stroke/zmax", 3), ("rms_tire", "RMS tyre", 5), ("peak_tire_ratio", "tyre peak", 3),
            ("rms_force", "RMS force (N)", 1)]
    table = "<table><tr><th></th>" + "".join(f"<th>{h}</th>" for _, h, _ in keys) + "</tr>"
    for name, m in rows:
        table += f"<tr><td>{name}</td>" + "".join(f"<td>{m[k]:.{d}f}</td>" for k, _, d in keys) + "</tr>"
    table += "</table>"
    d = g.design
    cert = (f"certified: γ = {d.gamma:.4g} for m_a ∈ [{d.fault_min:g}, {d.fault_max:g}], d ≤ {d.dbar_s * 1e3:g} ms, "
            f"|ḋ| ≤ {d.delay_rate_max:g}" if d.certified else "no certificate (uncertified gains)")
    gains = "<table>" + "".join("<tr>" + "".join(f"<td>{x:.5g}</td>" for x in row) + "</tr>" for row in g.gains)
    gains += "</table>"
    ctrl = bench.get("ctrl", {})
    lat = ctrl.get("latency_us") or {}
    summary = (f"active/passive RMS acceleration {bench['accel_ratio_bus_vs_passive']:.3f} on the bus; bus vs offline "
               f"{bench['bus_vs_offline'] * 100:+.2f} %; "
               f"constraints {'held' if bench['constraints_ok'] else 'VIOLATED'}; "
               f"controller latency p50/p99 {lat.get('p50', math.nan):.0f}/{lat.get('p99', math.nan):.0f} µs; "
               f"{'valid' if bench.get('valid', True) else 'INVALID'} run")
    v, host = bench.get("verdict") or {}, bench.get("host")
    timing = ""
    if v:
        timing = (f"plant overruns {v['plant_overrun_ratio'] * 100:.2f} % of its frames, "
                  f"{v['plant_unexplained_ratio'] * 100:.2f} % not explained by a host stall (the limit is "
                  f"{PLANT_UNEXPLAINED_MAX * 100:g} %)")
    if host:
        timing += (f"; host (stall witness): {host['stalls']} stalls, {host['stall_s'] * 1e3:.0f} ms in all, "
                   f"{host['slowdowns']} slowdowns, lost cycles {host['lost_ratio_worst_cpu'] * 100:.2f} % on the "
                   f"worst CPU{' (a storm)' if host['storm'] else ''}")
    reasons = "; ".join(v.get("reasons", [])) or (
        f"the plant overran {bench.get('plant_overrun_ratio', 0) * 100:.2f} % of its frames (more than "
        f"{PLANT_UNEXPLAINED_MAX * 100:g} %)")
    style = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}"
             "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:3px 8px;"
             "text-align:right}td:first-child{text-align:left}img{max-width:100%}h2{margin-top:1.6em}"
             "pre{background:#f4f4f4;padding:0.6em}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>qcar bench report: "
            f"{html.escape(bench['scenario'])}</title><style>{style}</style></head><body>"
            f"<h1>qcar bench: {html.escape(bench['scenario'])}</h1>"
            f"<p>gains <code>{html.escape(str(bench['gains']))}</code> ({html.escape(d.method)}, "
            f"hash {html.escape(g.content_hash[:19])}); {bench['rate_hz']:g} Hz; bus: {html.escape(bench['bus'])}</p>"
            + ("" if bench.get("valid", True) else
               "<p style='background:#fdd;border:1px solid #c00;padding:0.5em'><b>INVALID run</b>: "
               f"{html.escape(reasons)}: these figures are not a score.</p>") +
            f"<p>{html.escape(summary)}</p>" + (f"<p>{html.escape(timing)}</p>" if timing else "") +
            f"<h2>Scores</h2>{table}" + "\n".join(blocks) +
            f"<h2>Gains (rows: rules h1..h4; N/m, N/m, Ns/m, Ns/m)</h2>{gains}<p>{html.escape(cert)}</p>"
            f"<h2>Versions</h2><pre>{html.escape(versions)}</pre></body></html>\n")


def main(argv: list[str] | None = None) -> int:
    from qcar_rt.version import add_version

    ap = argparse.ArgumentParser(prog="qcar-report", description=summary(__doc__),
                                 epilog="Exit codes: 0 written, 2 bad input or a missing extra (one line).")
    add_version(ap)
    ap.add_argument("out", help="a qcar-bench output folder (bench.json, bus.log)")
    ap.add_argument("--html", help="the page to write (default OUT/report.html)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    try:
        html_path = writable_output(args.html or out / "report.html", "--html")
        pngs = build(out, Path(html_path))
    except (ReportError, FileProblemError) as exc:
        print(f"qcar-report: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {html_path} ({len(pngs)} figures, also {out}/report-*.png)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
