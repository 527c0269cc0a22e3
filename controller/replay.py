"""``qcar-replay``: a bus log through ``SuspensionController.update()``, no bus and no clock.

    qcar-replay bus.log [--gains GAINS] [--corner FL] [-o replayed.log] [--json]

Each FORCE_CMD the live controller sent (as the log holds it) marks one of its cycles;
the replay runs one ``update()`` per such cycle, with the log's own timestamps, on the
frames the live cycle had read, and writes the FORCE_CMD it produces (``-o``, a bus
log in the format of its suffix) and a diff against the recorded one. Deterministic:
the same log and gains give the same output on any machine.

Which frames a live cycle read is not in the log (only when they arrived), so the
replay reconstructs it from what the cycle answered: a command that answers a new
state (not ``stale``) read every frame up to the STATE whose counter it echoes; a stale
one read no new STATE. A frame between the answered STATE and the next one (the plant
sends MASS right after STATE) was read in that cycle or the next, depending on when the
live read happened; with the run's gains the replay takes the reading that gives the
recorded command (most frames first), with other gains the one that reads them all.

**Bit for bit.** With the gains the run used, every replayed FORCE_CMD equals the
recorded one byte for byte (value, mode, flags, alive counter, CRC), except where the
live cycle's own clock mattered, which the log does not hold:

* ``time``: the live cycle ran at the time it read the bus; the replay uses the
  command's send stamp (later by the cycle's compute time). Only a mode decision on
  a timeout's edge can differ: a ``mode`` difference.
* ``period``: the DEGRADED decay uses the time since the previous cycle's wake-up;
  the replay uses the time between the two commands: a ``decay`` difference.

The diff counts each kind and lists the first ones. With other gains the commands
differ by design; the diff then shows how much (``--json``: every cycle's pair of forces).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from can_db import Corner, CtrlInfo, ForceCommand, Kind, Mode, decode
from can_db.buslog import BusLogError, read_log
from controller.core import ControllerParams, SuspensionController
from qcar_model.gainsfile import GainsFile, GainsFileError, load_gains
from qcar_rt.helptext import summary

#: Differences listed one by one in the report (the rest are counted).
LISTED = 20


class ReplayError(ValueError):
    """A log the replay cannot use (one line naming the file)."""


@dataclass
class Replay:
    """What a replay produced: the replayed commands beside the recorded ones, and the diff."""

    cycles: int = 0
    identical: int = 0
    differ: dict[str, int] = field(default_factory=lambda: {"mode": 0, "decay": 0, "value": 0, "counter": 0})
    listed: list[dict[str, Any]] = field(default_factory=list)
    pairs: list[tuple[float, float, float]] = field(default_factory=list)  # (t, recorded force, replayed force)
    #: the gains' hash is one the run's CTRL_INFO frames carried: the replay should then be bit for bit
    same_gains: bool = False
    replayed: list[tuple[float, int, bytes]] = field(default_factory=list)

    def as_json(self) -> dict[str, Any]:
        return {"cycles": self.cycles, "identical": self.identical, "differ": self.differ,
                "same_gains": self.same_gains, "first_differences": self.listed}


def _kind(diff_mode: bool, mode: Mode) -> str:
    if diff_mode:
        return "mode"
    return "decay" if mode is Mode.DEGRADED else "value"


def replay(msgs: list[can.Message], gains: GainsFile, corner: Corner = Corner.FL, rate: float = 1000.0) -> Replay:
    """Run the controller over ``msgs`` (see the module docstring)."""
    ctrl = SuspensionController(gains, ControllerParams(corner, rate))
    ctrl.configure()
    cmd_id, state_id = Kind.FORCE_CMD.frame_id(corner), Kind.STATE.frame_id(corner)
    inputs = set(ctrl.receive_ids)
    cmds = [m for m in msgs if m.arbitration_id == cmd_id]
    if not cmds:
        raise ReplayError(f"no FORCE_CMD of corner {corner.name} (0x{cmd_id:03X}) in the log: nothing to replay")
    period = 1.0 / rate
    t_prev = cmds[0].timestamp - period
    ctrl.activate(t_prev)
    pending: list[tuple[int, bytes, float]] = []
    out = Replay()
    info_id = Kind.CTRL_INFO.frame_id(corner)
    hashes = set()
    for m in msgs:
        if m.arbitration_id == info_id:
            try:
                info = decode(info_id, bytes(m.data))[2]
            except ValueError:
                continue
            if isinstance(info, CtrlInfo):
                hashes.add(info.gains_hash)
    out.same_gains = gains.hash32 in hashes
    it = iter(m for m in msgs if m.arbitration_id in inputs)
    nxt = next(it, None)
    for c in cmds:
        t = c.timestamp
        while nxt is not None and nxt.timestamp <= t:
            pending.append((nxt.arbitration_id, bytes(nxt.data), nxt.timestamp))
            nxt = next(it, None)
        try:
            rec = decode(cmd_id, bytes(c.data))[2]
        except ValueError:
            continue  # not a command the live controller could have sent
        assert isinstance(rec, ForceCommand)
        if rec.mode is Mode.STOPPED:  # the live loop's last frame: deactivate()
            fid, payload = ctrl.deactivate(t)
        else:
            # what the live cycle had read: up to the STATE it answers (fresh), or no new STATE (stale)
            first_state = next((i for i, f in enumerate(pending) if f[0] == state_id), len(pending))
            cuts = [first_state]  # stale: the cycle read no new STATE
            if not rec.stale:
                hits = [i for i, f in enumerate(pending)
                        if f[0] == state_id and len(f[1]) > 1 and f[1][1] & 0x0F == rec.state_counter]
                if hits:  # up to the answered STATE, and any of the frames after it before the next STATE
                    after = next((i for i in range(hits[-1] + 1, len(pending)) if pending[i][0] == state_id),
                                 len(pending))
                    cuts = list(range(after, hits[-1], -1))
                else:
                    cuts = [len(pending)]
            ctrl, fid, payload, cut = _cycle(ctrl, t, t - t_prev, pending, cuts, bytes(c.data) if out.same_gains
                                             else None)
            pending = pending[cut:]
        t_prev = t
        out.cycles += 1
        out.replayed.append((t, fid, payload))
        got = decode(fid, payload)[2]
        assert isinstance(got, ForceCommand)
        out.pairs.append((t, float(rec.force), float(got.force)))
        if payload == bytes(c.data):
            out.identical += 1
            continue
        if payload[2:] == bytes(c.data)[2:]:
            kind = "counter"  # the same command, another alive counter: a FORCE_CMD missing from the log
        else:
            kind = _kind(got.mode is not rec.mode, rec.mode)
        out.differ[kind] += 1
        if len(out.listed) < LISTED:
            out.listed.append({"t": t, "kind": kind, "recorded": {"mode": rec.mode.name, "force": rec.force},
                               "replayed": {"mode": got.mode.name, "force": got.force}})
    return out


def _cycle(ctrl: SuspensionController, t: float, period: float, pending: list[tuple[int, bytes, float]],
           cuts: list[int], recorded: bytes | None) -> tuple[SuspensionController, int, bytes, int]:
    """One cycle on ``pending[:cut]``: the first cut (most frames first) whose command is ``recorded``, if given
    and more than one cut is possible (a frame right after the answered STATE, a MASS most often, was read in
    the same cycle or the next one: the live read's time is not in the log); else the first cut."""
    if recorded is not None and len(cuts) > 1:
        for cut in cuts:
            trial = copy.deepcopy(ctrl, {id(ctrl.gains_file): ctrl.gains_file})
            res = trial.update(t, period, pending[:cut])
            if res.payload == recorded:
                return trial, res.frame_id, res.payload, cut
    res = ctrl.update(t, period, pending[:cuts[0]])
    return ctrl, res.frame_id, res.payload, cuts[0]


def write_log(path: str | Path, frames: list[tuple[float, int, bytes]], channel: str = "can0") -> None:
    """The replayed commands as a bus log (the suffix picks the format), written whole then renamed."""
    from can_db.buslog import open_writer

    p = Path(path)
    tmp = p.with_name(p.name + ".tmp" + p.suffix)
    w = open_writer(tmp)
    for t, fid, payload in frames:
        w.on_message_received(can.Message(timestamp=t, arbitration_id=fid, data=payload, is_extended_id=False,
                                          is_rx=False, channel=channel))
    w.stop()
    tmp.replace(p)


def build_parser() -> argparse.ArgumentParser:
    from qcar_rt.version import add_version

    p = argparse.ArgumentParser(prog="qcar-replay", description=summary(__doc__),
                                epilog="Exit codes: 0 replayed (with the run's gains, as its CTRL_INFO hash says: "
                                       "bit for bit apart from the documented timing exceptions), 1 the run's gains "
                                       "gave other differences, 2 bad input.")
    add_version(p)
    p.add_argument("log", help="bus log of a run (qcar-bench's OUT/bus.log, qcar-ctrl --log-bus, candump -L)")
    p.add_argument("--gains", help="gains file to replay with (default: the run's, from OUT/bench.json beside the log)")
    p.add_argument("--corner", default="FL", help="corner whose controller is replayed (default FL)")
    p.add_argument("--rate", type=float, default=1000.0, help="the live loop's rate, Hz (default 1000)")
    p.add_argument("-o", "--output", help="write the replayed FORCE_CMDs here (a bus log; suffix = format)")
    p.add_argument("--json", action="store_true", help="print the diff as JSON")
    return p


def _gains_of_run(log: Path) -> str:
    bench = log.parent / "bench.json"
    try:
        return str(json.loads(bench.read_text())["gains"])
    except (OSError, ValueError, KeyError):
        raise ReplayError(f"--gains: not given, and {bench} does not name the run's gains") from None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from qcar_rt.files import FileProblemError, writable_output

    try:
        corner = Corner.parse(args.corner)
        if not (math.isfinite(args.rate) and args.rate > 0):
            raise ReplayError(f"--rate: must be a positive number of Hz, got {args.rate!r}")
        if args.output:
            writable_output(args.output, "-o")
        gains = load_gains(args.gains or _gains_of_run(Path(args.log)))
        msgs = read_log(args.log)
        res = replay(msgs, gains, corner, args.rate)
    except (ReplayError, BusLogError, GainsFileError, FileProblemError, ValueError) as exc:
        print(f"qcar-replay: {exc}", file=sys.stderr)
        return 2
    if args.output:
        write_log(args.output, res.replayed)
    timing = res.differ["mode"] + res.differ["decay"]
    other = res.differ["value"] + res.differ["counter"]
    whose = "the run's gains" if res.same_gains else "other gains than the run's (CTRL_INFO)"
    if args.json:
        print(json.dumps(res.as_json() | {"gains": gains.path}))
    else:
        print(f"{args.log}: {res.cycles} cycles replayed with {gains.path} ({whose}): {res.identical} FORCE_CMDs "
              f"identical "
              f"to the recorded ones; {timing} differ where the live cycle's clock mattered (mode "
              f"{res.differ['mode']}, decay {res.differ['decay']}); {other} differ otherwise (value "
              f"{res.differ['value']}, counter {res.differ['counter']})")
        for d in res.listed[:5]:
            print(f"  t = {d['t']:.6f}: {d['kind']}: recorded {d['recorded']['mode']} {d['recorded']['force']:g} N, "
                  f"replayed {d['replayed']['mode']} {d['replayed']['force']:g} N")
        if args.output:
            print(f"wrote {args.output}")
    return 1 if res.same_gains and other else 0


if __name__ == "__main__":
    raise SystemExit(main())
