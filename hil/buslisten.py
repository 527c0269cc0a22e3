"""The bench's bus listener: a process of its own on the bus that logs every frame it sees.

    python -m hil.buslisten --interface udp_multicast --iface GROUP --port P --out F [--channel-name can0]

Writes with :class:`can_db.buslog.BusLog` (the suffix picks the format; ``.log`` is
candump ``-L``) until SIGTERM or SIGINT, then prints ``logged N frames, dropped M``.

It wakes every :data:`POLL_S` and drains the socket in one go (:class:`can_db.bus.BusReader`),
rather than once per frame: at 1 kHz a wake-up per frame cost this process ~18 % of a
CPU here, on a 2-core host whose other CPU time the plant and the controller need. The
frames keep their kernel receive stamps, so the log's times are the same either way.
"""

from __future__ import annotations

import argparse
import time

from can_db.buslog import BusLog, BusLogError
from qcar_rt.signals import StopFlag

#: Seconds between two drains of the socket (its receive buffer holds far more than this many frames).
POLL_S = 0.02


def main(argv: list[str] | None = None) -> int:
    from can_db.bus import BusConfigError, BusReader, UnsafeNetworkError, open_bus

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
    reader = BusReader(bus, budget=1 << 16)
    try:
        while not stop:
            time.sleep(POLL_S)
            for msg in reader.read_frames()[0]:
                log.rx(msg)
        for msg in reader.read_frames()[0]:  # what came in since the last drain
            log.rx(msg)
    finally:
        dropped = log.close()
        bus.shutdown()
    print(f"logged {log.written} frames, dropped {dropped}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
