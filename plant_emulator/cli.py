"""``qcar-plant`` command line. The emulator is not built yet (issue #4)."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="qcar-plant",
        description="Quarter-car emulator on a CAN bus: road, masses, actuator delay and fault.",
    )
    p.add_argument("--iface", help="CAN channel, e.g. vcan0")
    p.add_argument("--interface", help="python-can interface name (default: python-can config, else socketcan)")
    p.add_argument("--scenario", help="scenario TOML file")
    return p


def main(argv: list[str] | None = None) -> int:
    build_parser().parse_args(argv)
    print("qcar-plant: the emulator is not implemented yet (issue #4)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
