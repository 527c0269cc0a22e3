"""Service configuration, layered: built-in defaults < config file < command line.

The config file is TOML with one ``[ctrl]`` table whose keys are the long option
names with underscores (``iface``, ``interface``, ``port``, ``gains``, ``rate``,
``corner``, ``force_limit``, ``sched_fifo``, ``mlockall``, ``cpu``, ``gc_freeze``, ``fixed_phase``, ``can_fd``,
``allow_uncertified``, ``strict_rt``, ``stats_json``, ``log_bus``, ``telemetry``, ``zenoh_connect``
(a list of endpoints), ``zenoh_config``, ``vehicle_name``). Without ``--config``,
``/etc/qcar/ctrl.toml`` is read if it exists.

A car's four corners share one file: a ``[corner.FL]`` .. ``[corner.RR]`` table holds the
keys that differ for that corner (e.g. the rear's ``gains``) and is layered over ``[ctrl]``
for the instance whose corner it names (``qcar-ctrl@RL`` runs ``--corner RL``).
python-can's own configuration (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``~/.canrc``)
still applies to whatever the bus options leave open (see ``can_db.bus``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from controller.core import DEFAULT_FORCE_LIMIT, FORCE_FIELD_MAX, ConfigError
from qcar_rt.fields import Fields, Range
from qcar_rt.files import FileProblemError, read_toml
from qcar_rt.timing import RATE_MAX_HZ, RATE_MIN_HZ

DEFAULT_CONFIG = Path("/etc/qcar/ctrl.toml")


@dataclass(frozen=True)
class CtrlConfig:
    iface: str | None = None
    interface: str | None = None
    port: int | None = None
    gains: str | None = None
    vehicle_law: str | None = None
    rate: float = 1000.0
    corner: str = "FL"
    force_limit: float = DEFAULT_FORCE_LIMIT
    sched_fifo: int | None = None
    mlockall: bool = False
    cpu: int | None = None
    gc_freeze: bool = True
    fixed_phase: bool = False
    can_fd: bool = False
    allow_uncertified: bool = False
    strict_rt: bool = False
    stats_json: str | None = None
    log_bus: str | None = None
    telemetry: bool = False
    zenoh_connect: list[str] | None = None
    zenoh_config: str | None = None
    vehicle_name: str | None = None


_TYPES: dict[str, tuple[type, ...]] = {
    "iface": (str,), "interface": (str,), "port": (int,), "gains": (str,), "vehicle_law": (str,),
    "rate": (int, float), "corner": (str,),
    "force_limit": (int, float), "sched_fifo": (int,), "mlockall": (bool,), "cpu": (int,), "gc_freeze": (bool,),
    "fixed_phase": (bool,), "can_fd": (bool,),
    "allow_uncertified": (bool,), "strict_rt": (bool,),
    "stats_json": (str,), "log_bus": (str,), "telemetry": (bool,), "zenoh_connect": (list,), "zenoh_config": (str,),
    "vehicle_name": (str,),
}


#: The documented range of every numeric field of [ctrl] (the command line's options take the same).
CONFIG_RANGES: dict[str, Range] = {
    "ctrl.port": Range(1, 65535, integer=True, doc="udp_multicast port"),
    "ctrl.rate": Range(RATE_MIN_HZ, RATE_MAX_HZ, unit="Hz", doc="loop rate"),
    "ctrl.force_limit": Range(0.0, FORCE_FIELD_MAX, lo_open=True, unit="N", doc="|u| limit (the FORCE_CMD field's)"),
    "ctrl.sched_fifo": Range(None, None, integer=True,
                             doc="SCHED_FIFO priority; 1-99 apply, others fail (reported, fatal with strict_rt)"),
    "ctrl.cpu": Range(None, None, integer=True,
                      doc="CPU to pin to; one the machine lacks fails (reported, fatal with strict_rt)"),
}


CORNER_NAMES = ("FL", "FR", "RL", "RR")
#: Keys holding a path: a relative one is from the config file's folder.
_PATH_KEYS = ("gains", "vehicle_law", "stats_json", "log_bus")
#: A corner's table takes the same ranges as [ctrl] (docs/file-ranges.md lists them once, under ctrl).
_FILE_RANGES = {**CONFIG_RANGES, **{f"corner.{c}.{k[5:]}": r for c in CORNER_NAMES for k, r in CONFIG_RANGES.items()}}


def _values(table: Fields, path: Path, allowed: dict[str, tuple[type, ...]]) -> dict[str, Any]:
    table.unknown(allowed)
    out: dict[str, Any] = {}
    for key in table.data:
        value = table.typed(key, allowed[key])
        if key in _PATH_KEYS and isinstance(value, str) and not Path(value).is_absolute():
            value = str(path.parent / value)
        out[key] = value
    return out


def load_config_file(path: Path, corner: str | None = None) -> dict[str, Any]:
    """The ``[ctrl]`` table of ``path``, with ``[corner.<corner>]`` over it, type-checked; errors name the file
    and key. ``corner`` None: the corner ``[ctrl]`` names (default FL)."""
    try:
        data = read_toml(path, "controller config")
    except FileProblemError as exc:
        raise ConfigError(str(exc)) from None
    root = Fields(data, "", str(path), ConfigError, _FILE_RANGES)
    root.unknown({"ctrl", "corner"})
    out = _values(root.table("ctrl"), path, _TYPES) if "ctrl" in data else {}
    if "corner" in data:
        tables = root.table("corner")
        tables.unknown(CORNER_NAMES)
        per_corner = {k: v for k, v in _TYPES.items() if k != "corner"}
        for name in tables.data:
            values = _values(tables.table(name), path, per_corner)
            if name == (corner or out.get("corner", "FL")).upper():
                out.update(values)
    return out


def layered(config_path: str | None, cli: dict[str, Any]) -> CtrlConfig:
    """Defaults, then the config file (explicit, or /etc/qcar/ctrl.toml if present), then CLI values set."""
    cfg = CtrlConfig()
    path = Path(config_path) if config_path else (DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else None)
    if path is not None:
        corner = cli.get("corner")
        cfg = replace(cfg, **load_config_file(path, str(corner) if corner else None))
    names = {f.name for f in fields(CtrlConfig)}
    given = {k: v for k, v in cli.items() if k in names and v is not None}
    for key, value in given.items():  # the options in the same ranges as the file's fields
        rng = CONFIG_RANGES.get(f"ctrl.{key}")
        problem = rng.problem(value) if rng is not None and not isinstance(value, bool) else None
        if problem:
            raise ConfigError(f"--{key.replace('_', '-')}: {problem}")
    return replace(cfg, **given)
