"""Commands not built yet say so and exit 2; their --help works."""

from __future__ import annotations

import pytest

from controller.cli import main as ctrl_main
from plant_emulator.cli import main as plant_main


@pytest.mark.parametrize(("main", "issue"), [(ctrl_main, "#5"), (plant_main, "#4")])
def test_unimplemented_command_exits_2_and_says_so(main: object, issue: str, capsys: pytest.CaptureFixture[str]
                                                   ) -> None:
    assert main(["--iface", "vcan0"]) == 2  # type: ignore[operator]
    err = capsys.readouterr().err
    assert "not implemented yet" in err and issue in err


@pytest.mark.parametrize("main", [ctrl_main, plant_main])
def test_help_exits_0(main: object, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])  # type: ignore[operator]
    assert exc.value.code == 0
    assert "--iface" in capsys.readouterr().out
