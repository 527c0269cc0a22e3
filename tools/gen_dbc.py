#!/usr/bin/env python3
"""Write can_db/qcar.dbc from the frame table below.

The DBC file is the contract; this script only keeps its 28 per-corner messages
consistent. ``tests/test_dbc.py`` checks the committed file equals this output.
Run: ``python tools/gen_dbc.py > can_db/qcar.dbc``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

CORNERS = ("FL", "FR", "RL", "RR")
CTRL, PLANT, BENCH = "QCAR_CTRL", "QCAR_PLANT", "QCAR_BENCH"  # BENCH: the HIL observer and qcar-mon
#: AUTOSAR E2E Profile 2: each message has a DataIDList of 16 data ids, one per alive counter value.
#: Entry i of a message is (its base data id + DATA_ID_STEP * i) mod 256. The base ids differ between
#: the 28 messages, so at every counter value the 28 entries differ too (a frame copied onto another id
#: fails its CRC whatever its counter); the step is odd, so a list's 16 entries differ from each other.
DATA_ID_STEP = 0x11
COUNTER_VALUES = 16


@dataclass(frozen=True)
class Sig:
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    lo: float
    hi: float
    unit: str
    comment: str


@dataclass(frozen=True)
class Msg:
    base: int
    name: str
    dlc: int
    period_ms: int
    sender: str
    receiver: str
    data_id: int  # base of the DataIDList (FL corner; +16 per corner)
    comment: str
    signals: tuple[Sig, ...]


def e2e() -> tuple[Sig, Sig]:
    return (
        Sig("crc", 0, 8, False, 1, 0, 0, 255, "",
            "E2E Profile 2 CRC-8H2F (poly 0x2F) over data bytes 1..n-1 then E2E_DataIDList[counter]"),
        Sig("counter", 8, 4, False, 1, 0, 0, 15, "", "E2E alive counter, +1 mod 16 per frame sent"),
    )


def q(name: str, start: int, length: int, scale: float, unit: str, what: str, signed: bool = True,
      offset: float = 0.0) -> Sig:
    lo = offset + (-(2 ** (length - 1)) if signed else 0) * scale
    hi = offset + ((2 ** (length - 1) - 1) if signed else 2 ** length - 1) * scale
    return Sig(name, start, length, signed, scale, offset, lo, hi, unit,
               f"{what}; range [{lo:g}, {hi:g}] {unit}, resolution {scale:g} {unit}".strip())


def flag(name: str, start: int, what: str) -> Sig:
    return Sig(name, start, 1, False, 1, 0, 0, 1, "", what)


MODE = "controller mode: 0 INIT, 1 ACTIVE, 2 DEGRADED, 3 FAILSAFE, 4 STOPPED"
QUANT = ("quantisation of all state, mass and force signals together changes RMS body "
         "acceleration by < 1 % on an ISO C road with K_s of eq. (37) (tests/test_quantisation.py)")

MESSAGES = (
    Msg(0x100, "FORCE_CMD", 6, 1, CTRL, PLANT, 0x31,
        "Actuator force command, one per state frame answered. " + QUANT,
        (*e2e(),
         Sig("mode", 12, 4, False, 1, 0, 0, 15, "", MODE),
         q("force", 16, 16, 0.25, "N", "commanded actuator force u (eq. 11), positive pushes the body up"),
         Sig("state_counter", 32, 4, False, 1, 0, 0, 15, "",
             "E2E counter of the state frame this command answers (latency tracing)"),
         flag("saturated", 36, "force was limited to the configured force limit"),
         flag("premise_clamped", 37, "a mass lay outside the gains' premise range and was clamped"),
         flag("delay_exceeded", 38, "state age exceeded the delay bound dbar the gains were certified for"),
         flag("stale", 39, "no fresh valid state this period (DEGRADED/FAILSAFE)"),
         flag("fallback", 40, "masses stale (no valid MASS frame for 0.5 s): the gains file's fallback gain, "
              "certified over the whole premise range, acts instead of the scheduled law (mode stays ACTIVE)"),
         flag("premise_mismatch", 41, "the memberships moved more over the delay bound dbar than the mismatch "
              "bound delta the scheduled gains were certified for (masses changing faster than certified)"))),
    Msg(0x110, "STATE", 8, 1, PLANT, CTRL, 0x52,
        "Suspension state x = [zs-zu, zu-zr, zs', zu'] (eq. 2). " + QUANT,
        (*e2e(),
         q("x1", 12, 13, 3.125e-5, "m", "suspension deflection zs-zu"),
         q("x2", 25, 13, 3.125e-5, "m", "tyre deflection zu-zr"),
         q("x3", 38, 13, 0.0005, "m/s", "sprung mass velocity zs'"),
         q("x4", 51, 13, 0.001, "m/s", "unsprung mass velocity zu'"))),
    Msg(0x120, "MASS", 6, 10, PLANT, CTRL, 0x63,
        "Premise variables: measured sprung and unsprung masses.",
        (*e2e(),
         q("ms", 16, 16, 0.1, "kg", "sprung mass ms", signed=False),
         q("mu", 32, 16, 0.01, "kg", "unsprung mass mu", signed=False))),
    Msg(0x180, "CTRL_STATUS", 8, 100, CTRL, PLANT, 0x74,
        "Controller heartbeat: mode and wrapping event counters (a reader takes differences mod 2**bits).",
        (*e2e(),
         Sig("mode", 12, 4, False, 1, 0, 0, 15, "", MODE),
         Sig("transitions", 16, 8, False, 1, 0, 0, 255, "", "mode transitions since start, mod 256"),
         Sig("overruns", 24, 12, False, 1, 0, 0, 4095, "", "loop cycles skipped by overrun since start, mod 4096"),
         Sig("rejected", 36, 12, False, 1, 0, 0, 4095, "",
             "received frames dropped since start, mod 4096: E2E failures and transport drops "
             "(malformed, CAN FD, error and remote frames)"),
         Sig("premise_clamps", 48, 8, False, 1, 0, 0, 255, "", "updates with clamped masses since start, mod 256"),
         Sig("premise_mismatches", 56, 8, False, 1, 0, 0, 255, "",
             "updates flagged premise_mismatch since start, mod 256"))),
    Msg(0x190, "CTRL_INFO", 8, 1000, CTRL, BENCH, 0x85,
        "Controller identity and timing: gains file hash, state-to-command latency p99.",
        (*e2e(),
         flag("certified", 12, "the gains file's certificate was re-checked at start-up and holds "
                               "(0: uncertified gains run with --allow-uncertified)"),
         Sig("gains_hash", 16, 32, False, 1, 0, 0, 4294967295, "",
             "first 32 bits of the gains file content hash (sha256)"),
         q("latency_p99", 48, 16, 1e-6, "s",
           "state-to-command latency p99 over the last CTRL_INFO period (1 s at 1 kHz), sent as at most the top",
           signed=False))),
    Msg(0x1A0, "PLANT_STATUS", 8, 10, PLANT, BENCH, 0x96,
        "Bench truth from the emulator (not present on a vehicle).",
        (*e2e(),
         flag("cmd_timeout", 12, "no valid force command within the plant's timeout: applied force is 0"),
         q("applied_force", 16, 16, 0.25, "N", "force the actuator applies, m_a u(t - d(t))"),
         q("fault_gain", 32, 12, 0.00025, "", "actuator effectiveness m_a", signed=False),
         q("delay", 44, 12, 1e-5, "s", "actuator transport delay d(t)", signed=False),
         q("cmd_age", 56, 8, 0.001, "s", "age of the newest valid command, saturating", signed=False))),
    Msg(0x1B0, "CTRL_HEALTH", 6, 20, CTRL, BENCH, 0xA7,
        "Actuator health as the controller estimates it from STATE, MASS and its own commands (no plant truth): "
        "the body equation ms zs'' = -ks x1 - cs (x3 - x4) + m_a u(t - d), both sides filtered alike, "
        "normalised forgetting least squares (controller/health.py); with a design bank, the member it selects "
        "(controller/bank.py).",
        (*e2e(),
         flag("degraded", 12, "estimate below 0.5 with confidence >= 0.3; cleared above 0.6 (hysteresis)"),
         flag("excited", 13, "the last state updated the fit (0: no excitation, not ACTIVE or saturated: held)"),
         flag("vehicle", 14, "the vehicle law acts (a 4 x 16 law on the four corners' STATE frames)"),
         flag("cross_stale", 15, "a vehicle law is loaded, but another corner's STATE or FORCE_CMD is stale, failed "
              "E2E or not ACTIVE: the corner's own design acts"),
         q("m_a", 16, 8, 0.005, "", "estimated actuator effectiveness m_a, published in [0, 1.2]", signed=False),
         q("confidence", 24, 8, 0.004, "", "confidence of the estimate, [0, 1]", signed=False),
         q("member", 32, 4, 1, "", "bank member acting, in interval order; 15: the safe member or no bank",
           signed=False),
         flag("bank", 36, "the gains file is a design bank"),
         flag("supervisor", 37, "the bank's supervisor holds the safe member (the loop contradicted a member)"),
         q("switches", 40, 8, 1, "", "bank member switches, wrapping mod 256", signed=False))),
)


def fmt(x: float) -> str:
    return repr(float(x)) if x != int(x) or abs(x) >= 1e15 else str(int(x))


def render() -> str:
    out = [
        'VERSION "qcar 1"',
        "",
        "NS_ :",
        "",
        "BS_:",
        "",
        f"BU_: {CTRL} {PLANT} {BENCH}",
        "",
    ]
    comments = [
        'CM_ "qcar quarter-car active suspension bus. Classic CAN, 11-bit ids: base + corner offset '
        '(FL 0, FR 1, RL 2, RR 3). Intel byte order. E2E: AUTOSAR E2E Profile 2 (CRC in byte 0, '
        'alive counter 0..15 in the low nibble of byte 1; CRC-8H2F over bytes 1..n-1 followed by the data id '
        'E2E_DataIDList[counter], a string of 16 hex bytes per message). Nodes: QCAR_CTRL the controller, '
        'QCAR_PLANT the plant or vehicle, QCAR_BENCH the HIL observer and monitor.";'
    ]
    attrs = []
    for m in MESSAGES:
        for ci, corner in enumerate(CORNERS):
            fid = m.base + ci
            name = f"{m.name}_{corner}"
            out.append(f"BO_ {fid} {name}: {m.dlc} {m.sender}")
            for s in m.signals:
                sign = "-" if s.signed else "+"
                out.append(
                    f' SG_ {s.name} : {s.start}|{s.length}@1{sign} ({fmt(s.scale)},{fmt(s.offset)}) '
                    f'[{fmt(s.lo)}|{fmt(s.hi)}] "{s.unit}" {m.receiver}'
                )
                comments.append(f'CM_ SG_ {fid} {s.name} "{s.comment}";')
            out.append("")
            comments.append(f'CM_ BO_ {fid} "{m.comment} Corner {corner}. Period {m.period_ms} ms.";')
            attrs.append(f'BA_ "GenMsgCycleTime" BO_ {fid} {m.period_ms};')
            base = m.data_id + 16 * ci
            ids = " ".join(f"{(base + DATA_ID_STEP * i) & 0xFF:02X}" for i in range(COUNTER_VALUES))
            attrs.append(f'BA_ "E2E_DataIDList" BO_ {fid} "{ids}";')
    out += comments
    out += [
        'BA_DEF_ BO_  "GenMsgCycleTime" INT 0 65535;',
        'BA_DEF_ BO_  "E2E_DataIDList" STRING ;',
        'BA_DEF_DEF_  "GenMsgCycleTime" 0;',
        'BA_DEF_DEF_  "E2E_DataIDList" "";',
    ]
    out += attrs
    for m in MESSAGES:
        if any(s.name == "mode" for s in m.signals):
            for ci in range(len(CORNERS)):
                out.append(
                    f'VAL_ {m.base + ci} mode 0 "INIT" 1 "ACTIVE" 2 "DEGRADED" 3 "FAILSAFE" 4 "STOPPED" ;'
                )
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())
