"""A bad input or output path is one line on stderr, exit 2, before any work, and nothing is written.

(As root, a folder's permission bits do not stop a write, so unwritable folders are
not among the cases: the check uses ``os.access`` and holds for ordinary users.)
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from controller.cli import main as ctrl_main
from hil.cli import main as bench_main
from synth.cli import main as synth_main
from telemetry.recorder import main as record_main

KA = "qcar_model/data/paper_Ka.toml"
CTRL = ["--interface", "virtual", "--iface", "bad-paths", "--allow-uncertified", "--duration", "0.1"]
MAINS: dict[str, Callable[[list[str]], int]] = {"ctrl": ctrl_main, "synth": synth_main, "bench": bench_main,
                                                 "record": record_main}


def _cases(tmp: Path) -> list[tuple[str, list[str], str]]:
    (tmp / "adir").mkdir()
    (tmp / "afile").write_text("x")
    (tmp / "binary.toml").write_bytes(bytes(range(256)) * 4)
    missing = str(tmp / "no" / "such" / "folder" / "x")
    return [
        ("ctrl", [*CTRL, "--gains", KA, "--stats-json", missing + ".json"], "--stats-json: folder"),
        ("ctrl", [*CTRL, "--gains", KA, "--stats-json", str(tmp / "adir")], "--stats-json: " + str(tmp / "adir")),
        ("ctrl", [*CTRL, "--gains", str(tmp / "adir")], "is a directory"),
        ("ctrl", [*CTRL, "--gains", str(tmp / "binary.toml")], "not a text gains file"),
        ("ctrl", [*CTRL, "--gains", str(tmp / "nothere.toml")], "no such file"),
        ("synth", ["design", "-o", missing + ".toml"], "-o: folder"),
        ("synth", ["design", "-o", str(tmp / "adir")], "is a directory"),
        ("synth", ["verify", str(tmp / "binary.toml")], "not a text gains file"),
        ("bench", ["--gains", KA, "--in-process", "--out", str(tmp / "afile")], "exists and is not a folder"),
        ("record", ["--out", missing + ".rrd"], "--out: folder"),
        ("record", ["--out", str(tmp / "adir")], "is a directory"),
    ]


@pytest.mark.parametrize("k", range(11))
def test_a_bad_path_is_one_line_and_exit_2_and_nothing_is_written(
        k: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cli, argv, says = _cases(tmp_path)[k]
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert MAINS[cli](argv) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and says in err[0] and "Traceback" not in err[0], err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
