"""Service configuration, layered: built-in defaults < config file < command line.

The config file is TOML with one ``[ctrl]`` table whose keys are the long option
names with underscores (``iface``, ``interface``, ``port``, ``gains``, ``rate``,
``corner``, ``force_limit``, ``sched_fifo``, ``mlockall``, ``cpu``, ``gc_freeze``, ``fixed_phase``,
``allow_uncertified``, ``strict_rt``, ``stats_json``, ``telemetry``, ``zenoh_connect``
(a list of endpoints), ``zenoh_config``, ``vehicle_name``). Without ``--config``,
``/etc/qcar/ctrl.toml`` is read if it exists.
python-can's own configuration (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``~/.canrc``)
still applies to whatever the bus options leave open (see ``can_db.bus``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from controller.core import DEFAULT_FORCE_LIMIT, ConfigError
from qcar_rt.fields import Fields
from qcar_rt.files import FileProblemError, read_toml

DEFAULT_CONFIG = Path("/etc/qcar/ctrl.toml")


@dataclass(frozen=True)
class CtrlConfig:
    iface: str | None = None
    interface: str | None = None
    port: int | None = None
    gains: str | None = None
    rate: float = 1000.0
    corner: str = "FL"
    force_limit: float = DEFAULT_FORCE_LIMIT
    sched_fifo: int | None = None
    mlockall: bool = False
    cpu: int | None = None
    gc_freeze: bool = True
    fixed_phase: bool = False
    allow_uncertified: bool = False
    strict_rt: bool = False
    stats_json: str | None = None
    telemetry: bool = False
    zenoh_connect: list[str] | None = None
    zenoh_config: str | None = None
    vehicle_name: str | None = None


_TYPES: dict[str, tuple[type, ...]] = {
    "iface": (str,), "interface": (str,), "port": (int,), "gains": (str,), "rate": (int, float), "corner": (str,),
    "force_limit": (int, float), "sched_fifo": (int,), "mlockall": (bool,), "cpu": (int,), "gc_freeze": (bool,),
    "fixed_phase": (bool,),
    "allow_uncertified": (bool,), "strict_rt": (bool,),
    "stats_json": (str,), "telemetry": (bool,), "zenoh_connect": (list,), "zenoh_config": (str,),
    "vehicle_name": (str,),
}


def load_config_file(path: Path) -> dict[str, Any]:
    """The ``[ctrl]`` table of ``path``, type-checked; errors name the file and key."""
    try:
        data = read_toml(path, "controller config")
    except FileProblemError as exc:
        raise ConfigError(str(exc)) from None
    root = Fields(data, "", str(path), ConfigError)
    root.unknown({"ctrl"})
    if "ctrl" not in data:
        return {}
    table = root.table("ctrl")
    table.unknown(_TYPES)
    out: dict[str, Any] = {}
    for key in table.data:
        value = table.typed(key, _TYPES[key])
        if key in ("gains", "stats_json") and isinstance(value, str) and not Path(value).is_absolute():
            value = str(path.parent / value)
        out[key] = value
    return out


def layered(config_path: str | None, cli: dict[str, Any]) -> CtrlConfig:
    """Defaults, then the config file (explicit, or /etc/qcar/ctrl.toml if present), then CLI values set."""
    cfg = CtrlConfig()
    path = Path(config_path) if config_path else (DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else None)
    if path is not None:
        cfg = replace(cfg, **load_config_file(path))
    names = {f.name for f in fields(CtrlConfig)}
    return replace(cfg, **{k: v for k, v in cli.items() if k in names and v is not None})
