"""Quarter-car physics, eq. (1), integrated by classical RK4 at a fixed internal step.

State x = [zs - zu, zu - zr, zs', zu'] (eq. 2), inputs: the applied actuator force f
(N) and the road velocity w = zr' (m/s). With time-varying masses ms(t), mu(t)::

    x1' = x3 - x4
    x2' = x4 - w
    x3' = (-ks x1 - cs (x3 - x4) + f) / ms
    x4' = ( ks x1 + cs (x3 - x4) - kt x2 - ct (x4 - w) - f) / mu

How it is computed (why it is fast enough in Python): the system is linear in x
with inputs v = (f, w), so one RK4 step from t to t + h is exactly an affine map
x+ = M x + G [v(t); v(t+h/2); v(t+h)] whose matrices depend only on the masses at the
three stage times. :func:`frame_maps` builds M and G for all ``n`` sub-steps of a
frame at once (batched 4x4 algebra), and :func:`propagate` applies them to any
number of independent *lanes* (controllers, seeds, roads) in one matrix product per
sub-step. This is the classical RK4 scheme of the time-varying system, not an
approximation of it: tests check it against a scalar RK4 and against the
eigenvalues of A.

A whole frame of ``n`` sub-steps is one affine map too: :func:`compose` multiplies
the sub-step maps into x_end = Phi x + Gf f + Gw w, with f and w the 3n stage inputs
of the frame. The emulator's default kernel applies that (one product per frame,
and the road term Gw w computed ahead for a chunk of frames, as it needs no
command); :func:`propagate` stays the sub-step reference the tests compare it with.
Both are the same RK4 scheme; they differ only in floating-point rounding.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from qcar_model.vehicle import Vehicle

Array = NDArray[np.float64]

#: Fraction of the sub-step at the three RK4 stage times.
STAGES = np.array([0.0, 0.5, 1.0])


class FrameMaps(NamedTuple):
    """RK4 maps of one frame: x_{m+1} = M[m] x_m + G[m] v_m, with v_m the 6 stage inputs.

    ``v_m`` stacks (f, w) at the sub-step's start, middle and end.
    """

    M: Array  # (n, 4, 4)
    G: Array  # (n, 4, 6)


def system_matrices(v: Vehicle, ms: Array, mu: Array) -> tuple[Array, Array]:
    """A (..., 4, 4) and E = [B, B1] (..., 4, 2) of eq. (2) for arrays of masses."""
    ims = 1.0 / np.asarray(ms, dtype=float)
    imu = 1.0 / np.asarray(mu, dtype=float)
    shape = ims.shape
    A = np.zeros((*shape, 4, 4))
    A[..., 0, 2] = 1.0
    A[..., 0, 3] = -1.0
    A[..., 1, 3] = 1.0
    A[..., 2, 0] = -v.ks * ims
    A[..., 2, 2] = -v.cs * ims
    A[..., 2, 3] = v.cs * ims
    A[..., 3, 0] = v.ks * imu
    A[..., 3, 1] = -v.kt * imu
    A[..., 3, 2] = v.cs * imu
    A[..., 3, 3] = -(v.cs + v.ct) * imu
    E = np.zeros((*shape, 4, 2))
    E[..., 2, 0] = ims
    E[..., 3, 0] = -imu
    E[..., 1, 1] = -1.0
    E[..., 3, 1] = v.ct * imu
    return A, E


def frame_maps(v: Vehicle, ms: Array, mu: Array, h: float) -> FrameMaps:
    """RK4 maps for sub-steps whose stage masses are ``ms``, ``mu`` of shape (n, 3).

    Classical RK4 with k1 = f(t, x), k2 = f(t + h/2, x + h/2 k1),
    k3 = f(t + h/2, x + h/2 k2), k4 = f(t + h, x + h k3), each k written as
    Kx x + Kv v because the right-hand side is affine in x and v.
    """
    A, E = system_matrices(v, ms, mu)  # (n, 3, 4, 4), (n, 3, 4, 2)
    n = A.shape[0]
    A0, A1, A2 = A[:, 0], A[:, 1], A[:, 2]
    Ev = np.zeros((n, 3, 4, 6))  # stage s input matrix acting on the stacked v
    for s in range(3):
        Ev[:, s, :, 2 * s : 2 * s + 2] = E[:, s]
    eye = np.eye(4)
    kx1, kv1 = A0, Ev[:, 0]
    kx2, kv2 = A1 + 0.5 * h * A1 @ kx1, 0.5 * h * A1 @ kv1 + Ev[:, 1]
    kx3, kv3 = A1 + 0.5 * h * A1 @ kx2, 0.5 * h * A1 @ kv2 + Ev[:, 1]
    kx4, kv4 = A2 + h * A2 @ kx3, h * A2 @ kv3 + Ev[:, 2]
    M = eye + (h / 6.0) * (kx1 + 2.0 * kx2 + 2.0 * kx3 + kx4)
    G = (h / 6.0) * (kv1 + 2.0 * kv2 + 2.0 * kv3 + kv4)
    return FrameMaps(M, G)


class FrameMap(NamedTuple):
    """One frame as a single affine map: x_end = Phi x + Gf f + Gw w.

    ``f`` and ``w`` are the frame's stage inputs flattened sub-step by sub-step:
    entry 3 m + s is stage s (start, middle, end) of sub-step m. Leading axes (if
    any) index frames.
    """

    Phi: Array  # (..., 4, 4)
    Gf: Array  # (..., 4, 3n)
    Gw: Array  # (..., 4, 3n)


def compose(M: Array, G: Array) -> FrameMap:
    """Frame maps of sub-step maps ``M`` (..., n, 4, 4), ``G`` (..., n, 4, 6) (see :class:`FrameMaps`).

    Walks the sub-steps backwards: with P = M[n-1] ... M[m+1], sub-step m's inputs
    reach the frame end through P G[m], and Phi is the full product.
    """
    n = M.shape[-3]
    lead = M.shape[:-3]
    P = np.broadcast_to(np.eye(4), (*lead, 4, 4)).copy()
    gam = np.empty((*lead, n, 4, 6))
    for m in range(n - 1, -1, -1):
        gam[..., m, :, :] = P @ G[..., m, :, :]
        P = P @ M[..., m, :, :]
    # (..., n, 4, 6) -> columns 2 s (force) and 2 s + 1 (road) of stage s, in order 3 m + s
    gf = np.moveaxis(gam[..., 0::2], -3, -2).reshape(*lead, 4, 3 * n)
    gw = np.moveaxis(gam[..., 1::2], -3, -2).reshape(*lead, 4, 3 * n)
    return FrameMap(P, gf, gw)


def chain(parts: list[FrameMap]) -> FrameMap:
    """The map of consecutive pieces of one frame (each from :func:`compose` of its sub-steps), in time order."""
    Phi, Gf, Gw = parts[0]
    for p in parts[1:]:
        Phi, Gf, Gw = (p.Phi @ Phi, np.concatenate([p.Phi @ Gf, p.Gf], axis=-1),
                       np.concatenate([p.Phi @ Gw, p.Gw], axis=-1))
    return FrameMap(Phi, Gf, Gw)


def propagate(x: Array, maps: FrameMaps, f: Array, w: Array) -> Array:
    """Advance lanes ``x`` (4, L) through the frame's sub-steps.

    ``f`` and ``w`` are the applied force and road velocity at each sub-step's three
    stage times, shape (n, 3, L) (or broadcastable to it).
    """
    n = maps.M.shape[0]
    L = x.shape[1]
    vin = np.empty((n, 6, L))
    vin[:, 0::2, :] = np.broadcast_to(f, (n, 3, L))
    vin[:, 1::2, :] = np.broadcast_to(w, (n, 3, L))
    out: Array = x
    for m in range(n):
        out = maps.M[m] @ out + maps.G[m] @ vin[m]
    return out


def acceleration(v: Vehicle, x: Array, f: Array, ms: float | Array) -> Array:
    """Body acceleration z1 = zs'' (eq. 5) for lanes ``x`` (4, L) under applied force ``f``."""
    out: Array = (-v.ks * x[0] - v.cs * (x[2] - x[3]) + f) / ms
    return out


def tire_load_ratio(v: Vehicle, x: Array, ms: float | Array, mu: float | Array) -> Array:
    """Relative dynamic tyre load kt x2 / ((ms + mu) g), constraint (4)."""
    out: Array = v.kt * x[1] / ((ms + mu) * v.g)
    return out
