#!/usr/bin/env python3
"""Encode/decode cost per frame and bus load at 1 kHz (one and four corners).

Run: ``python bench/bench_can.py``. Prints figures; asserts nothing.
Bus load uses the worst-case bit-stuffed length of a classic 11-bit frame,
47 + 8n + floor((34 + 8n - 1) / 4) bits (Davis et al., 2007; includes 3-bit IFS).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from can_db import Corner, E2EReceiver, ForceCommand, Kind, MassFrame, Mode, StateFrame, decode, encode
from can_db.database import cycle_time_s, message


def per_call_us(fn: Callable[[], object], n: int = 20000) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def worst_case_bits(dlc: int) -> int:
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def main() -> None:
    state = StateFrame(0.0123, -0.0045, 0.321, -1.234)
    force = ForceCommand(-812.25, Mode.ACTIVE, 7)
    sid, sp = encode(state, Corner.FL, 3)
    fid, fp = encode(force, Corner.FL, 3)
    rx = E2EReceiver([sid], t0=0.0)
    t = [0.0]
    c = [0]

    def check() -> object:
        c[0] += 1
        t[0] += 0.001
        return rx.check(sid, encode(state, Corner.FL, c[0])[1], t[0])

    enc_check = per_call_us(lambda: encode(state, Corner.FL, 3))
    print("codec cost per frame (this machine):")
    print(f"  encode STATE      {per_call_us(lambda: encode(state, Corner.FL, 3)):7.1f} us")
    print(f"  decode STATE      {per_call_us(lambda: decode(sid, sp)):7.1f} us")
    print(f"  encode FORCE_CMD  {per_call_us(lambda: encode(force, Corner.FL, 3)):7.1f} us")
    print(f"  decode FORCE_CMD  {per_call_us(lambda: decode(fid, fp)):7.1f} us")
    print(f"  E2E check+decode  {per_call_us(check) - enc_check:7.1f} us (STATE)")
    print(f"  encode MASS       {per_call_us(lambda: encode(MassFrame(973.0, 114.0), Corner.FL, 1)):7.1f} us")
    print()
    print("bus load at 1 Mbit/s, worst-case bit stuffing:")
    print(f"  {'frame':14s} {'dlc':>3s} {'period':>8s} {'bits':>5s} {'kbit/s':>8s}")
    total = 0.0
    for kind in Kind:
        m = message(kind.frame_id(Corner.FL))
        bits = worst_case_bits(m.length)
        rate = 1.0 / cycle_time_s(kind)
        total += bits * rate
        print(f"  {kind.name:14s} {m.length:3d} {cycle_time_s(kind) * 1e3:6.0f}ms {bits:5d} {bits * rate / 1e3:8.1f}")
    print(f"  one corner: {total / 1e3:.1f} kbit/s = {total / 1e6:.1%} of 1 Mbit/s")
    print(f"  four corners: {4 * total / 1e3:.1f} kbit/s = {4 * total / 1e6:.1%} of 1 Mbit/s")


if __name__ == "__main__":
    main()
