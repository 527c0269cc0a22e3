"""Vehicle parameters (Table I of the paper) and the vehicle TOML file."""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

from qcar_rt.fields import Fields, Range
from qcar_rt.files import FileProblemError, read_toml


class VehicleFileError(ValueError):
    """A vehicle file is missing, malformed, or holds an out-of-range value."""


@dataclass(frozen=True)
class Vehicle:
    """Quarter-car parameters in SI units, eq. (1), and the premise (mass) ranges.

    Attributes
    ----------
    ks, kt : float
        Suspension and tyre stiffness, N/m.
    cs, ct : float
        Suspension and tyre damping, N s/m.
    zmax : float
        Maximum suspension stroke of constraint (3), m.
    g : float
        Gravity, m/s^2, for the tyre-load constraint (4).
    ms_min, ms_max, mu_min, mu_max : float
        Sprung and unsprung mass ranges, kg; they bound the premise variables
        xi1 = 1/ms and xi2 = 1/mu.
    name : str
        A label carried into the gains file.
    """

    ks: float
    kt: float
    cs: float
    ct: float
    ms_min: float
    ms_max: float
    mu_min: float
    mu_max: float
    zmax: float = 0.1
    g: float = 9.81
    name: str = "paper"

    def __post_init__(self) -> None:
        for key in ("ks", "kt", "cs", "ct", "ms_min", "ms_max", "mu_min", "mu_max", "zmax", "g"):
            value = getattr(self, key)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise VehicleFileError(f"vehicle field '{key}' must be a finite positive number, got {value!r}")
        if not self.ms_min < self.ms_max:
            raise VehicleFileError(f"premise: ms_min ({self.ms_min}) must be below ms_max ({self.ms_max})")
        if not self.mu_min < self.mu_max:
            raise VehicleFileError(f"premise: mu_min ({self.mu_min}) must be below mu_max ({self.mu_max})")

    def as_dict(self) -> dict[str, Any]:
        """All fields, for writing into a gains file."""
        return asdict(self)


_VEHICLE_KEYS = ("ks", "kt", "cs", "ct", "zmax", "g")
_PREMISE_KEYS = ("ms_min", "ms_max", "mu_min", "mu_max")
#: The masses any qcar file may give (a premise bound here, a scenario's masses too).
SPRUNG_MASS = Range(0.0, 1e5, lo_open=True, unit="kg", doc="sprung mass")
UNSPRUNG_MASS = Range(0.0, 1e4, lo_open=True, unit="kg", doc="unsprung mass")
_MS = replace(SPRUNG_MASS, doc="sprung mass bound of the premise")
_MU = replace(UNSPRUNG_MASS, doc="unsprung mass bound of the premise")
#: The documented range of every numeric field of a vehicle file (and of a gains file's [vehicle], [premise]).
VEHICLE_RANGES: dict[str, Range] = {
    "vehicle.ks": Range(0.0, 1e7, lo_open=True, unit="N/m", doc="suspension stiffness"),
    "vehicle.kt": Range(0.0, 1e8, lo_open=True, unit="N/m", doc="tyre stiffness"),
    "vehicle.cs": Range(0.0, 1e6, lo_open=True, unit="N s/m", doc="suspension damping"),
    "vehicle.ct": Range(0.0, 1e6, lo_open=True, unit="N s/m", doc="tyre damping"),
    "vehicle.zmax": Range(0.0, 1.0, lo_open=True, unit="m", doc="suspension travel limit, constraint (3)"),
    "vehicle.g": Range(1.0, 30.0, unit="m/s^2", doc="gravity, constraint (4)"),
    "premise.ms_min": _MS,
    "premise.ms_max": _MS,
    "premise.mu_min": _MU,
    "premise.mu_max": _MU,
}


def vehicle_from_tables(data: dict[str, Any], source: str) -> Vehicle:
    """Build a :class:`Vehicle` from the ``[vehicle]`` and ``[premise]`` tables."""
    root = Fields(data, "", source, VehicleFileError, VEHICLE_RANGES)
    veh, prem = root.table("vehicle"), root.table("premise")
    kwargs: dict[str, Any] = {k: veh.num(k) for k in _VEHICLE_KEYS if k != "g"}
    kwargs["g"] = veh.num("g", 9.81)
    kwargs.update({k: prem.num(k) for k in _PREMISE_KEYS})
    name = veh.str_("name", "vehicle")
    try:
        return Vehicle(name=name, **kwargs)
    except VehicleFileError as exc:
        raise VehicleFileError(f"{source}: {exc}") from None


def load_vehicle(path: str | Path | None = None) -> Vehicle:
    """Read a vehicle TOML file; ``None`` gives the paper's vehicle (Table I)."""
    if path is None:
        return paper_vehicle()
    p = Path(path)
    try:
        data = read_toml(p, "vehicle file")
    except FileProblemError as exc:
        raise VehicleFileError(str(exc)) from None
    return vehicle_from_tables(data, str(p))


def paper_vehicle() -> Vehicle:
    """The paper's quarter car: Table I with ms in [873, 1073] kg, mu in [104, 124] kg."""
    text = resources.files("qcar_model").joinpath("data/paper_vehicle.toml").read_text()
    return vehicle_from_tables(tomllib.loads(text), "paper_vehicle.toml")
