"""numba kernels of :mod:`plant_emulator.compiled` (imported only when numba is installed).

Plain arrays and scalars in, arrays out: no Python objects cross into compiled code.
The RK4 is the scheme of :func:`plant_emulator.physics.frame_maps` written on the
state instead of on matrices (k1..k4 of eq. (1) at the sub-step's start, middle,
middle and end), so both kernels differ only in floating-point rounding.

Profile kinds (see :func:`plant_emulator.compiled.pack_setup`): masses and delay are a
sinusoid (0) or a table (1); the fault is a step table; the road is a sum of sines
(0), a cosine bump (1) or a piecewise-linear table (2).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: LLVM's fast-math flags for every kernel: contract (FMA), reciprocal, reassociation, no signed zeros.
#: Not the flags that assume no NaN or inf: an infinite force limit and NaN checks must keep their meaning.
FAST = {"contract", "arcp", "reassoc", "nsz"}

SINE, TABLE = 0, 1
ROAD_SINE, ROAD_BUMP, ROAD_TABLE = 0, 1, 2


@njit(cache=True, error_model="numpy", fastmath=FAST, inline="always")
def _rhs(x0, x1, x2, x3, f, w, ims, imu, ks, cs, kt, ct):  # type: ignore[no-untyped-def]
    """Eq. (1): the state's derivative under applied force ``f`` and road velocity ``w``."""
    return (x2 - x3, x3 - w, (-ks * x0 - cs * (x2 - x3) + f) * ims,
            (ks * x0 + cs * (x2 - x3) - kt * x1 - ct * (x3 - w) - f) * imu)


@njit(cache=True, error_model="numpy", fastmath=FAST, inline="always")
def _substep(x0, x1, x2, x3, f, w, ims, imu, h, ks, cs, kt, ct):  # type: ignore[no-untyped-def]
    """One RK4 step of eq. (1); ``f``, ``w``, ``ims``, ``imu`` hold the start, middle and end stage values."""
    hh = 0.5 * h
    a1, b1, c1, d1 = _rhs(x0, x1, x2, x3, f[0], w[0], ims[0], imu[0], ks, cs, kt, ct)  # k1 at the start
    a2, b2, c2, d2 = _rhs(x0 + hh * a1, x1 + hh * b1, x2 + hh * c1, x3 + hh * d1, f[1], w[1], ims[1], imu[1],
                          ks, cs, kt, ct)  # k2, k3 at the middle
    a3, b3, c3, d3 = _rhs(x0 + hh * a2, x1 + hh * b2, x2 + hh * c2, x3 + hh * d2, f[1], w[1], ims[1], imu[1],
                          ks, cs, kt, ct)
    a4, b4, c4, d4 = _rhs(x0 + h * a3, x1 + h * b3, x2 + h * c3, x3 + h * d3, f[2], w[2], ims[2], imu[2],
                          ks, cs, kt, ct)  # k4 at the end
    s = h / 6.0
    return (x0 + s * (a1 + 2.0 * a2 + 2.0 * a3 + a4), x1 + s * (b1 + 2.0 * b2 + 2.0 * b3 + b4),
            x2 + s * (c1 + 2.0 * c2 + 2.0 * c3 + c4), x3 + s * (d1 + 2.0 * d2 + 2.0 * d3 + d4))


@njit(cache=True, error_model="numpy", fastmath=FAST)
def rk4_frame(x, f, w, ims, imu, h, veh):  # type: ignore[no-untyped-def]
    """One frame for lanes ``x`` (4, L): applied force ``f`` (n, 3, L), road velocity ``w`` (n, 3, L or 1),
    inverse masses ``ims``, ``imu`` (n, 3); returns the new state."""
    ks, cs, kt, ct = veh[0], veh[1], veh[2], veh[3]
    n, L = f.shape[0], x.shape[1]
    wl = w.shape[2] > 1
    out = np.empty_like(x)
    fs = np.empty(3)
    ws = np.empty(3)
    for lane in range(L):
        x0, x1, x2, x3 = x[0, lane], x[1, lane], x[2, lane], x[3, lane]
        r = lane if wl else 0
        for m in range(n):
            for s in range(3):
                fs[s] = f[m, s, lane]
                ws[s] = w[m, s, r]
            x0, x1, x2, x3 = _substep(x0, x1, x2, x3, fs, ws, ims[m], imu[m], h, ks, cs, kt, ct)
        out[0, lane], out[1, lane], out[2, lane], out[3, lane] = x0, x1, x2, x3
    return out


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _cursor(tab, q, i):  # type: ignore[no-untyped-def]
    """Index of the last entry of increasing ``tab`` at or before ``q`` (-1 if none), starting the walk at ``i``."""
    return _cursor_n(tab, tab.shape[0], q, i)


@njit(cache=True, error_model="numpy", fastmath=FAST, inline="always")
def _cursor_n(tab, n, q, i):  # type: ignore[no-untyped-def]
    """:func:`_cursor` over the first ``n`` entries of ``tab``."""
    if i < 0:
        i = 0
    while i + 1 < n and tab[i + 1] <= q:
        i += 1
    while i >= 0 and tab[i] > q:
        i -= 1
    return i


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _interp(tab, vals, q, i):  # type: ignore[no-untyped-def]
    """``np.interp(q, tab, vals)`` (held beyond the ends) with a walking cursor; returns (value, cursor)."""
    i = _cursor(tab, q, i)
    if i < 0:
        return vals[0], 0
    if i >= tab.shape[0] - 1:
        return vals[tab.shape[0] - 1], i
    return vals[i] + (vals[i + 1] - vals[i]) * ((q - tab[i]) / (tab[i + 1] - tab[i])), i


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _road_disp(rt, rz, q, lane, i):  # type: ignore[no-untyped-def]
    """Piecewise road displacement (held flat beyond the ends) as :meth:`PiecewiseRoad.displacement`."""
    n = rt.shape[0]
    if q < rt[0]:
        q = rt[0]
    elif q > rt[n - 1]:
        q = rt[n - 1]
    i = _cursor(rt, q, i)
    if i < 0:
        i = 0
    if i > n - 2:
        i = n - 2
    frac = (q - rt[i]) / (rt[i + 1] - rt[i])
    return rz[i, lane] + frac * (rz[i + 1, lane] - rz[i, lane]), i


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _weight(m, m_min, m_max):  # type: ignore[no-untyped-def]
    """As :func:`qcar_model.membership._weight`: grade of the 'large xi' set, and whether ``m`` was clamped."""
    clamped = not (m_min <= m <= m_max)
    if clamped:
        m = m_min if not m >= m_min else m_max
    w = (1.0 / m - 1.0 / m_max) / (1.0 / m_min - 1.0 / m_max)
    if w > 1.0:
        w = 1.0
    elif w < 0.0:
        w = 0.0
    return w, clamped


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _masses(kind, p, tab, t, i):  # type: ignore[no-untyped-def]
    """(ms, mu) at ``t`` exactly, as :meth:`Masses.at` / :meth:`MassTable.at`; returns (ms, mu, cursor)."""
    if kind == SINE:
        return p[0] + p[1] * math.sin(p[4] * t), p[2] + p[3] * math.cos(p[5] * t), i
    ms, j = _interp(tab[0], tab[1], t, i)
    mu, j = _interp(tab[0], tab[2], t, j)
    return ms, mu, j


@njit(cache=True, error_model="numpy", fastmath=FAST)
def closed_loop(frames, t0, period, n, veh, x, gains, ranges,  # type: ignore[no-untyped-def]
                mkind, mp, mtab, dkind, dp, dtab, ftab, rkind, rp, rt, rz,
                limit, lag_tau, horizon, sq, pk, clamps, trace, tr_x, tr_a, tr_f):
    """The offline closed loop of :func:`plant_emulator.offline.simulate` for PDC/passive lanes, all compiled.

    Frame k: the law u = sum_j h_j K_j x (eq. 11) at t_k with the masses at t_k, stamped
    at t_k; the actuator reads it back at t - d(t) (linear between samples, 0 before
    the first, the last held), lags it, scales it by m_a(t) and limits it; ``n`` RK4
    sub-steps. ``sq`` / ``pk`` (4, L) collect squares and peaks of (accel, stroke,
    tyre ratio, force) / (accel, stroke ratio, tyre ratio, force) at frame ends;
    ``clamps`` (L,) the frames whose masses were outside the lane's premise range.
    Returns the number of limited force samples. ``x`` (4, L) is updated in place.

    One pass per sub-step does its stage inputs, the actuator chain and the RK4 step, so
    the CPU overlaps the inputs' work with the state's dependency chain (one lane keeps
    its state in registers); it measured 15 % faster than separate passes over the frame.
    """
    ks, cs, kt, ct, g, zmax = veh[0], veh[1], veh[2], veh[3], veh[4], veh[5]
    L = x.shape[1]
    h = period / n
    npts = 2 * n + 1
    half = 0.5 * h
    # delay line: one sample per frame, older than the horizon dropped
    cap = int(horizon / period) + 64
    lt = np.empty(cap)
    lv = np.empty((cap, L))
    ln = 0
    lcur = 0
    ims_p, imu_p, d_p = np.empty(npts), np.empty(npts), np.empty(npts)
    ims3, imu3 = np.empty(3), np.empty(3)
    fs = np.empty((L, 3))
    ws = np.empty((rz.shape[1], 3))
    was_limited = np.zeros(L, dtype=np.bool_)
    lag_up = np.zeros(L)
    lag_y = np.zeros(L)
    lag_has_t = False
    lag_tp = 0.0
    limited = 0
    mcur = dcur = fcur = rcur = 0
    rlanes = rz.shape[1]
    wl = rlanes > 1
    zprev = np.zeros(rlanes)
    rot = np.empty((3, 2))  # sin, cos of omega h/2 for the ms, mu and delay sinusoids
    for i, om in enumerate((mp[4], mp[5], dp[2])):
        rot[i, 0], rot[i, 1] = math.sin(om * half), math.cos(om * half)
    nf = ftab.shape[1]
    ms_k, mu_k, mcur = _masses(mkind, mp, mtab, t0, mcur)
    for k in range(frames):
        tk = t0 + k * period
        # --- the controller at t_k (masses measured at t_k) -----------------------------
        if ln == cap:  # make room: keep one sample at or before t_k - horizon
            keep = _cursor_n(lt, ln, tk - horizon, 0)
            if keep < 1:
                raise RuntimeError("delay line: no sample older than the horizon to drop")
            for i in range(ln - keep):  # forward copy: the ranges overlap
                lt[i] = lt[keep + i]
                lv[i] = lv[keep + i]
            ln -= keep
            lcur = 0
        lt[ln] = tk
        for lane in range(L):
            m1, c1 = _weight(ms_k, ranges[lane, 0], ranges[lane, 1])
            n1, c2 = _weight(mu_k, ranges[lane, 2], ranges[lane, 3])
            if c1 or c2:
                clamps[lane] += 1
            m2 = 1.0 - m1
            n2 = 1.0 - n1
            hs = (m1 * n1, m1 * n2, m2 * n1, m2 * n2)
            u = 0.0
            for j in range(4):
                if hs[j]:
                    u += hs[j] * (gains[lane, j, 0] * x[0, lane] + gains[lane, j, 1] * x[1, lane]
                                  + gains[lane, j, 2] * x[2, lane] + gains[lane, j, 3] * x[3, lane])
            lv[ln, lane] = u
        ln += 1
        # --- command-independent inputs at the 2n + 1 stage points of the frame -----------
        if mkind == SINE or dkind == SINE:
            # sin and cos of each sinusoid at the stage points: exact at t_k, then by rotation
            # (error ~ j ulp), the three in one loop so that their dependency chains overlap
            s1, c1 = math.sin(mp[4] * tk), math.cos(mp[4] * tk)
            s2, c2 = math.sin(mp[5] * tk), math.cos(mp[5] * tk)
            s3, c3 = math.sin(dp[2] * tk), math.cos(dp[2] * tk)
            r1s, r1c, r2s, r2c, r3s, r3c = rot[0, 0], rot[0, 1], rot[1, 0], rot[1, 1], rot[2, 0], rot[2, 1]
            for j in range(npts):
                if mkind == SINE:
                    ims_p[j] = 1.0 / (mp[0] + mp[1] * s1)
                    imu_p[j] = 1.0 / (mp[2] + mp[3] * c2)
                if dkind == SINE:
                    d_p[j] = dp[0] + dp[1] * s3
                s1, c1 = s1 * r1c + c1 * r1s, c1 * r1c - s1 * r1s
                s2, c2 = s2 * r2c + c2 * r2s, c2 * r2c - s2 * r2s
                s3, c3 = s3 * r3c + c3 * r3s, c3 * r3c - s3 * r3s
        fcur = _cursor(ftab[0], tk, fcur)
        steady = fcur + 1 >= nf or ftab[0, fcur + 1] > tk + period  # no fault step inside this frame
        gain = ftab[1, fcur if fcur >= 0 else 0]
        # --- one pass over the sub-steps: stage inputs, actuator, physics ---------------------
        x0, x1, x2, x3 = x[0, 0], x[1, 0], x[2, 0], x[3, 0]  # one lane: the state stays in registers
        for m in range(n):
            start = tk + m * h
            for s in range(3):
                t = start + half * s
                j = 2 * m + s
                if mkind == SINE:
                    ims3[s], imu3[s] = ims_p[j], imu_p[j]
                else:
                    a, b, mcur = _masses(mkind, mp, mtab, t, mcur)
                    ims3[s], imu3[s] = 1.0 / a, 1.0 / b
                if s == 0 and m > 0:  # the previous sub-step's end: the same instant, the same force
                    for lane in range(L):
                        fs[lane, 0] = fs[lane, 2]
                        limited += was_limited[lane]
                    continue
                if dkind == SINE:
                    d = d_p[j]
                else:
                    d, dcur = _interp(dtab[0], dtab[1], t, dcur)
                # the command sent at t - d(t), read back from the delay line
                q = t - d
                lcur = _cursor_n(lt, ln, q, lcur)
                if lcur < 0:
                    lo, hi, a = 0, 0, -1.0
                    lcur = 0
                elif lcur >= ln - 1:
                    lo, hi, a = ln - 1, ln - 1, 0.0
                else:
                    lo, hi = lcur, lcur + 1
                    a = (q - lt[lo]) / (lt[hi] - lt[lo])
                if not steady:
                    fcur = _cursor(ftab[0], t, fcur)
                    gain = ftab[1, fcur if fcur >= 0 else 0]
                lag_step = lag_tau > 0.0 and lag_has_t and t > lag_tp
                e = math.exp(-(t - lag_tp) / lag_tau) if lag_step else 0.0
                for lane in range(L):
                    u = 0.0 if a < 0.0 else lv[lo, lane] + a * (lv[hi, lane] - lv[lo, lane])
                    if lag_tau > 0.0:  # first-order lag: trapezoidal input, exact decay
                        if lag_step:
                            lag_y[lane] = e * lag_y[lane] + (1.0 - e) * 0.5 * (lag_up[lane] + u)
                        lag_up[lane] = u
                        u = lag_y[lane]
                    v = gain * u
                    was_limited[lane] = abs(v) > limit
                    if was_limited[lane]:
                        limited += 1
                        v = limit if v > 0 else -limit
                    fs[lane, s] = v
                if lag_tau > 0.0 and (lag_step or not lag_has_t):
                    lag_tp = t
                    lag_has_t = True
            # road velocity of the sub-step
            for lane in range(rlanes):
                if rkind == ROAD_TABLE:  # the mean velocity over the sub-step; its start is the last one's end
                    if m == 0:
                        z0, rcur = _road_disp(rt, rz, start, lane, rcur)
                    else:
                        z0 = zprev[lane]
                    z1, rcur = _road_disp(rt, rz, start + h, lane, rcur)
                    zprev[lane] = z1
                    wm = (z1 - z0) / h
                    ws[lane, 0] = ws[lane, 1] = ws[lane, 2] = wm
                else:
                    for s in range(3):
                        t = start + half * s
                        if rkind == ROAD_SINE:
                            v = 0.0
                            for c in range(rp.shape[1]):
                                v += rp[0, c] * rp[1, c] * math.cos(rp[1, c] * t)
                        else:  # bump: rp = [[height, length, speed, start]]
                            sb = t - rp[0, 3]
                            v = 0.0
                            if sb >= 0.0 and sb <= rp[0, 1] / rp[0, 2]:
                                v = 0.5 * rp[0, 0] * 2.0 * math.pi * rp[0, 2] / rp[0, 1] * math.sin(
                                    2.0 * math.pi * rp[0, 2] / rp[0, 1] * sb)
                        ws[lane, s] = v
            # physics of the sub-step
            if L == 1:
                x0, x1, x2, x3 = _substep(x0, x1, x2, x3, fs[0], ws[0], ims3, imu3, h, ks, cs, kt, ct)
                continue
            for lane in range(L):
                r = lane if wl else 0
                x[0, lane], x[1, lane], x[2, lane], x[3, lane] = _substep(
                    x[0, lane], x[1, lane], x[2, lane], x[3, lane], fs[lane], ws[r], ims3, imu3,
                    h, ks, cs, kt, ct)
        if L == 1:
            x[0, 0], x[1, 0], x[2, 0], x[3, 0] = x0, x1, x2, x3
        # --- frame end: masses at t_{k+1} (the next frame's measurement), metrics --------------
        ms_k, mu_k, mcur = _masses(mkind, mp, mtab, t0 + (k + 1) * period, mcur)
        for lane in range(L):
            fe = fs[lane, 2]
            acc = (-ks * x[0, lane] - cs * (x[2, lane] - x[3, lane]) + fe) / ms_k
            tire = kt * x[1, lane] / ((ms_k + mu_k) * g)
            stroke = x[0, lane]
            sq[0, lane] += acc * acc
            sq[1, lane] += stroke * stroke
            sq[2, lane] += tire * tire
            sq[3, lane] += fe * fe
            pk[0, lane] = max(pk[0, lane], abs(acc))
            pk[1, lane] = max(pk[1, lane], abs(stroke / zmax))
            pk[2, lane] = max(pk[2, lane], abs(tire))
            pk[3, lane] = max(pk[3, lane], abs(fe))
            if trace:
                tr_x[k, 0, lane], tr_x[k, 1, lane], tr_x[k, 2, lane], tr_x[k, 3, lane] = (
                    x[0, lane], x[1, lane], x[2, lane], x[3, lane])
                tr_a[k, lane] = acc
                tr_f[k, lane] = fe
    return limited
