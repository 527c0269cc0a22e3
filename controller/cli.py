"""``qcar-ctrl`` command line. The service loop is not built yet (issue #5)."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="qcar-ctrl",
        description="Real-time T-S fuzzy H-infinity suspension controller on a CAN bus (systemd service).",
    )
    p.add_argument("--iface", help="CAN channel, e.g. vcan0 (default: python-can config CAN_CHANNEL)")
    p.add_argument("--interface", help="python-can interface name (default: python-can config, else socketcan)")
    p.add_argument("--gains", help="gains file written by qcar-synth")
    p.add_argument("--rate", type=float, default=1000.0, help="loop rate in Hz (default 1000)")
    p.add_argument("--corner", default="FL", help="wheel corner FL|FR|RL|RR (frame-id offset)")
    p.add_argument("--config", help="TOML configuration file, e.g. /etc/qcar/ctrl.toml")
    return p


def main(argv: list[str] | None = None) -> int:
    build_parser().parse_args(argv)
    print("qcar-ctrl: the controller service is not implemented yet (issue #5)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
