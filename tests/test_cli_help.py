"""Every command's --help works and explains its main options."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from controller.cli import main as ctrl_main
from hil.cli import main as bench_main
from plant_emulator.cli import main as plant_main


@pytest.mark.parametrize(("main", "argv", "needles"), [
    (ctrl_main, ["--help"], ["--iface", "--gains", "--rate", "--sched-fifo", "FAILSAFE"]),
    (plant_main, ["--help"], ["run", "offline", "table", "paper_bump"]),
    (plant_main, ["run", "--help"], ["--iface", "--scenario", "--lockstep"]),
    (plant_main, ["table", "--help"], ["--seeds", "--convention"]),
    (bench_main, ["--help"], ["--gains", "--scenario", "namespace"]),
])
def test_help_exits_0(main: Callable[[list[str]], int], argv: list[str], needles: list[str],
                      capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for n in needles:
        assert n in out, n
