"""zenoh configuration: loopback only unless told otherwise.

Default: peer mode, multicast and gossip scouting off, no listening, connect to
``tcp/127.0.0.1:7447`` (where ``qcar-record`` listens). ``--zenoh-connect EP`` (and
``--zenoh-listen EP``) replace the endpoints; ``--zenoh-config FILE`` (JSON5) replaces
the whole configuration, e.g. to reach a router or a fleet.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: zenoh link protocols whose address is host:port.
HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
#: Every protocol an endpoint may name (zenoh 1.x locators: <protocol>/<address>[?metadata][#config]).
PROTOCOLS = (*HOST_PORT_PROTOCOLS, "unixsock-stream", "unixpipe", "vsock", "serial")


class ZenohConfigError(ValueError):
    """Bad telemetry configuration; the message names the file or option."""


def make_config(connect: list[str] | None = None, listen: list[str] | None = None,
                config_file: str | None = None) -> Any:
    """A ``zenoh.Config`` (zenoh is imported here: it is an optional dependency)."""
    import zenoh

    if config_file:
        try:
            return zenoh.Config.from_file(config_file)
        except Exception as exc:  # zenoh raises its own ZError types
            raise ZenohConfigError(f"{config_file}: not a usable zenoh config: {exc}") from None
    cfg = zenoh.Config()
    for key, value in (
        ("mode", "peer"),
        ("scouting/multicast/enabled", False),
        ("scouting/gossip/enabled", False),
        ("connect/endpoints", list(connect) if connect is not None else [DEFAULT_ENDPOINT]),
        ("listen/endpoints", list(listen or [])),
    ):
        try:
            cfg.insert_json5(key, json.dumps(value))
        except Exception as exc:
            raise ZenohConfigError(f"zenoh option {key} = {value!r}: {exc}") from None
    return cfg


def check_endpoint(endpoint: str, option: str = "--zenoh-connect") -> None:
    """Refuse an endpoint that is not ``<protocol>/<address>`` (host:port for tcp, udp, tls, quic, ws) in one line."""
    proto, sep, rest = endpoint.partition("/")
    address = rest.split("?")[0].split("#")[0]
    hint = f"expected e.g. {DEFAULT_ENDPOINT}"
    if not sep or proto not in PROTOCOLS or not address:
        raise ZenohConfigError(f"{option}: {endpoint!r} is not a zenoh endpoint ({hint}; protocols: "
                               f"{', '.join(PROTOCOLS)})")
    if proto in HOST_PORT_PROTOCOLS:
        host, colon, port = address.rpartition(":")
        if not colon or not host.strip("[]") or not port.isdigit() or not 0 < int(port) < 65536:
            raise ZenohConfigError(f"{option}: {endpoint!r} needs host:port with a port in 1..65535 ({hint})")


def check_config_file(path: str) -> None:
    if not Path(path).is_file():
        raise ZenohConfigError(f"{path}: no such zenoh config file")


def add_arguments(p: Any) -> None:
    """The telemetry options shared by qcar-ctrl and qcar-plant (an argparse parser)."""
    g = p.add_argument_group("telemetry (zenoh; needs the 'telemetry' extra)")
    g.add_argument("--telemetry", action="store_true", default=None,
                   help=f"publish batched telemetry (default endpoint {DEFAULT_ENDPOINT}, where qcar-record listens)")
    g.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to connect to (repeatable; implies --telemetry)")
    g.add_argument("--zenoh-config", metavar="FILE", help="full zenoh JSON5 config (implies --telemetry)")
    g.add_argument("--vehicle-name", help="the <vehicle> part of the key expressions (default: the vehicle's name)")


def factory(connect: list[str] | None, config_file: str | None) -> Any:
    """A zero-argument callable that builds the zenoh config (called in the publisher thread).

    Raises :class:`ZenohConfigError` now, not in the publisher thread later, when zenoh
    (the 'telemetry' extra) is not installed or the config file is bad.
    """
    import importlib.util

    try:
        missing = importlib.util.find_spec("zenoh") is None
    except (ValueError, ImportError):  # a module set to None in sys.modules, or one that is there but broken
        missing = True
    if missing:
        raise ZenohConfigError("telemetry needs eclipse-zenoh: pip install 'qcar[telemetry]'")
    for ep in connect or []:
        check_endpoint(ep)
    if config_file:
        check_config_file(config_file)
    return lambda: make_config(connect=connect, config_file=config_file)
