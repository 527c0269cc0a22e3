"""A gains file is trusted only once checked: qcar-ctrl re-runs the certificate's LMIs at start-up.

The content hash is a plain sha256 that anyone can recompute, so every tampered file
below carries a valid hash: only the LMIs can tell.
"""

from __future__ import annotations

import copy
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import can
import pytest

from can_db import Corner, Kind, decode
from controller.cli import main as ctrl_main
from qcar_model.gainsfile import load_gains, write_gains
from synth.verify import certificate_problem

KA = "qcar_model/data/paper_Ka.toml"


def _doc(path: Path) -> dict[str, Any]:
    return tomllib.loads(path.read_text())


def _tampered(theorem2_gains: Path, tmp: Path, how: str) -> Path:
    doc = copy.deepcopy(_doc(theorem2_gains))
    if how == "P":
        doc["certificate"]["P"][0][0] *= 1.5
    elif how == "tripled":
        doc["gains"] = [[3.0 * k for k in row] for row in doc["gains"]]
    elif how == "rows":
        doc["gains"][2] = [0.5 * k for k in doc["gains"][2]]
    elif how == "no-certificate":
        del doc["certificate"]
    out = tmp / f"{how}.toml"
    write_gains(out, doc)  # recomputes the content hash: the file loads
    assert load_gains(out).hash_ok
    return out


def test_designed_gains_pass_the_check_and_the_paper_gains_have_nothing_to_check(theorem2_gains: Path) -> None:
    assert certificate_problem(load_gains(theorem2_gains)) is None
    assert certificate_problem(load_gains(KA)) is None  # not certified, no certificate: nothing claimed


@pytest.mark.parametrize(("how", "says"), [
    ("P", "LMI"), ("tripled", "LMI"), ("rows", "LMI"),
    ("no-certificate", "design.certified = true but no [certificate] table")])
def test_qcar_ctrl_refuses_a_tampered_file_whose_hash_was_recomputed(
        how: str, says: str, theorem2_gains: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = _tampered(theorem2_gains, tmp_path, how)
    problem = certificate_problem(load_gains(bad))
    assert problem is not None and says in problem
    assert ctrl_main(["--interface", "virtual", "--iface", f"trust-{how}", "--gains", str(bad),
                      "--duration", "0.1"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if "certificate does not hold" in ln]
    assert len(err) == 1 and str(bad) in err[0] and says in err[0], err


def test_synth_verify_fails_a_file_marked_certified_without_a_certificate(theorem2_gains: Path, tmp_path: Path) -> None:
    bad = _tampered(theorem2_gains, tmp_path, "no-certificate")
    r = subprocess.run([sys.executable, "-m", "synth.cli", "verify", str(bad)], capture_output=True, text=True)
    assert r.returncode == 1 and "no [certificate] table" in r.stderr, r.stderr


def _ctrl_info(gains: str, channel: str, *extra: str) -> list[Any]:
    peer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    try:
        assert ctrl_main(["--interface", "virtual", "--iface", channel, "--gains", gains, "--duration", "1.2",
                          "--rate", "100", *extra]) == 0
        infos = []
        while (m := peer.recv(timeout=0.1)) is not None:
            if m.arbitration_id == Kind.CTRL_INFO.frame_id(Corner.FL):
                infos.append(decode(m.arbitration_id, bytes(m.data))[2])
        return infos
    finally:
        peer.shutdown()


def test_uncertified_gains_run_only_when_allowed_and_say_so_on_the_bus(
        theorem2_gains: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert ctrl_main(["--interface", "virtual", "--iface", "trust-ka", "--gains", KA, "--duration", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not certified" in err[0] and "--allow-uncertified" in err[0], err
    infos = _ctrl_info(KA, "trust-ka2", "--allow-uncertified")
    assert infos and all(not i.certified for i in infos)
    assert "WARNING" in capsys.readouterr().err
    infos = _ctrl_info(str(theorem2_gains), "trust-rel")
    assert infos and all(i.certified for i in infos)
    assert "certificate re-checked: every LMI holds" in capsys.readouterr().err
