"""numba kernels of :mod:`plant_emulator.fullcar` (imported only when numba is installed).

The 7-DOF full vehicle of :mod:`qcar_model.fullcar` written on its forces (no matrices):
per RK4 stage, four corner heights from the body, four suspension and tyre forces, three
body and four wheel accelerations. Plain arrays in, arrays out. The state is
``s = [q (7), q' (7), zr (4)]`` with the road heights integrated from their velocity,
as the quarter car integrates ``x2 = zu - zr``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from plant_emulator._jit import FAST

NS = 18  # state length


@njit(cache=True, error_model="numpy", fastmath=FAST, inline="always")
def _rhs(s, f, w, P, par, out):  # type: ignore[no-untyped-def]
    """The state's derivative into ``out`` under applied forces ``f`` (4) and road velocities ``w`` (4).

    ``par`` rows: 0 ``[1/ms, 1/iy, 1/ix, ...]``, 1 ``1/mu``, 2 ``ks``, 3 ``cs``, 4 ``kt``, 5 ``ct`` (per corner).
    """
    fz = 0.0
    fp = 0.0
    fr = 0.0
    for c in range(4):
        zs = s[0] + P[c, 1] * s[1] + P[c, 2] * s[2]
        vs = s[7] + P[c, 1] * s[8] + P[c, 2] * s[9]
        zu = s[3 + c]
        vu = s[10 + c]
        F = -par[2, c] * (zs - zu) - par[3, c] * (vs - vu) + f[c]  # on the body, up
        fz += F
        fp += P[c, 1] * F
        fr += P[c, 2] * F
        out[10 + c] = (-F - par[4, c] * (zu - s[14 + c]) - par[5, c] * (vu - w[c])) * par[1, c]
        out[3 + c] = vu
        out[14 + c] = w[c]
    out[0], out[1], out[2] = s[7], s[8], s[9]
    out[7], out[8], out[9] = fz * par[0, 0], fp * par[0, 1], fr * par[0, 2]


@njit(cache=True, error_model="numpy", fastmath=FAST)
def rk4_step(s, f3, w, h, P, par):  # type: ignore[no-untyped-def]
    """One RK4 step of length ``h`` in place; ``f3`` (3, 4) the applied forces at its start, middle and end,
    ``w`` (4) the road velocities (the mean over the step)."""
    k1, k2, k3, k4, y = np.empty(NS), np.empty(NS), np.empty(NS), np.empty(NS), np.empty(NS)
    _rhs(s, f3[0], w, P, par, k1)
    for i in range(NS):
        y[i] = s[i] + 0.5 * h * k1[i]
    _rhs(y, f3[1], w, P, par, k2)
    for i in range(NS):
        y[i] = s[i] + 0.5 * h * k2[i]
    _rhs(y, f3[1], w, P, par, k3)
    for i in range(NS):
        y[i] = s[i] + h * k3[i]
    _rhs(y, f3[2], w, P, par, k4)
    for i in range(NS):
        s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True, error_model="numpy", fastmath=FAST, inline="always")
def frame(k, period, nsub, s, P, par, ht, hu, hn, hcur, delay, lag, lag_tau, limit,  # type: ignore[no-untyped-def]
          ftab_t, ftab_g, fcur, w, f3, limited):
    """Advance frame k (t_k to t_k + period) in place: the four actuators and ``nsub`` RK4 sub-steps.

    Commands: ``ht``/``hu`` (4, cap) stamps and values per corner, ``hn`` (4) how many,
    ``hcur`` (4) a cursor per corner (-1 before the first). Each corner applies the newest
    command stamped at or before ``t - delay_c`` (zero before the first): zero-order hold,
    as a command frame on a bus; at a sub-step's end its left limit, so that a command due
    exactly there starts with the next sub-step (a held input, not a spike in k4). Then a
    first-order lag (exact for the stage's input held over the half step), the corner's
    effectiveness from its step table (``fcur`` cursors) and its force limit (``limited``
    counts the cut samples). ``w`` (nsub, 4): road velocity per sub-step and corner.
    ``f3`` (3, 4) holds the last sub-step's stage forces on return (``f3[2]``: at t_k+1).
    """
    h = period / nsub
    tk = k * period
    ws = np.empty(4)
    decay = np.empty(4)
    for c in range(4):
        decay[c] = np.exp(-0.5 * h / lag_tau[c]) if lag_tau[c] > 0.0 else 0.0
    for m in range(nsub):
        t0 = tk + m * h
        for st in range(3):
            t = t0 + 0.5 * h * st
            for c in range(4):
                q = t - delay[c] + (1e-9 if st < 2 else -1e-9)
                i = hcur[c]
                while i + 1 < hn[c] and ht[c, i + 1] <= q:
                    i += 1
                hcur[c] = i
                u = 0.0 if i < 0 else hu[c, i]
                if lag_tau[c] > 0.0:
                    if st > 0:
                        lag[c] = u + (lag[c] - u) * decay[c]
                    u = lag[c]
                j = fcur[c]
                while j + 1 < ftab_t.shape[1] and ftab_t[c, j + 1] <= t:
                    j += 1
                fcur[c] = j
                v = ftab_g[c, j] * u
                if abs(v) > limit[c]:
                    v = limit[c] if v > 0 else -limit[c]
                    if st == 2:
                        limited[c] += 1
                f3[st, c] = v
        for c in range(4):
            ws[c] = w[m, c]
        rk4_step(s, f3, ws, h, P, par)


@njit(cache=True, error_model="numpy", fastmath=FAST)
def outputs(s, f_end, P, par, zmax, static_tyre, acc, corner, xq):  # type: ignore[no-untyped-def]
    """The frame end's figures: ``acc`` (3) heave, pitch, roll accelerations under forces ``f_end``;
    ``corner`` (4, 3) stroke / zmax, dynamic tyre load / static, force; ``xq`` (4, 4) each corner's
    quarter-car state ``[zs - zu, zu - zr, zs', zu']`` (what its STATE frame carries)."""
    out = np.empty(NS)
    w0 = np.zeros(4)  # the road velocity enters only the wheels' equations, not the body's
    _rhs(s, f_end, w0, P, par, out)
    acc[0], acc[1], acc[2] = out[7], out[8], out[9]
    for c in range(4):
        x0 = s[0] + P[c, 1] * s[1] + P[c, 2] * s[2] - s[3 + c]
        x1 = s[3 + c] - s[14 + c]
        xq[c, 0], xq[c, 1] = x0, x1
        xq[c, 2] = s[7] + P[c, 1] * s[8] + P[c, 2] * s[9]
        xq[c, 3] = s[10 + c]
        corner[c, 0], corner[c, 1], corner[c, 2] = x0 / zmax, par[4, c] * x1 / static_tyre[c], f_end[c]


@njit(cache=True, error_model="numpy", fastmath=FAST)
def closed_loop(frames, period, nsub, s, P, par, gains, delay, lag_tau, limit,  # type: ignore[no-untyped-def]
                ftab_t, ftab_g, w, zmax, static_tyre, tr_acc, tr_corner, limited):
    """A whole offline run of four corner controllers on the full vehicle.

    Frame k: each corner's law ``u_c = K[c] y`` on the four corners' quarter-car states at
    t_k side by side (``y`` (16), the four STATE frames; a decentralised law is block
    diagonal), stamped
    t_k, then :func:`frame`. ``w`` (frames * nsub, 4): road velocity per sub-step and
    corner. Out: ``tr_acc`` (frames, 3) and ``tr_corner`` (frames, 4, 3), the
    :func:`outputs` at every frame end; ``limited`` (4) the cut force samples.
    """
    ht = np.empty((4, frames))
    hu = np.empty((4, frames))
    hn = np.zeros(4, dtype=np.int64)
    hcur = np.full(4, -1, dtype=np.int64)
    fcur = np.zeros(4, dtype=np.int64)
    lag = np.zeros(4)
    f3 = np.zeros((3, 4))
    xq = np.zeros((4, 4))
    y = np.empty(16)
    for k in range(frames):
        tk = k * period
        for c in range(4):
            y[4 * c] = s[0] + P[c, 1] * s[1] + P[c, 2] * s[2] - s[3 + c]
            y[4 * c + 1] = s[3 + c] - s[14 + c]
            y[4 * c + 2] = s[7] + P[c, 1] * s[8] + P[c, 2] * s[9]
            y[4 * c + 3] = s[10 + c]
        for c in range(4):
            u = 0.0
            for j in range(16):
                u += gains[c, j] * y[j]
            ht[c, k] = tk
            hu[c, k] = u
            hn[c] = k + 1
        frame(k, period, nsub, s, P, par, ht, hu, hn, hcur, delay, lag, lag_tau, limit, ftab_t, ftab_g, fcur,
              w[k * nsub:(k + 1) * nsub], f3, limited)
        outputs(s, f3[2], P, par, zmax, static_tyre, tr_acc[k], tr_corner[k], xq)
