"""The controller command is not built yet: it says so and exits 2; --help works for both commands."""

from __future__ import annotations

import pytest

from controller.cli import main as ctrl_main
from plant_emulator.cli import main as plant_main


def test_unimplemented_controller_exits_2_and_says_so(capsys: pytest.CaptureFixture[str]) -> None:
    assert ctrl_main(["--iface", "vcan0"]) == 2
    err = capsys.readouterr().err
    assert "not implemented yet" in err and "#5" in err


@pytest.mark.parametrize("main", [ctrl_main, plant_main])
def test_help_exits_0(main: object, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])  # type: ignore[operator]
    assert exc.value.code == 0
    assert "--iface" in capsys.readouterr().out or main is plant_main
