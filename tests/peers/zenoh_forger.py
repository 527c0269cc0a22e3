"""Tier-2 peer: publishes bad telemetry batches, then real ones, to a qcar-record over zenoh.

    zenoh_forger.py --connect tcp/127.0.0.1:PORT [--real 40]

In order, on qcar/forger/FL/plant/truth: a zero-row batch, a truncated batch, a batch of
schema version 99, real batches 0..9, a batch with sequence 5 000 000 (a forged jump),
a batch with sequence 3 (behind), then real batches continuing from 5 000 001. Prints
one JSON line: what was sent.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import zenoh

from telemetry.schema import _HEADER, MAGIC, STREAMS, pack
from telemetry.zconfig import make_config

KEY = "qcar/forger/FL/plant/truth"
ROWS = 25


def batch(seq: int, t0: float) -> bytes:
    st = STREAMS["plant/truth"]
    t = t0 + np.arange(ROWS) * 1e-3
    times = np.stack([t, t + 1000.0], axis=1)
    values = np.zeros((ROWS, len(st.values)), dtype=np.float32)
    values[:, 4] = np.sin(t)  # accel
    return pack(st, seq, times, values)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--real", type=int, default=40)
    args = ap.parse_args()
    session = zenoh.open(make_config(connect=[args.connect]))
    pub = session.declare_publisher(KEY)
    time.sleep(1.0)  # let the session reach the recorder
    st = STREAMS["plant/truth"]
    good = batch(0, 0.0)
    bad = [_HEADER.pack(MAGIC, 1, st.code, 0, 0),  # zero rows
           good[: len(good) // 2],  # truncated
           _HEADER.pack(MAGIC, 99, st.code, 1, 0) + good[_HEADER.size:],  # unknown schema version
           good + bytes(4096),  # oversized: more bytes than its header's rows
           _HEADER.pack(MAGIC, 1, st.code, 65535, 0) + good[_HEADER.size:],  # claims 65535 rows, holds 25
           _HEADER.pack(MAGIC, 1, 200, 1, 0) + good[_HEADER.size:],  # an unknown stream code
           b"QT"]  # shorter than a header
    for b in bad:
        pub.put(b)
    real = 0
    for k in range(10):
        pub.put(batch(k, k * ROWS * 1e-3))
        real += 1
    pub.put(batch(5_000_000, 10 * ROWS * 1e-3))  # a forged jump: a resync, not 5 million lost batches
    real += 1
    pub.put(batch(3, 11 * ROWS * 1e-3))  # behind: out of order, dropped
    for k in range(args.real - 10):
        pub.put(batch(5_000_001 + k, (11 + k) * ROWS * 1e-3))
        real += 1
        time.sleep(0.005)
    time.sleep(1.0)
    session.close()
    print(json.dumps({"bad": len(bad), "real": real, "rows": ROWS, "out_of_order": 1, "resyncs": 1}), flush=True)


if __name__ == "__main__":
    main()
