"""The full vehicle as the vehicle-level design sees it: a linear model on the corners' STATE signals.

State (18), SI units::

    x = [z, theta, phi, zu_FL..zu_RR, z', theta', phi', vu_FL..vu_RR, f_FL..f_RR]

the body's heave, pitch and roll and the wheels' heights, their rates, and each actuator's
lagged force ``f_i`` (before its effectiveness ``m_a,i``). The road enters as its heights
``zr`` and velocities ``zr'`` under the four wheels (the disturbance ``d = [zr, zr']``, 8);
the commands ``u`` (4) enter through the lag ``f_i' = (u_i - f_i) / tau``. With the
equations of :mod:`qcar_model.fullcar`, ``zs_i = P_i [z, theta, phi]``::

    F_i = -ks_i (zs_i - zu_i) - cs_i (zs_i' - vu_i) + m_a,i f_i               (on the body)
    diag(ms, iy, ix) [z, theta, phi]'' = P^T F
    mu_i zu_i'' = -F_i - kt_i (zu_i - zr_i) - ct_i (vu_i - zr_i')

Absolute heights, not the STATE frames' relative ones, because four corners on a rigid body
make the eight relative deflections one too many: their warp combination integrates the
road's warp and has an eigenvalue at zero whatever the control does. In absolute heights
every eigenvalue of the passive car is in the open left half plane.

The measurement ``y = Cy x + Dy zr`` (16) is the four STATE frames side by side, corner by
corner (FL, FR, RL, RR), each ``[zs - zu, zu - zr, zs', zu']`` as the DBC carries it.

The model is affine in each corner's ``m_a,i`` and in the payload factor ``r = ms0 / ms``
(the inertias scale with the body mass), and multi-affine in all five together: the
certificate's vertex argument (:mod:`synth.vehicle_certificate`) rests on that.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qcar_model.fullcar import FullVehicle

Array = NDArray[np.float64]
N_X = 18
N_Y = 16
N_U = 4
#: Index slices of the state.
QB, ZU, V, VU, F = slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 14), slice(14, 18)


@dataclass(frozen=True)
class VehicleModel:
    """The linear model at one payload factor and four effectiveness values (see the module docstring)."""

    A: Array  # (18, 18)
    Bu: Array  # (18, 4)
    Bh: Array  # (18, 4): from the road heights zr
    Bv: Array  # (18, 4): from the road velocities zr'
    Cy: Array  # (16, 18)
    Dy: Array  # (16, 4): the STATE signals' dependence on zr (x2 = zu - zr)
    Cz: Array  # (3, 18): body heave (m/s^2), pitch and roll (rad/s^2) accelerations


def vehicle_model(car: FullVehicle, lag_tau: float, m_a: Array | None = None, payload: float = 1.0) -> VehicleModel:
    """The model with actuator lag ``lag_tau`` (s), effectiveness ``m_a`` (4; default all 1) and the body's mass
    and inertias times ``payload``."""
    ma = np.ones(4) if m_a is None else np.asarray(m_a, dtype=float)
    P = car.corner_map()
    ks, cs, kt, ct, mu = (car.per_corner(k) for k in ("ks", "cs", "kt", "ct", "mu"))
    minv = np.array([1.0 / car.ms, 1.0 / car.iy, 1.0 / car.ix]) / payload
    # The suspension force on the body, F = Fx x, as rows per corner.
    Fx = np.zeros((4, N_X))
    Fx[:, QB] = -np.diag(ks) @ P
    Fx[:, ZU] = np.diag(ks)
    Fx[:, V] = -np.diag(cs) @ P
    Fx[:, VU] = np.diag(cs)
    Fx[:, F] = np.diag(ma)
    A = np.zeros((N_X, N_X))
    A[QB, V] = np.eye(3)
    A[ZU, VU] = np.eye(4)
    A[V] = np.diag(minv) @ P.T @ Fx
    A[VU] = np.diag(1.0 / mu) @ (-Fx)
    A[VU, ZU] -= np.diag(kt / mu)
    A[VU, VU] -= np.diag(ct / mu)
    A[F, F] = -np.eye(4) / lag_tau
    Bu = np.zeros((N_X, N_U))
    Bu[F] = np.eye(4) / lag_tau
    Bh = np.zeros((N_X, 4))
    Bh[VU] = np.diag(kt / mu)
    Bv = np.zeros((N_X, 4))
    Bv[VU] = np.diag(ct / mu)
    Cy = np.zeros((N_Y, N_X))
    Dy = np.zeros((N_Y, 4))
    for c in range(4):
        Cy[4 * c, QB] = P[c]
        Cy[4 * c, 3 + c] = -1.0
        Cy[4 * c + 1, 3 + c] = 1.0
        Dy[4 * c + 1, c] = -1.0
        Cy[4 * c + 2, V] = P[c]
        Cy[4 * c + 3, 10 + c] = 1.0
    return VehicleModel(A, Bu, Bh, Bv, Cy, Dy, A[V].copy())

