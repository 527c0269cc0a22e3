"""The bench's bus listener: a process of its own on the bus that logs every frame it sees.

    python -m hil.buslisten --interface udp_multicast --iface GROUP --port P --out F [--channel-name can0]

Writes with :class:`can_db.buslog.BusLog` (the suffix picks the format; ``.log`` is
candump ``-L``) until SIGTERM or SIGINT, then prints ``logged N frames, dropped M``.
"""

from __future__ import annotations

import argparse

from can_db.buslog import BusLog, BusLogError
from qcar_rt.signals import StopFlag


def main(argv: list[str] | None = None) -> int:
    from can_db.bus import BusConfigError, UnsafeNetworkError, open_bus

    ap = argparse.ArgumentParser(prog="python -m hil.buslisten", description="Log every frame on a bus to a file.")
    ap.add_argument("--interface", default=None, help="python-can interface (default: python-can's configuration)")
    ap.add_argument("--iface", default=None, help="channel, e.g. vcan0 or the multicast group")
    ap.add_argument("--port", type=int, default=None, help="udp_multicast port")
    ap.add_argument("--out", required=True, help="log file; the suffix picks the format (.log = candump -L)")
    ap.add_argument("--channel-name", default="can0", help="channel name written in the log (default can0)")
    args = ap.parse_args(argv)
    extra = {} if args.port is None else {"port": args.port}
    try:
        bus = open_bus(args.iface, args.interface, range(0x800), **extra)
    except (BusConfigError, UnsafeNetworkError) as exc:
        print(f"buslisten: {exc}", flush=True)
        return 2
    try:
        log = BusLog(args.out, args.channel_name)
    except BusLogError as exc:
        print(f"buslisten: {exc}", flush=True)
        bus.shutdown()
        return 2
    stop = StopFlag()
    print("ready", flush=True)
    try:
        while not stop:
            msg = bus.recv(timeout=0.1)
            if msg is not None:
                log.rx(msg)
    finally:
        dropped = log.close()
        bus.shutdown()
    print(f"logged {log.written} frames, dropped {dropped}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
