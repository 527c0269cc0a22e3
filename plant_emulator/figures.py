"""The paper's Figs. 3-10 reproduced offline, each beside the claim it checks (``qcar-plant figures``).

Section V of the paper shows, passive against active, on the sine road (38) and the bump (39):

* Figs. 3-6: the standard controller K_s (eq. 37) without delay or fault: body
  acceleration and actuator force (Figs. 3, 5), stroke and tyre-load constraint ratios
  (Figs. 4, 6);
* Figs. 7-10: with the actuator delay d(t) = 5 + 5 sin(t/50) ms and the fault
  m_a = 0.3, K_s against the reliable K_a (eq. 40): the same four quantities.

The claims (the text around the figures): the active maximum body acceleration is below
the passive one, |x1|/z_max < 1, and the tyre-load ratio k_t x2/((m_s + m_u) g) < 1;
with delay and fault, K_a's maximum body acceleration is below K_s's (Figs. 7 and 9).
Each is measured on the run drawn and printed beside its figure, held or not.

Runs use the offline emulator (compiled kernels where installed) with the paper's
masses m_s(t) = 973 + 100 sin t, m_u(t) = 114 + 10 cos t; matplotlib is imported only
here (the ``report`` extra).
"""

from __future__ import annotations

import base64
import html
import io
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plant_emulator.offline import Controller, Passive, Pdc, simulate
from plant_emulator.physics import tire_load_ratio
from plant_emulator.profiles import Delay, Fault
from plant_emulator.scenario import load_scenario
from plant_emulator.sim import Setup
from qcar_model.gainsfile import load_gains

Array = NDArray[np.float64]
INSTALL_HINT = "pip install 'qcar[report]'"
#: The paper's gains, shipped with qcar_model (eqs. 37 and 40).
KS, KA = "paper_Ks.toml", "paper_Ka.toml"
#: The fault of Figs. 7-10 (the middle of the reliable design's range [0.1, 0.5]).
FAULT = 0.3


class FiguresError(RuntimeError):
    """The figures cannot be made (a missing extra); the message says what to install."""


@dataclass(frozen=True)
class Run:
    name: str
    t: Array
    accel: Array
    force: Array
    stroke: Array  # x1 / zmax
    tyre: Array  # kt x2 / ((ms + mu) g)

    @property
    def peaks(self) -> dict[str, float]:
        return {"accel": float(np.max(np.abs(self.accel))), "stroke": float(np.max(np.abs(self.stroke))),
                "tyre": float(np.max(np.abs(self.tyre)))}


def _run(setup: Setup, ctrl: Controller, name: str) -> Run:
    _, tr = simulate(setup, ctrl, trace=True)
    assert tr is not None
    a = tr.arrays()
    t, x = a["t"], a["x"][:, :, 0]
    ms, mu = setup.masses.at(t)
    v = setup.vehicle
    return Run(name, t, a["accel"][:, 0], a["force"][:, 0], x[:, 0] / v.zmax,
               np.asarray(tire_load_ratio(v, x.T, ms, mu), dtype=np.float64))


def _shipped(name: str) -> Path:
    from importlib import resources

    return Path(str(resources.files("qcar_model").joinpath(f"data/{name}")))


def cases() -> list[tuple[str, str, Setup, list[tuple[str, Controller]]]]:
    """(figure pair, road, setup, controllers) for Figs. 3/4, 5/6, 7/8, 9/10."""
    ks, ka = load_gains(_shipped(KS)), load_gains(_shipped(KA))
    out: list[tuple[str, str, Setup, list[tuple[str, Controller]]]] = []
    for figs, road, scen in (("3, 4", "sine road (38)", "paper_sine"), ("5, 6", "bump (39)", "paper_bump")):
        s = load_scenario(scen).setup
        out.append((figs, road, replace(s, delay=Delay(0.0, 0.0), fault=Fault.constant(1.0)),
                    [("active, K_s (no delay, no fault)", Pdc.from_files([ks]))]))
    for figs, road, scen in (("7, 8", "sine road (38)", "paper_sine"), ("9, 10", "bump (39)", "paper_bump")):
        s = load_scenario(scen).setup
        out.append((figs, road, replace(s, delay=Delay(), fault=Fault.constant(FAULT)),
                    [("active, K_s", Pdc.from_files([ks])), ("active, K_a (reliable)", Pdc.from_files([ka]))]))
    return out


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    return buf.getvalue()


def claims(passive: Run, active: list[Run], with_fault: bool) -> list[tuple[str, str, bool]]:
    """(claim, measured, held) for one figure pair."""
    p = passive.peaks
    out = []
    for r in active:
        a = r.peaks
        out.append((f"{r.name}: maximum body acceleration below passive",
                    f"{a['accel']:.3f} against {p['accel']:.3f} m/s²", a["accel"] < p["accel"]))
        out.append((f"{r.name}: |x1|/z_max < 1", f"peak {a['stroke']:.3f}", a["stroke"] < 1.0))
        out.append((f"{r.name}: tyre-load ratio < 1", f"peak {a['tyre']:.3f}", a["tyre"] < 1.0))
    if with_fault and len(active) == 2:
        s, k = active[0].peaks["accel"], active[1].peaks["accel"]
        out.append(("with delay and fault, K_a's maximum body acceleration below K_s's (Figs. 7, 9)",
                    f"{k:.3f} against {s:.3f} m/s²", k < s))
    return out


def build(out: Path) -> tuple[Path, list[Path], list[tuple[str, str, bool]]]:
    """Write ``out/figures.html``, ``out/fig-N.png`` and each pair's plotted series (``out/fig-A-B.npz``: ``t``,
    ``names`` and ``accel_i``, ``force_i``, ``stroke_i``, ``tyre_i``, run 0 the passive car); returns the page, the
    PNGs and every claim."""
    try:
        import matplotlib
    except ImportError:
        raise FiguresError(f"the figures need matplotlib: {INSTALL_HINT}") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    blocks, pngs, every = [], [], []
    for figs, road, setup, ctrls in cases():
        passive = _run(setup, Passive(1), "passive")
        active = [_run(setup, c, name) for name, c in ctrls]
        n_a, n_b = (int(f) for f in figs.split(","))
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5.4), sharex=True)
        ax1.plot(passive.t, passive.accel, color="0.6", lw=1, label="passive")
        for i, r in enumerate(active):
            ax1.plot(r.t, r.accel, lw=1, color=f"C{i}", label=r.name)
            ax2.plot(r.t, r.force, lw=1, color=f"C{i}", label=r.name)
        ax1.set(ylabel="body acceleration (m/s²)", title=f"Fig. {n_a} (a): body acceleration, {road}")
        ax2.set(xlabel="time (s)", ylabel="applied force (N)", title=f"Fig. {n_a} (b): actuator force")
        ax1.legend(fontsize=8)
        fig_a = _png(fig)
        plt.close(fig)
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5.4), sharex=True)
        for ax, key, what in ((ax1, "stroke", "x1/z_max"), (ax2, "tyre", "kt x2/((ms+mu) g)")):
            ax.plot(passive.t, getattr(passive, key), color="0.6", lw=1, label="passive")
            for i, r in enumerate(active):
                ax.plot(r.t, getattr(r, key), lw=1, color=f"C{i}", label=r.name)
            for lim in (1.0, -1.0):
                ax.axhline(lim, color="r", lw=0.8, ls="--")
            ax.set(ylabel=what)
        ax1.set(title=f"Fig. {n_b} (a): suspension deflection constraint, {road}")
        ax2.set(xlabel="time (s)", title=f"Fig. {n_b} (b): tyre-load constraint")
        ax1.legend(fontsize=8)
        fig_b = _png(fig)
        plt.close(fig)
        cl = claims(passive, active, with_fault=n_a >= 7)
        every += cl
        # the plotted series, for a reviewer (or a test) to measure the claims again without this code
        np.savez_compressed(out / f"fig-{n_a}-{n_b}.npz", t=passive.t,
                            names=np.array([r.name for r in [passive, *active]]),
                            **{f"{key}_{i}": getattr(r, key) for i, r in enumerate([passive, *active])
                               for key in ("accel", "force", "stroke", "tyre")})
        rows = "".join(f"<tr><td>{html.escape(c)}</td><td>{html.escape(m)}</td>"
                       f"<td style='color:{'green' if ok else 'red'}'>{'holds' if ok else 'DOES NOT HOLD'}</td></tr>"
                       for c, m, ok in cl)
        imgs = ""
        for n, data in ((n_a, fig_a), (n_b, fig_b)):
            path = out / f"fig-{n}.png"
            path.write_bytes(data)
            pngs.append(path)
            imgs += f"<img alt='Fig. {n}' src='data:image/png;base64,{base64.b64encode(data).decode()}'>"
        title = "without delay or fault, K_s" if n_a < 7 else f"with delay d(t) and fault m_a = {FAULT:g}, K_s and K_a"
        blocks.append(f"<h2>Figs. {figs}: {html.escape(road)}, {html.escape(title)}</h2>{imgs}"
                      f"<table><tr><th>the paper's claim</th><th>measured</th><th></th></tr>{rows}</table>")
    page = out / "figures.html"
    held = sum(ok for _, _, ok in every)
    page.write_text("<!doctype html><html><head><meta charset='utf-8'><title>qcar: the paper's Figs. 3-10</title>"
                    "<style>body{font-family:sans-serif;max-width:1000px;margin:2em auto}img{max-width:100%}"
                    "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:3px 8px}</style></head><body>"
                    f"<h1>The paper's Figs. 3-10, reproduced</h1><p>{held} of {len(every)} claims hold on these runs "
                    "(offline emulator, the paper's masses; passive in grey).</p>" + "".join(blocks) +
                    "</body></html>\n")
    return page, pngs, every
