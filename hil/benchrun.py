"""One bench run, decided once: :class:`BenchRun`, built from ``qcar-bench``'s command line by :func:`from_args`.

Everything a run's library functions need (:mod:`hil.run`, :mod:`hil.score`,
:mod:`hil.fullbench`) is here, loaded and checked once: the gains and the scenario (the
quarter car's files are read here and nowhere else), the rate, lock-step, the real-time
plan and the output folder. The functions take the run, never an ``argparse.Namespace``.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.procs import RtPlan

if TYPE_CHECKING:
    from plant_emulator.fullcar import FullScenario
    from plant_emulator.scenario import Scenario
    from qcar_model.gainsfile import GainsFile


@dataclass(frozen=True)
class BenchRun:
    """A bench run's settings and loaded inputs (frozen: what was decided at the start holds to the end)."""

    out: Path
    gains: str  # the quarter car's gains file; with the full vehicle, the front corners'
    scenario: str  # as given: a shipped stem or a path
    rate: float
    lockstep: bool = False
    record: bool = False
    allow_uncertified: bool = False
    in_process: bool = False
    inside_netns: bool = False
    json: bool = False
    rt: RtPlan = field(default_factory=RtPlan)  # empty: no real-time settings (--no-rt, lock-step of the full vehicle)
    ctrl_opt: tuple[str, ...] = ()
    plant_opt: tuple[str, ...] = ()
    #: the quarter car's loaded files (None with the full vehicle)
    gains_file: GainsFile | None = field(default=None, compare=False)
    loaded_scenario: Scenario | None = field(default=None, compare=False)
    #: the full vehicle: the rear corners' design, a vehicle law, the run's length (None: the scenario's) and the
    #: loaded scenario
    rear_gains: str | None = None
    vehicle_law: str | None = None
    duration: float | None = None
    loaded_full: FullScenario | None = field(default=None, compare=False)

    @property
    def full(self) -> bool:
        return self.rear_gains is not None

    @property
    def corner_files(self) -> list[str]:
        """The four corners' gains files, FL FR RL RR (the full vehicle)."""
        assert self.rear_gains is not None
        return [self.gains, self.gains, self.rear_gains, self.rear_gains]

    @property
    def quarter(self) -> tuple[GainsFile, Scenario]:
        """The quarter car's loaded gains and scenario."""
        assert self.gains_file is not None and self.loaded_scenario is not None
        return self.gains_file, self.loaded_scenario


def from_args(args: argparse.Namespace, out: Path, rt: RtPlan, **given: Any) -> BenchRun:
    """The run ``qcar-bench``'s options describe; ``given`` overrides them or adds what the caller decided or loaded
    (the namespace is only read)."""
    fields: dict[str, Any] = dict(
        out=out, gains=args.gains, scenario=args.scenario, rate=float(args.rate), lockstep=bool(args.lockstep),
        record=bool(args.record), allow_uncertified=bool(args.allow_uncertified), in_process=bool(args.in_process),
        inside_netns=bool(args.inside_netns), json=bool(args.json), rt=rt, ctrl_opt=tuple(args.ctrl_opt),
        plant_opt=tuple(args.plant_opt))
    return BenchRun(**{**fields, **given})
