"""The full-vehicle ride model: body heave, pitch and roll on four quarter-car corners (7 DOF).

Coordinates ``q = [z, theta, phi, zu_FL, zu_FR, zu_RL, zu_RR]``: body heave at the centre
of gravity (up), pitch ``theta`` (front up) and roll ``phi`` (left up), small angles, and
the four unsprung heights. A corner ``i`` at ``(x_i, y_i)`` (front ``+a``, rear ``-b``,
left ``+track/2``) sees the body at ``zs_i = z + x_i theta + y_i phi`` (the rows of
:meth:`FullVehicle.corner_map`). Per corner, as eq. (1) of the quarter car:

    F_i = -ks_i (zs_i - zu_i) - cs_i (zs_i' - zu_i') + u_i        (on the body, up)
    mu_i zu_i'' = -F_i - kt_i (zu_i - zr_i) - ct_i (zu_i' - zr_i')
    diag(ms, iy, ix) [z, theta, phi]'' = P^T F

where ``u_i`` is the corner's applied actuator force and ``P`` the corner map. Each
corner's quarter-car state is ``x = [zs - zu, zu - zr, zs', zu']``, the STATE frame's.

The parameters are a published passenger car (``data/full_vehicle.toml`` cites them).
Each corner's controller is designed as a quarter car on :meth:`FullVehicle.corner_vehicle`:
the axle's spring, damper and tyre with the corner's static sprung mass (the lever rule)
and unsprung mass, each with the file's spread as the premise range.

References
----------
T. D. Gillespie, *Fundamentals of Vehicle Dynamics*, SAE 1992, ch. 5 (bounce-pitch and
roll of the body on its ride rates): the independent check in ``tests/test_fullcar.py``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qcar_model.vehicle import SPRUNG_MASS, UNSPRUNG_MASS, VEHICLE_RANGES, Vehicle, VehicleFileError
from qcar_rt.fields import Fields, Range
from qcar_rt.files import FileProblemError, read_toml

Array = NDArray[np.float64]

#: Corner order everywhere in the full-vehicle code: the DBC's corner offsets.
CORNERS = ("FL", "FR", "RL", "RR")
#: A vehicle law (4 x 16) acts on the four STATE frames side by side; this mask keeps each corner's command on its
#: own frame (the diagonal blocks): what a decentralised law may hold.
CORNER_BLOCKS = np.kron(np.eye(4), np.ones((1, 4)))
#: Names of the seven coordinates, in order.
COORDINATES = ("heave", "pitch", "roll", "zu_FL", "zu_FR", "zu_RL", "zu_RR")

_LENGTH = Range(0.0, 10.0, lo_open=True, unit="m", doc="")
_INERTIA = Range(0.0, 1e6, lo_open=True, unit="kg m^2", doc="")
_SPREAD = Range(0.0, 0.5, lo_open=True, doc="")
#: The documented range of every numeric field of a full-vehicle file.
FULL_VEHICLE_RANGES: dict[str, Range] = {
    "vehicle.ms": Range(SPRUNG_MASS.lo, SPRUNG_MASS.hi, lo_open=True, unit="kg", doc="body (sprung) mass"),
    "vehicle.ix": Range(_INERTIA.lo, _INERTIA.hi, lo_open=True, unit="kg m^2", doc="roll moment of inertia"),
    "vehicle.iy": Range(_INERTIA.lo, _INERTIA.hi, lo_open=True, unit="kg m^2", doc="pitch moment of inertia"),
    "vehicle.a": Range(_LENGTH.lo, _LENGTH.hi, lo_open=True, unit="m", doc="centre of gravity to the front axle"),
    "vehicle.b": Range(_LENGTH.lo, _LENGTH.hi, lo_open=True, unit="m", doc="centre of gravity to the rear axle"),
    "vehicle.track_front": Range(_LENGTH.lo, _LENGTH.hi, lo_open=True, unit="m", doc="front track width"),
    "vehicle.track_rear": Range(_LENGTH.lo, _LENGTH.hi, lo_open=True, unit="m", doc="rear track width"),
    "vehicle.zmax": VEHICLE_RANGES["vehicle.zmax"],
    "vehicle.g": VEHICLE_RANGES["vehicle.g"],
    "premise.sprung_spread": Range(0.0, 0.5, lo_open=True, doc="corner sprung mass spread of the premise, fraction"),
    "premise.unsprung_spread": Range(0.0, 0.5, lo_open=True, doc="unsprung mass spread of the premise, fraction"),
}
for _axle in ("front", "rear"):
    FULL_VEHICLE_RANGES[f"{_axle}.mu"] = Range(UNSPRUNG_MASS.lo, UNSPRUNG_MASS.hi, lo_open=True, unit="kg",
                                               doc=f"{_axle} unsprung mass, per corner")
    for _k in ("ks", "cs", "kt", "ct"):
        _r = VEHICLE_RANGES[f"vehicle.{_k}"]
        FULL_VEHICLE_RANGES[f"{_axle}.{_k}"] = Range(_r.lo, _r.hi, lo_open=_r.lo_open, unit=_r.unit,
                                                     doc=f"{_axle} {_r.doc}, per corner")


def block_diagonal(corner_gains: Array) -> Array:
    """Four corner laws (4, 4), each on its own STATE, as one vehicle law (4, 16)."""
    return np.asarray(CORNER_BLOCKS * np.tile(np.asarray(corner_gains, dtype=float), (1, 4)), dtype=float)


@dataclass(frozen=True)
class Axle:
    """One axle's corners (left and right are equal): unsprung mass, suspension and tyre, SI units."""

    mu: float
    ks: float
    cs: float
    kt: float
    ct: float


@dataclass(frozen=True)
class FullVehicle:
    """A full vehicle: the body on four corners. See the module docstring for the equations."""

    ms: float
    ix: float
    iy: float
    a: float
    b: float
    track_front: float
    track_rear: float
    front: Axle
    rear: Axle
    zmax: float = 0.1
    g: float = 9.81
    sprung_spread: float = 0.10
    unsprung_spread: float = 0.09
    name: str = "full"

    @property
    def wheelbase(self) -> float:
        return self.a + self.b

    def axle(self, corner: int) -> Axle:
        """The axle of corner ``corner`` (0..3 in :data:`CORNERS` order)."""
        return self.front if corner < 2 else self.rear

    def positions(self) -> Array:
        """Corner positions ``(x, y)`` from the centre of gravity, m: (4, 2), front and left positive."""
        hf, hr = self.track_front / 2, self.track_rear / 2
        return np.array([[self.a, hf], [self.a, -hf], [-self.b, hr], [-self.b, -hr]])

    def corner_map(self) -> Array:
        """``P`` (4, 3): the corners' body heights from ``[z, theta, phi]``."""
        xy = self.positions()
        return np.column_stack([np.ones(4), xy[:, 0], xy[:, 1]])

    def per_corner(self, key: str) -> Array:
        """An axle parameter (``mu``, ``ks``, ``cs``, ``kt``, ``ct``) for the four corners."""
        return np.array([getattr(self.axle(i), key) for i in range(4)], dtype=float)

    def matrices(self) -> tuple[Array, Array, Array]:
        """Mass, damping and stiffness matrices (7, 7) on ``q`` (tyres on a flat road, no actuator)."""
        P = self.corner_map()
        M = np.diag([self.ms, self.iy, self.ix, *self.per_corner("mu")])
        out = []
        for s, t in (("cs", "ct"), ("ks", "kt")):
            cs, ct = self.per_corner(s), self.per_corner(t)
            G = np.zeros((7, 7))
            G[:3, :3] = P.T @ np.diag(cs) @ P
            G[:3, 3:] = -P.T @ np.diag(cs)
            G[3:, :3] = -np.diag(cs) @ P
            G[3:, 3:] = np.diag(cs + ct)
            out.append(G)
        return M, out[0], out[1]

    def state_space(self) -> tuple[Array, Array, Array]:
        """``A`` (18, 18), ``Bu`` (18, 4), ``Bw`` (18, 4) on ``[q, q', zr]`` with inputs the four applied
        forces and the four road velocities ``zr'``: the linear model, for analysis and reference runs."""
        M, C, K = self.matrices()
        Mi = np.linalg.inv(M)
        P = self.corner_map()
        kt, ct = self.per_corner("kt"), self.per_corner("ct")
        A = np.zeros((18, 18))
        A[:7, 7:14] = np.eye(7)
        A[7:14, :7] = -Mi @ K
        A[7:14, 7:14] = -Mi @ C
        A[10:14, 14:18] = np.diag(kt / self.per_corner("mu"))  # the tyre spring on the road's height
        Fu = np.vstack([P.T, -np.eye(4)])  # generalised force of a unit actuator force per corner
        Bu = np.zeros((18, 4))
        Bu[7:14] = Mi @ Fu
        Bw = np.zeros((18, 4))
        Bw[10:14] = np.diag(ct / self.per_corner("mu"))  # the tyre damper on the road's velocity
        Bw[14:18] = np.eye(4)
        return A, Bu, Bw

    def static_sprung_loads(self) -> Array:
        """The body's weight on each corner's suspension, N (the lever rule; left and right share an axle's half)."""
        w = self.ms * self.g
        front, rear = w * self.b / self.wheelbase / 2, w * self.a / self.wheelbase / 2
        return np.array([front, front, rear, rear])

    def static_deflections(self) -> tuple[Array, Array]:
        """Static suspension and tyre compressions, m, from the equilibrium ``K q = -W`` under gravity."""
        _, _, K = self.matrices()
        W = np.array([self.ms, 0.0, 0.0, *self.per_corner("mu")]) * self.g
        q = np.linalg.solve(K, -W)
        zs = self.corner_map() @ q[:3]
        return q[3:] - zs, -q[3:]

    def corner_vehicle(self, corner: int) -> Vehicle:
        """Corner ``corner`` as a quarter car for the design: its axle, and its masses with the premise spread."""
        ax = self.axle(corner)
        ms = float(self.static_sprung_loads()[corner]) / self.g
        s, u = self.sprung_spread, self.unsprung_spread
        return Vehicle(ks=ax.ks, kt=ax.kt, cs=ax.cs, ct=ax.ct, ms_min=ms * (1 - s), ms_max=ms * (1 + s),
                       mu_min=ax.mu * (1 - u), mu_max=ax.mu * (1 + u), zmax=self.zmax, g=self.g,
                       name=f"{self.name}-{CORNERS[corner]}")

    def modes(self) -> list[tuple[str, float]]:
        """Undamped modes ``(name, Hz)`` in rising frequency, each named for its largest coordinate by energy
        (heave, pitch, roll, or ``hop_<corner>``; wheel hops of one axle share a name pattern)."""
        M, _, K = self.matrices()
        from scipy.linalg import eigh

        w2, V = eigh(K, M)
        names = ("heave", "pitch", "roll", *(f"hop_{c}" for c in CORNERS))
        out = []
        for k in range(7):
            energy = np.diag(M) * V[:, k] ** 2
            out.append((names[int(np.argmax(energy))], math.sqrt(max(w2[k], 0.0)) / (2 * math.pi)))
        return out


def full_vehicle_from_tables(data: dict[str, Any], source: str) -> FullVehicle:
    """Build a :class:`FullVehicle` from the ``[vehicle]``, ``[front]``, ``[rear]`` and ``[premise]`` tables."""
    root = Fields(data, "", source, VehicleFileError, FULL_VEHICLE_RANGES)
    root.unknown(("vehicle", "front", "rear", "premise"))
    veh = root.table("vehicle")
    veh.unknown(("name", "ms", "ix", "iy", "a", "b", "track_front", "track_rear", "zmax", "g"))
    axles = []
    for key in ("front", "rear"):
        t = root.table(key)
        t.unknown(("mu", "ks", "cs", "kt", "ct"))
        axles.append(Axle(*(t.num(k) for k in ("mu", "ks", "cs", "kt", "ct"))))
    prem = root.table("premise")
    prem.unknown(("sprung_spread", "unsprung_spread"))
    return FullVehicle(ms=veh.num("ms"), ix=veh.num("ix"), iy=veh.num("iy"), a=veh.num("a"), b=veh.num("b"),
                       track_front=veh.num("track_front"), track_rear=veh.num("track_rear"),
                       front=axles[0], rear=axles[1], zmax=veh.num("zmax", 0.1), g=veh.num("g", 9.81),
                       sprung_spread=prem.num("sprung_spread"), unsprung_spread=prem.num("unsprung_spread"),
                       name=veh.str_("name", "full"))


def load_full_vehicle(path: str | Path | None = None) -> FullVehicle:
    """Read a full-vehicle TOML file; ``None`` gives the shipped passenger car (``data/full_vehicle.toml``)."""
    if path is None:
        text = resources.files("qcar_model").joinpath("data/full_vehicle.toml").read_text()
        return full_vehicle_from_tables(tomllib.loads(text), "full_vehicle.toml")
    try:
        data = read_toml(Path(path), "full-vehicle file")
    except FileProblemError as exc:
        raise VehicleFileError(str(exc)) from None
    return full_vehicle_from_tables(data, str(path))
