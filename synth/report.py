"""A design as one HTML page: frequency responses beside gamma, closed-loop poles, delay margins.

``qcar-synth report GAINS --html F`` (any gains file) and ``qcar-synth design ...
--report-html F`` (the design just made) write it, with its figures embedded and also
as ``F``'s stem + ``-*.png``. matplotlib is imported only here (``qcar[report]``).

For each T-S vertex i (masses at the premise corners, eq. 10) with its own gain K_i,
and each fault level m_a of the design's range (and m_a = 1):

* |T_{w->z1}(j w)| with the delay as e^{-j w d} at d = d-bar: x' = A_i x + m_a B_i K_i
  x(t - d) + B1_i w, z1 = C1_i x + m_a D1_i K_i x(t - d) (eqs. 2, 5), beside the certified
  gamma (an energy-gain bound, so the peak of every curve lies under it);
* the closed-loop poles at zero delay, eig(A_i + m_a B_i K_i);
* the constant-delay margin: the loop u = m_a K_i x is SISO, L(s) = m_a K_i (sI - A_i)^-1 B_i
  with A_i stable (the passive car), the characteristic equation 1 - L(s) e^{-s d} = 0; at
  each frequency where |L(j w)| = 1 the delay that puts L e^{-j w d} on 1 is
  arg L(j w) / w (mod 2 pi / w); the margin is the least of them (infinite if |L| < 1
  everywhere). Reference: K. Gu, V. Kharitonov, J. Chen, *Stability of Time-Delay
  Systems* (2003), Sec. 2.2.
"""

from __future__ import annotations

import base64
import html
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from qcar_model.gainsfile import GainsFile
from qcar_model.vertices import vertex_masses, vertices

INSTALL_HINT = "pip install 'qcar[report]'"
FREQ_HZ = np.logspace(-1, 2, 1200)


class DesignReportError(ValueError):
    """The report cannot be made (one line)."""


def fault_levels(g: GainsFile) -> list[float]:
    d = g.design
    levels = sorted({d.fault_min, (d.fault_min + d.fault_max) / 2, d.fault_max, 1.0})
    return [m for m in levels if m > 0]


def response(A: np.ndarray, B: np.ndarray, B1: np.ndarray, C1: np.ndarray, D1: np.ndarray, K: np.ndarray,
             m_a: float, d: float, f: np.ndarray = FREQ_HZ) -> np.ndarray:
    """|T_{w->z1}(j 2 pi f)| with the delay d (see the module docstring)."""
    out = np.empty(len(f))
    n = A.shape[0]
    for i, w in enumerate(2 * np.pi * f):
        e = m_a * np.exp(-1j * w * d)
        x = np.linalg.solve(1j * w * np.eye(n) - A - e * (B @ K), B1)
        out[i] = abs(((C1 + e * D1 @ K) @ x).item())
    return out


def delay_margin(A: np.ndarray, B: np.ndarray, K: np.ndarray, m_a: float) -> float:
    """The least constant delay (s) that destabilises u = m_a K x(t - d), or inf (see the module docstring)."""
    w = 2 * np.pi * np.logspace(-2, 3, 6000)
    n = A.shape[0]
    L = np.array([(m_a * K @ np.linalg.solve(1j * wk * np.eye(n) - A, B)).item() for wk in w])
    mag = np.abs(L) - 1.0
    margins = []
    for k in np.nonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))[0]:
        a = mag[k] / (mag[k] - mag[k + 1])  # linear crossing between the two samples
        wc = w[k] + a * (w[k + 1] - w[k])
        lc = L[k] + a * (L[k + 1] - L[k])
        margins.append((np.angle(lc) % (2 * np.pi)) / wc)
    return float(min(margins)) if margins else math.inf


def build(g: GainsFile, html_path: Path) -> list[Path]:
    """Write the page and its PNGs; returns the PNG paths."""
    try:
        import matplotlib
    except ImportError:
        raise DesignReportError(f"the report needs matplotlib: {INSTALL_HINT}") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from qcar_rt.version import versions_text

    v, d = g.vehicle, g.design
    verts, masses, levels = vertices(v), vertex_masses(v), fault_levels(g)
    K = np.asarray(g.gains, dtype=float)
    figs: list[tuple[str, str, Any]] = []
    fig, axs = plt.subplots(2, 2, figsize=(10, 6.5), sharex=True, sharey=True)
    peak = 0.0
    for i, ax in enumerate(axs.flat):
        p = verts[i]
        for m in levels:
            r = response(p.A, p.B, p.B1, p.C1, p.D1, K[i:i + 1], m, d.dbar_s)
            peak = max(peak, float(r.max()))
            ax.loglog(FREQ_HZ, r, lw=1, label=f"m_a = {m:g}" + (" (beyond the range)" if m > d.fault_max else ""))
        if d.gamma:
            ax.axhline(d.gamma, color="C3", ls="--", lw=1, label=f"γ = {d.gamma:.3g}")
        ax.set_title(f"vertex {i + 1}: ms = {masses[i][0]:g}, mu = {masses[i][1]:g} kg", fontsize=9)
        ax.grid(True, which="both", lw=0.3)
    axs[1, 0].set_xlabel("frequency (Hz)")
    axs[1, 1].set_xlabel("frequency (Hz)")
    axs[0, 0].set_ylabel("|T w→z1| ((m/s²)/(m/s))")
    axs[1, 0].set_ylabel("|T w→z1|")
    axs[0, 0].legend(fontsize=8)
    fig.suptitle(f"Road velocity to body acceleration, delay d̄ = {d.dbar_s * 1e3:g} ms, each vertex with its gain")
    figs.append(("freq", "Frequency response beside γ", fig))

    fig, ax = plt.subplots(figsize=(8, 4.5))
    rows = []
    for i, p in enumerate(verts):
        for m in levels:
            ev = np.linalg.eigvals(p.A + m * p.B @ K[i:i + 1])
            ax.plot(ev.real, ev.imag, "x", ms=6, color=f"C{levels.index(m)}",
                    label=f"m_a = {m:g}" if i == 0 else None)
            rows.append((i + 1, m, float(ev.real.max()), delay_margin(p.A, p.B, K[i:i + 1], m)))
    ax.axvline(0, color="k", lw=0.8)
    ax.set(xlabel="Re (1/s)", ylabel="Im (rad/s)", title="Closed-loop poles at zero delay (all four vertices)")
    ax.legend(fontsize=8)
    ax.grid(True, lw=0.3)
    figs.append(("poles", "Closed-loop poles", fig))

    pngs, blocks = [], []
    for key, title, f in figs:
        path = html_path.with_name(f"{html_path.stem}-{key}.png")
        buf = io.BytesIO()
        f.savefig(buf, format="png", dpi=110, bbox_inches="tight")
        plt.close(f)
        path.write_bytes(buf.getvalue())
        pngs.append(path)
        blocks.append(f'<h2>{html.escape(title)}</h2><img alt="{html.escape(title)}" '
                      f'src="data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}">')
    table = ("<table><tr><th>vertex</th><th>m_a</th><th>max Re(pole) (1/s)</th><th>delay margin (ms)</th></tr>" +
             "".join(f"<tr><td>{i}</td><td>{m:g}</td><td>{re:.3f}</td>"
                     f"<td>{'∞' if math.isinf(dm) else f'{dm * 1e3:.1f}'}</td></tr>" for i, m, re, dm in rows) +
             "</table>")
    worst = min(r[3] for r in rows)
    cert = (f"certified: γ = {d.gamma:.4g} over m_a ∈ [{d.fault_min:g}, {d.fault_max:g}], "
            f"d(t) ≤ {d.dbar_s * 1e3:g} ms, |ḋ| ≤ {d.delay_rate_max:g} ({d.method}, {d.variant})" if d.certified else
            f"no certificate ({d.method}): the curves are this file's gains, the γ line (if any) is the file's claim")
    gains = "<table>" + "".join("<tr>" + "".join(f"<td>{x:.5g}</td>" for x in row) + "</tr>" for row in K) + "</table>"
    style = ("body{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}table{border-collapse:collapse}"
             "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}img{max-width:100%}"
             "pre{background:#f4f4f4;padding:0.6em}")
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>qcar design: {html.escape(g.path)}</title>"
            f"<style>{style}</style></head><body><h1>qcar design report</h1>"
            f"<p><code>{html.escape(g.path)}</code>, hash {html.escape(g.content_hash[:19])}</p>"
            f"<p>{html.escape(cert)}</p><p>peak |T| over the vertices and fault levels at d̄: {peak:.3g}"
            f"{f' (γ {d.gamma:.3g})' if d.gamma else ''}; least constant-delay margin "
            f"{'∞' if math.isinf(worst) else f'{worst * 1e3:.1f} ms'} (design bound d̄ = {d.dbar_s * 1e3:g} ms)</p>"
            + "\n".join(blocks) + f"<h2>Per vertex and fault level</h2>{table}"
            f"<h2>Gains (rows: rules h1..h4)</h2>{gains}<h2>Versions</h2><pre>{html.escape(versions_text())}</pre>"
            "</body></html>\n")
    html_path.write_text(page)
    return pngs
