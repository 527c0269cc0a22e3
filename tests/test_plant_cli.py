"""`qcar-plant` command line: offline runs, bad input, the multicast guard."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from plant_emulator.cli import main


def test_offline_run_prints_passive_and_active_metrics(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["offline", "--scenario", "paper_bump", "--duration", "2", "--gains",
                 "qcar_model/data/paper_Ka.toml", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    res = out["results"]
    assert res["passive"]["rms_force"] == 0.0
    ka = res["qcar_model/data/paper_Ka.toml"]
    assert ka["rms_accel"] < res["passive"]["rms_accel"] and ka["stroke_ok"] and ka["tire_ok"]


def test_scenarios_lists_the_shipped_files(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios"]) == 0
    assert "paper_bump" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [
    ["--iface", "vcan0", "--scenario", "no_such_scenario"],
    ["run", "--iface", "vcan0", "--scenario", "paper_bump", "--corner", "XX"],
    ["run", "--iface", "vcan0", "--scenario", "paper_bump", "--rate", "0"],
    ["offline", "--scenario", "paper_bump", "--gains", "missing.toml"],
    ["table", "--seeds", "0"],
])
def test_bad_input_is_one_line_and_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("qcar-plant: ") and "\n" not in err


def test_udp_multicast_is_refused_outside_a_private_namespace(capsys: pytest.CaptureFixture[str],
                                                             tmp_path: Path) -> None:
    import socket

    if [n for _, n in socket.if_nameindex()] == ["lo"]:
        pytest.skip("this process is already in a loopback-only namespace")
    assert main(["run", "--interface", "udp_multicast", "--iface", "239.74.163.1", "--scenario", "paper_bump"]) == 2
    assert "udp_multicast refused" in capsys.readouterr().err
