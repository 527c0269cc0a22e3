"""Every CLI against bad input: one line naming what is wrong, exit 2, and nothing written.

One table over qcar-ctrl, qcar-plant, qcar-synth, qcar-bench and qcar-record: bad
files (missing, a folder, binary, empty, not TOML, a field out of range), bad
options and bad output paths. Each case runs the CLI's ``main`` in-process and checks:

* exit status 2;
* stderr holds exactly one line apart from argparse's usage lines, it names the
  problem (the case's needle) and there is no traceback;
* the scratch folder is unchanged (nothing half-written).

As root, a folder's permission bits do not stop a write, so an unwritable folder is
made the way it stops root too: a read-only tmpfs mounted in a private mount
namespace (``unshare -m``), the CLI run inside it as a process
(:func:`test_an_unwritable_output_folder_is_refused_before_any_work`).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.cli import main as ctrl_main
from hil.cli import main as bench_main
from plant_emulator.cli import main as plant_main
from qcar_model.gainsfile import dumps, with_hash
from synth.cli import main as synth_main
from telemetry.recorder import main as record_main

KA = "qcar_model/data/paper_Ka.toml"
KS = "qcar_model/data/paper_Ks.toml"
MAINS: dict[str, Callable[[list[str]], int]] = {"ctrl": ctrl_main, "plant": plant_main, "synth": synth_main,
                                                 "bench": bench_main, "record": record_main}
CTRL0 = ["--interface", "virtual", "--iface", "bad-inputs", "--duration", "0.1"]
CTRL = [*CTRL0, "--allow-uncertified"]
SCENARIO = """[scenario]
duration = 1.0
[road]
kind = "sine"
"""


def _gains(tmp: Path, name: str, edit: Callable[[dict[str, Any]], None], rehash: bool = True) -> str:
    data = tomllib.loads(Path(KA).read_text())
    edit(data)
    (tmp / name).write_text(dumps(with_hash(data)) if rehash else dumps(data))
    return str(tmp / name)


def _scenario(tmp: Path, name: str, text: str) -> str:
    (tmp / name).write_text(text)
    return str(tmp / name)


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(d: dict[str, Any]) -> None:
        *head, last = path.split(".")
        for k in head:
            d = d[k]
        if value is None:
            del d[last]
        else:
            d[last] = value
    return edit


def cases(tmp: Path) -> list[tuple[str, list[str], str]]:
    (tmp / "adir").mkdir()
    (tmp / "afile").write_text("x")
    (tmp / "binary.toml").write_bytes(bytes(range(256)) * 4)
    (tmp / "empty.toml").write_text("")
    (tmp / "bad.toml").write_text("[unclosed\nx = ")
    (tmp / "vehicle_neg.toml").write_text(Path("qcar_model/data/paper_vehicle.toml").read_text()
                                          .replace("ks = 42720.0", "ks = -1.0"))
    missing = str(tmp / "no" / "such" / "folder" / "x")
    binary, empty, bad, adir = (str(tmp / n) for n in ("binary.toml", "empty.toml", "bad.toml", "adir"))
    g3 = _gains(tmp, "g3.toml", _set("gains", [[1.0, 2.0, 3.0, 4.0]] * 3))
    gnan = _gains(tmp, "gnan.toml", _set("gains", [[1.0, 2.0, 3.0, "nan"]] + [[1.0, 2.0, 3.0, 4.0]] * 3))
    gedit = _gains(tmp, "gedit.toml", _set("design.gamma", 1.0), rehash=False)
    gnoveh = _gains(tmp, "gnoveh.toml", _set("vehicle", None))
    gprem = _gains(tmp, "gprem.toml", _set("premise.ms_min", 2000.0))
    (tmp / "gfmt.toml").write_text(Path(KA).read_text().replace("format_version = 2", "format_version = 99"))
    gfmt = str(tmp / "gfmt.toml")
    gcert = _gains(tmp, "gcert.toml", _set("design.certified", True))
    sc = tmp / "sc"
    sc.mkdir()

    def scen(name: str, text: str) -> str:
        return _scenario(sc, name, text)

    return [
        # --- qcar-ctrl: gains file
        ("ctrl", [*CTRL, "--gains", str(tmp / "nothere.toml")], "no such file"),
        ("ctrl", [*CTRL, "--gains", adir], "is a directory"),
        ("ctrl", [*CTRL, "--gains", binary], "not a text gains file"),
        ("ctrl", [*CTRL, "--gains", empty], "empty.toml"),
        ("ctrl", [*CTRL, "--gains", bad], "not valid TOML"),
        ("ctrl", [*CTRL, "--gains", g3], "gains"),
        ("ctrl", [*CTRL, "--gains", gnan], "gains"),
        ("ctrl", [*CTRL, "--gains", gedit], "content_hash"),
        ("ctrl", [*CTRL, "--gains", gnoveh], "vehicle"),
        ("ctrl", [*CTRL, "--gains", gprem], "premise"),
        ("ctrl", [*CTRL, "--gains", gfmt], "format_version"),
        ("ctrl", [*CTRL0, "--gains", KS], "certif"),
        ("ctrl", [*CTRL0, "--gains", gcert], "certificate"),
        # --- qcar-ctrl: options
        ("ctrl", [*CTRL, "--gains", KA, "--rate", "0"], "rate"),
        ("ctrl", [*CTRL, "--gains", KA, "--rate", "1e9"], "rate"),
        ("ctrl", [*CTRL, "--gains", KA, "--rate", "nan"], "rate"),
        ("ctrl", [*CTRL, "--gains", KA, "--rate", "fast"], "--rate"),
        ("ctrl", [*CTRL, "--gains", KA, "--corner", "XX"], "corner"),
        ("ctrl", [*CTRL, "--gains", KA, "--force-limit", "0"], "--force-limit"),
        ("ctrl", [*CTRL, "--gains", KA, "--force-limit", "1e6"], "--force-limit"),
        ("ctrl", [*CTRL, "--gains", KA, "--duration", "-1"], "duration"),
        ("ctrl", [*CTRL, "--gains", KA, "--stats-json", missing + ".json"], "--stats-json"),
        ("ctrl", [*CTRL, "--gains", KA, "--stats-json", adir], "--stats-json"),
        # root passes os.access almost anywhere: a probe file shows /proc takes none
        ("ctrl", [*CTRL, "--gains", KA, "--stats-json", "/proc/s.json", "--duration", "1.5"], "--stats-json"),
        ("ctrl", [*CTRL, "--gains", KA, "--zenoh-connect", "not-an-endpoint"], "--zenoh-connect"),
        ("ctrl", [*CTRL, "--gains", KA, "--zenoh-connect", "tcp/127.0.0.1"], "--zenoh-connect"),
        ("ctrl", [*CTRL, "--gains", KA, "--zenoh-connect", "tcp/127.0.0.1:70000"], "port"),
        # --- qcar-ctrl: config file
        ("ctrl", [*CTRL, "--config", str(tmp / "nothere.toml")], "no such file"),
        ("ctrl", [*CTRL, "--config", binary], "not a text controller config"),
        ("ctrl", [*CTRL, "--config", bad], "not valid TOML"),
        ("ctrl", [*CTRL, "--config", _scenario(tmp, "c_unknown.toml", "[ctrl]\nturbo = true\n")], "ctrl.turbo"),
        ("ctrl", [*CTRL, "--config", _scenario(tmp, "c_type.toml", "[ctrl]\nrate = \"fast\"\n")], "ctrl.rate"),
        ("ctrl", [*CTRL, "--config", _scenario(tmp, "c_table.toml", "[plant]\nx = 1\n")], "plant"),
        # --- qcar-plant run: scenario file
        ("plant", ["run", "--iface", "vcan0", "--scenario", str(tmp / "nothere.toml")], "no such file"),
        ("plant", ["run", "--iface", "vcan0", "--scenario", adir], "is a directory"),
        ("plant", ["run", "--iface", "vcan0", "--scenario", binary], "not a text scenario"),
        ("plant", ["run", "--iface", "vcan0", "--scenario", bad], "not valid TOML"),
        ("plant", ["run", "--iface", "vcan0", "--scenario", "no_such_scenario"], "not a shipped scenario"),
        ("plant", ["offline", "--scenario", scen("s_table.toml", SCENARIO + "[extra]\n")], "[extra]"),
        ("plant", ["offline", "--scenario", scen("s_neg.toml", SCENARIO.replace("1.0", "-1.0"))],
         "scenario.duration"),
        ("plant", ["offline", "--scenario", scen("s_long.toml", SCENARIO.replace("1.0", "1e7"))],
         "scenario.duration: must be in (0, 604800] s"),
        ("plant", ["offline", "--scenario", scen("s_huge.toml", SCENARIO.replace("1.0", "1e300"))],
         "scenario.duration"),
        ("plant", ["offline", "--scenario", scen("s_str.toml", SCENARIO.replace("1.0", '"long"'))],
         "scenario.duration"),
        ("plant", ["offline", "--scenario", scen("s_noroad.toml", "[scenario]\nduration = 1.0\n")], "[road]"),
        # the frame periods are the DBC's: a scenario that sets one is refused, naming the field
        ("plant", ["offline", "--scenario", scen("s_mperiod.toml", SCENARIO.replace(
            "[scenario]\n", "[scenario]\nmass_period = 0.1\n"))],
         "scenario.mass_period: frame periods come from the DBC"),
        ("plant", ["offline", "--scenario", scen("s_kind.toml", SCENARIO.replace('"sine"', '"cobbles"'))],
         "road.kind"),
        ("plant", ["offline", "--scenario", scen("s_dt.toml", SCENARIO.replace(
            'kind = "sine"', 'kind = "iso"\ngrade = "C"\ndt = 1e-9'))], "road.dt"),
        ("plant", ["offline", "--scenario", scen("s_grade.toml", SCENARIO.replace(
            'kind = "sine"', 'kind = "iso"\ngrade = "Z"'))], "road.grade"),
        ("plant", ["offline", "--scenario", scen("s_csv.toml", SCENARIO.replace(
            'kind = "sine"', 'kind = "csv"\nfile = "nothere.csv"'))], "road.file"),
        ("plant", ["offline", "--scenario", scen("s_mass.toml", SCENARIO + '[masses]\nkind = "heavy"\n')],
         "masses"),
        ("plant", ["offline", "--scenario", scen("s_fault.toml", SCENARIO + '[fault]\nkind = "constant"\nm_a = 1.5\n')],
         "fault"),
        ("plant", ["offline", "--scenario", scen("s_delay.toml", SCENARIO + '[delay]\nkind = "constant"\nd = -0.01\n')],
         "delay"),
        ("plant", ["offline", "--scenario", scen("s_act.toml", SCENARIO + "[actuator]\ncmd_timeout = -1\n")],
         "actuator.cmd_timeout"),
        ("plant", ["offline", "--scenario", scen("s_veh.toml", SCENARIO.replace(
            "[road]", f'vehicle = "{binary}"\n[road]'))], "scenario.vehicle"),
        ("plant", ["offline", "--scenario", scen("s_field.toml", SCENARIO.replace("[road]", "speed = 3\n[road]"))],
         "scenario.speed"),
        # --- qcar-plant: options
        ("plant", ["run", "--iface", "vcan0", "--scenario", "paper_bump", "--duration", "1e300"], "--duration"),
        ("plant", ["run", "--iface", "vcan0", "--scenario", "paper_bump", "--duration", "nan"], "--duration"),
        ("plant", ["run", "--iface", "vcan0", "--scenario", "paper_bump", "--duration", "0"], "--duration"),
        ("plant", ["run", "--iface", "vcan0", "--scenario", "paper_bump", "--rate", "0"], "rate"),
        ("plant", ["run", "--iface", "vcan0", "--scenario", "paper_bump", "--corner", "XX"], "corner"),
        ("plant", ["offline", "--scenario", "paper_bump", "--gains", str(tmp / "nothere.toml")], "no such file"),
        ("plant", ["offline", "--scenario", "paper_bump", "--gains", binary], "not a text gains file"),
        ("plant", ["offline", "--scenario", "paper_bump", "--gains", gedit], "content_hash"),
        ("plant", ["table", "--seeds", "0"], "seeds"),
        ("plant", ["table", "--fault", "2"], "fault"),
        ("plant", ["table", "--gains", adir], "is a directory"),
        # --- qcar-synth design
        ("synth", ["design", "--fault", "1.5:2", "-o", str(tmp / "out.toml")], "fault"),
        ("synth", ["design", "--fault", "abc", "-o", str(tmp / "out.toml")], "fault"),
        ("synth", ["design", "--fault", "0.5:0.1", "-o", str(tmp / "out.toml")], "fault"),
        ("synth", ["design", "--dbar", "-1ms", "-o", str(tmp / "out.toml")], "dbar"),
        ("synth", ["design", "--dbar", "xyz", "-o", str(tmp / "out.toml")], "dbar"),
        ("synth", ["design", "--delay-rate-max", "-0.1", "-o", str(tmp / "out.toml")], "delay_rate_max"),
        ("synth", ["design", "--rho", "0", "-o", str(tmp / "out.toml")], "rho"),
        ("synth", ["design", "--vehicle", str(tmp / "nothere.toml"), "-o", str(tmp / "out.toml")], "no such file"),
        ("synth", ["design", "--vehicle", binary, "-o", str(tmp / "out.toml")], "not a text vehicle file"),
        ("synth", ["design", "--vehicle", bad, "-o", str(tmp / "out.toml")], "not valid TOML"),
        ("synth", ["design", "--vehicle", adir, "-o", str(tmp / "out.toml")], "is a directory"),
        ("synth", ["design", "--vehicle", str(tmp / "vehicle_neg.toml"), "-o", str(tmp / "out.toml")], "ks"),
        ("synth", ["design", "--solver", "NOPE", "-o", str(tmp / "out.toml")], "solver"),
        ("synth", ["design", "-o", missing + ".toml"], "-o"),
        ("synth", ["design", "-o", adir], "is a directory"),
        # --- qcar-synth design --method bank
        ("synth", ["design", "--method", "bank", "--grid", "0.1:0.5,0.6:1", "-o", str(tmp / "out.toml")],
         "do not overlap"),
        ("synth", ["design", "--method", "bank", "--grid", "0.1-0.5", "-o", str(tmp / "out.toml")], "--grid"),
        ("synth", ["design", "--method", "bank", "--grid", "0.1:0.6,0.5:0.9", "-o", str(tmp / "out.toml")],
         "not at 1"),
        ("synth", ["design", "--method", "bank", "--bank-weights", "1,2", "-o", str(tmp / "out.toml")],
         "--bank-weights"),
        ("synth", ["design", "--method", "bank", "--bank-weights", "1,2,-3", "-o", str(tmp / "out.toml")],
         "weights.force"),
        ("synth", ["design", "--method", "bank", "--workers", "0", "-o", str(tmp / "out.toml")], "--workers"),
        ("synth", ["design", "--grid", "0.1:1", "-o", str(tmp / "out.toml")], "only for --method bank"),
        ("synth", ["design", "--no-tune", "-o", str(tmp / "out.toml")], "only for --method bank"),
        # --- qcar-synth verify / analyse
        ("synth", ["verify", str(tmp / "nothere.toml")], "no such file"),
        ("synth", ["verify", binary], "not a text gains file"),
        ("synth", ["verify", empty], "format_version"),
        ("synth", ["verify", g3], "gains"),
        ("synth", ["analyse", adir], "is a directory"),
        ("synth", ["analyse", KA, "--solver", "NOPE"], "solver"),
        # --- qcar-bench
        ("bench", ["--gains", str(tmp / "nothere.toml"), "--in-process"], "no such file"),
        ("bench", ["--gains", binary, "--in-process"], "not a text gains file"),
        ("bench", ["--gains", KA, "--in-process", "--allow-uncertified", "--scenario", "no_such"], "no_such"),
        ("bench", ["--gains", KA, "--in-process", "--allow-uncertified", "--rate", "0"], "rate"),
        ("bench", ["--gains", KA, "--in-process", "--allow-uncertified", "--out", str(tmp / "afile")],
         "not a folder"),
        ("bench", ["--gains", KS, "--in-process"], "certif"),
        # --- the full vehicle
        ("bench", ["--vehicle", "full", "--scenario", "no_such"], "full_iso_c"),
        ("bench", ["--vehicle", "full", "--gains", str(tmp / "nothere.toml")], "no such file"),
        ("bench", ["--vehicle", "full", "--rear-gains", binary], "not a text gains file"),
        ("bench", ["--vehicle", "full", "--rate", "5"], "--rate"),
        ("bench", ["--vehicle", "full", "--duration", "-1"], "--duration"),
        ("bench", ["--vehicle", "full", "--in-process"], "not supported yet"),
        ("plant", ["run", "--vehicle", "full", "--iface", "vcan0", "--scenario", "iso_c_physical"], "full_iso_c"),
        ("plant", ["run", "--vehicle", "full", "--iface", "vcan0", "--scenario", "full_iso_c", "--rate", "1"],
         "--rate"),
        ("synth", ["design", "--corner", "XX", "-o", str(tmp / "out.toml")], "--corner"),
        ("synth", ["design", "--corner", "RL", "--vehicle", str(tmp / "nothere.toml"), "-o", str(tmp / "out.toml")],
         "nothere.toml"),
        # --- qcar-record
        ("record", ["--out", missing + ".rrd"], "--out"),
        ("record", ["--out", adir], "is a directory"),
        ("record", ["--out", "/proc/x.rrd"], "--out"),
        ("record", ["--out", str(tmp / "r.rrd"), "--duration", "-1"], "duration"),
        ("record", ["--out", str(tmp / "r.rrd"), "--zenoh-config", str(tmp / "nothere.json5")], "nothere.json5"),
        ("record", ["--out", str(tmp / "r.rrd"), "--property", "noequals"], "noequals"),
        ("record", ["--out", str(tmp / "r.rrd"), "--property", "bad key=1"], "bad key"),
        ("record", ["--out", str(tmp / "r.rrd"), "--property", "drop_untyped_nones=1"], "reserved"),
        ("record", ["--out", str(tmp / "r.rrd"), "--passive", str(tmp / "nothere.npz")], "nothere.npz"),
        ("record", ["--out", str(tmp / "r.rrd"), "--passive", binary], "not a readable .npz"),
        ("record", ["--out", str(tmp / "r.rrd"), "--passive", _npz(tmp, "no_t", accel=np.zeros(3))], "t:"),
        ("record", ["--out", str(tmp / "r.rrd"), "--passive",
                    _npz(tmp, "back", t=np.array([0.0, 2.0, 1.0]), accel=np.zeros(3))], "increasing"),
        ("record", ["--out", str(tmp / "r.rrd"), "--passive",
                    _npz(tmp, "short", t=np.arange(3.0), accel=np.zeros(2))], "accel: shape"),
        ("record", ["--out", str(tmp / "r.rrd"), "--passive",
                    _npz(tmp, "nan", t=np.arange(3.0), x1=np.array([0.0, np.nan, 0.0]))], "x1: non-finite"),
        ("record", ["--out", str(tmp / "r.rrd"), "--passive", _npz(tmp, "none", t=np.arange(3.0))], "none of"),
    ]


def _npz(tmp: Path, name: str, **arrays: np.ndarray) -> str:
    np.savez(tmp / f"{name}.npz", **arrays)  # type: ignore[arg-type]
    return str(tmp / f"{name}.npz")


N_CASES = 126


def test_the_table_is_as_long_as_it_says(tmp_path: Path) -> None:
    assert len(cases(tmp_path)) == N_CASES >= 80


def _listing(root: Path) -> list[tuple[str, int]]:
    return sorted((str(p.relative_to(root)), p.stat().st_size if p.is_file() else -1) for p in root.rglob("*"))


@pytest.mark.parametrize("k", range(N_CASES))
def test_bad_input_is_one_line_exit_2_and_nothing_written(
        k: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cli, argv, needle = cases(tmp_path)[k]
    before = _listing(tmp_path)
    try:
        code = MAINS[cli](argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code if isinstance(exc.code, int) else 1
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith(("usage:", " "))]
    assert code == 2, (cli, argv, err)
    assert len(lines) == 1 and needle in lines[0], (cli, argv, err)
    assert _listing(tmp_path) == before


#: (CLI module, argv with OUT for a path in the read-only folder, the option the line must name).
UNWRITABLE = [
    ("controller.cli", ["--interface", "virtual", "--iface", "ro", "--gains", KA, "--allow-uncertified",
                        "--duration", "0.1", "--stats-json", "OUT/stats.json"], "--stats-json"),
    ("synth.cli", ["design", "-o", "OUT/gains.toml"], "-o"),
    ("hil.cli", ["--gains", KA, "--allow-uncertified", "--in-process", "--out", "OUT/bench"], "--out"),
    ("telemetry.recorder", ["--out", "OUT/run.rrd", "--duration", "0.1"], "--out"),
]


@pytest.mark.parametrize(("module", "argv", "option"), UNWRITABLE, ids=[u[0] for u in UNWRITABLE])
def test_an_unwritable_output_folder_is_refused_before_any_work(module: str, argv: list[str], option: str,
                                                                 tmp_path: Path) -> None:
    if os.geteuid() != 0 or shutil.which("unshare") is None:  # as the netns tests: mandatory in CI
        if os.environ.get("QCAR_REQUIRE_TIER2") == "1":
            pytest.fail("a private mount namespace (unshare -m, root) is required here")
        pytest.skip("a private mount namespace needs root and unshare (an ordinary user's folders are tested "
                    "through os.access already)")
    ro = tmp_path / "ro"
    ro.mkdir()
    args = [a.replace("OUT", str(ro)) for a in argv]
    script = 'mount -t tmpfs -o ro,size=1m qcar-ro "$0" && cd "$1" && shift && exec "$@"'
    r = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", script, str(ro), os.getcwd(),
                        sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and option in lines[0], r.stderr
    assert "not writable" in lines[0] or "Read-only file system" in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert list(ro.iterdir()) == []  # the mount is gone with the namespace; nothing was written under it either
