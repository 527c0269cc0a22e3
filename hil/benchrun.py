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


@dataclass(frozen=True)
class CompareRun:
    """``qcar-bench --compare``: the entries, the offline grid, and what each entry's own bench run on the bus takes.

    Built once by :func:`compare_from_args`; :mod:`hil.compare` and :mod:`hil.fullcompare` take it.
    """

    out: Path
    entries: tuple[str, ...]  # gains files, or (--vehicle full) vehicle laws and FRONT,REAR pairs
    scenario: str  # the bus runs' scenario
    rate: float
    duration: float | None  # quarter car: offline seconds per run; full vehicle: the bus runs' length
    faults: str = "0.1,0.3,0.5,1"
    roads: str = "iso-C,iso-D,bump"
    seeds: int = 3
    workers: int | None = None
    scheduler: str | None = None
    offline_only: bool = False
    json: bool = False
    allow_uncertified: bool = False
    lockstep: bool = False
    no_rt: bool = False
    in_process: bool = False
    ctrl_opt: tuple[str, ...] = ()
    plant_opt: tuple[str, ...] = ()

    def bench_flags(self, full: bool = False) -> list[str]:
        """The options one entry's bus run (``python -m hil.cli ... --json``) takes from this comparison."""
        flags = [*(["--vehicle", "full"] if full else []), "--scenario", self.scenario, "--rate", str(self.rate),
                 "--json", *(["--allow-uncertified"] if self.allow_uncertified else []),
                 *(["--lockstep"] if self.lockstep else [])]
        if full:
            return flags + (["--duration", str(self.duration)] if self.duration is not None else [])
        return (flags + [f"--ctrl-opt={o}" for o in self.ctrl_opt] + [f"--plant-opt={o}" for o in self.plant_opt]
                + (["--in-process"] if self.in_process else []) + (["--no-rt"] if self.no_rt else []))


def compare_from_args(args: argparse.Namespace, out: Path, **given: Any) -> CompareRun:
    """The comparison ``qcar-bench --compare``'s options describe (``given`` overrides them; the namespace is read)."""
    fields: dict[str, Any] = dict(
        out=out, entries=tuple(args.compare), scenario=args.scenario, rate=float(args.rate), duration=args.duration,
        faults=args.faults, roads=args.roads, seeds=int(args.seeds), workers=args.workers, scheduler=args.scheduler,
        offline_only=bool(args.offline_only), json=bool(args.json), allow_uncertified=bool(args.allow_uncertified),
        lockstep=bool(args.lockstep), no_rt=bool(args.no_rt), in_process=bool(args.in_process),
        ctrl_opt=tuple(args.ctrl_opt), plant_opt=tuple(args.plant_opt))
    return CompareRun(**{**fields, **given})
