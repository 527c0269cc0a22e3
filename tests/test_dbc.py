"""The DBC file: generated consistently, dumped cleanly by cantools, readable by cantools decode."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from can_db import Corner, ForceCommand, Kind, Mode, StateFrame, database, dbc_path, encode
from can_db.database import data_id_list

REPO = Path(__file__).resolve().parents[1]


def cantools_cmd() -> list[str]:
    exe = shutil.which("cantools", path=str(Path(sys.executable).parent))
    return [exe] if exe else [sys.executable, "-m", "cantools"]


def test_committed_dbc_matches_generator() -> None:
    sys.path.insert(0, str(REPO / "tools"))
    try:
        import gen_dbc
    finally:
        sys.path.pop(0)
    assert dbc_path().read_text() == gen_dbc.render()


def test_cantools_dump_is_clean() -> None:
    r = subprocess.run([*cantools_cmd(), "dump", str(dbc_path())], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip() == ""
    assert "warning" not in r.stdout.lower()
    assert r.stdout.count("Name:") == 28


def test_contract_shape() -> None:
    db = database()
    assert len(db.messages) == 7 * 4
    for m in db.messages:
        assert m.frame_id <= 0x7FF and not m.is_extended_frame
        assert m.length <= 8
        names = [s.name for s in m.signals]
        assert names[:2] == ["crc", "counter"], m.name
        assert len(data_id_list(m.frame_id)) == 16
        assert m.cycle_time and m.cycle_time > 0
        for s in m.signals:
            assert s.comment, f"{m.name}.{s.name} has no comment"
    for counter in range(16):  # at every counter value the 28 messages' data ids differ: a copy onto another id fails
        ids = [data_id_list(m.frame_id)[counter] for m in db.messages]
        assert len(set(ids)) == len(ids), counter
    for m in db.messages:  # and within a list: a frame replayed with another counter fails too
        assert len(set(data_id_list(m.frame_id))) == 16, m.name
    for kind in Kind:
        for corner in Corner:
            assert db.get_message_by_frame_id(kind.frame_id(corner)).name == f"{kind.name}_{corner.name}"


def test_cantools_decode_reads_candump_log(tmp_path: Path) -> None:
    lines = []
    for i in range(5):
        fid, data = encode(StateFrame(0.001 * i, -0.002, 0.1, -0.3), Corner.RL, i)
        lines.append(f"({1000 + i * 0.001:.6f}) vcan0 {fid:03X}#{data.hex().upper()}")
        fid, data = encode(ForceCommand(-150.25 * i, Mode.ACTIVE, i), Corner.RL, i)
        lines.append(f"({1000 + i * 0.001:.6f}) vcan0 {fid:03X}#{data.hex().upper()}")
    log = tmp_path / "candump.log"
    log.write_text("\n".join(lines) + "\n")
    with log.open() as f:
        r = subprocess.run([*cantools_cmd(), "decode", str(dbc_path())], stdin=f, capture_output=True, text=True,
                           timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("STATE_RL(") == 5
    assert r.stdout.count("FORCE_CMD_RL(") == 5
    assert "force: -601.0 N" in r.stdout
    assert "mode: ACTIVE" in r.stdout


@pytest.mark.parametrize("corner", list(Corner))
def test_ids_are_base_plus_corner(corner: Corner) -> None:
    fid, _ = encode(StateFrame(0, 0, 0, 0), corner, 0)
    assert fid == 0x110 + int(corner)
