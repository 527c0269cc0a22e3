"""Bus logs in the formats automotive tools read: ASAM MDF4 (.mf4, through python-can's writer and asammdf)
and Vector BLF (.blf). Each is written by qcar's BusLog, read back with python-can's readers and with
asammdf, and decoded with the DBC (asammdf's bus-logging extraction, and cantools)."""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from can_db import Corner, E2ETransmitter, ForceCommand, Mode, Node, StateFrame, dbc_path
from can_db.buslog import BusLog

STATES = [(0.001 * k, -0.0005 * k, 0.01 * k, -0.02 * k) for k in range(40)]


def _write(path: Path) -> list[tuple[int, bytes]]:
    """40 STATE_FL and 40 FORCE_CMD_FL frames, E2E-protected, through BusLog (the loop's logger)."""
    plant, ctrl = E2ETransmitter(Node.PLANT, Corner.FL), E2ETransmitter(Node.CTRL, Corner.FL)
    log = BusLog(path, "can0")
    sent = []
    for x in STATES:
        for fid, p in (plant.encode(StateFrame(*x)), ctrl.encode(ForceCommand(100.0 * x[0], Mode.ACTIVE, 0))):
            log.tx(fid, p)
            sent.append((fid, p))
        time.sleep(0.0005)
    log.close()
    return sent


@pytest.mark.parametrize("suffix", [".mf4", ".blf"])
def test_python_can_reads_back_every_frame(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"run{suffix}"
    sent = _write(path)
    got = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]
    assert got == sent
    ts = [m.timestamp for m in can.LogReader(str(path))]
    assert all(b >= a for a, b in itertools.pairwise(ts)) and abs(ts[0] - time.time()) < 60


def test_asammdf_reads_the_mf4_and_decodes_it_with_the_dbc(tmp_path: Path) -> None:
    asammdf = pytest.importorskip("asammdf")
    path = tmp_path / "run.mf4"
    _write(path)
    mdf = asammdf.MDF(str(path))
    ids = mdf.get("CAN_DataFrame.ID").samples
    assert sorted({int(i) for i in ids}) == [0x100, 0x110] and len(ids) == 80
    decoded = mdf.extract_bus_logging({"CAN": [(str(dbc_path()), 0)]})
    names = {ch.name for group in decoded.groups for ch in group.channels}
    assert "x1" in names and "force" in names, sorted(names)[:20]
    x1 = decoded.get("x1").samples
    np.testing.assert_allclose(x1, [s[0] for s in STATES], atol=3.2e-5)  # the DBC's x1 resolution


def test_cantools_decodes_the_blf(tmp_path: Path) -> None:
    path = tmp_path / "run.blf"
    _write(path)
    db = cantools.database.load_file(str(dbc_path()))
    x1 = [db.decode_message(m.arbitration_id, m.data)["x1"] for m in can.LogReader(str(path))
          if db.get_message_by_frame_id(m.arbitration_id).name == "STATE_FL"]
    np.testing.assert_allclose(x1, [s[0] for s in STATES], atol=3.2e-5)


def test_mf4_without_asammdf_is_one_line_naming_the_extra(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import can.io.mf4

    from can_db.buslog import BusLogError, open_writer

    monkeypatch.setattr(can.io.mf4, "asammdf", None)
    with pytest.raises(BusLogError, match=r"run\.mf4: an MF4 bus log needs asammdf: pip install 'qcar\[mdf\]'"):
        open_writer(tmp_path / "run.mf4")
    assert not (tmp_path / "run.mf4").exists()


@pytest.mark.parametrize("program", ["controller.cli:qcar-ctrl", "plant_emulator.cli:qcar-plant"])
def test_the_services_load_the_mf4_backend_only_for_an_mf4_log(tmp_path: Path, program: str) -> None:
    """qcar-ctrl and qcar-plant start without asammdf, pandas or pyarrow (qcar_rt.lean), and an MF4 bus log
    still works: written through BusLog after the deferral, read back by python-can and by asammdf itself."""
    import json
    import subprocess
    import sys

    pytest.importorskip("asammdf")
    module, prog = program.split(":")
    code = f"""
import json, sys
sys.argv[0] = "/venv/bin/{prog}"
import {module}
before = sorted(m for m in ("asammdf", "pandas", "pyarrow") if sys.modules.get(m) is not None)
sys.path.insert(0, {str(Path(__file__).parent)!r})
from test_buslog_formats import _write
import can
sent = _write(__import__("pathlib").Path({str(tmp_path / "run.mf4")!r}))
got = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader({str(tmp_path / "run.mf4")!r})]
print(json.dumps({{"before": before, "equal": got == sent, "n": len(got),
                   "loaded": sys.modules.get("asammdf") is not None}}))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out == {"before": [], "equal": True, "n": 80, "loaded": True}, out
    import asammdf

    assert len(asammdf.MDF(str(tmp_path / "run.mf4")).get("CAN_DataFrame.ID").samples) == 80
