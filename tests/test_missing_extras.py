"""A missing optional extra is one line that says what to install, exit 2, and nothing written.

Each CLI runs as a process whose interpreter cannot import the extra's packages: a
``sitecustomize`` on its path puts a finder first on ``sys.meta_path`` that refuses
them (as an install without the extra would). The CLI must name the extra to install
(``pip install 'qcar[...]'``) in a single line on stderr, exit 2 and leave its output
folder empty.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
KA = str(REPO / "qcar_model" / "data" / "paper_Ka.toml")

BLOCKER = """
import importlib.abc, os, sys

class _Missing(importlib.abc.MetaPathFinder):
    blocked = set(os.environ["QCAR_TEST_BLOCK"].split(","))

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in self.blocked:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, _Missing())
"""

#: (extra, the packages it brings, CLI module, argv with OUT for the output folder).
CASES = [
    ("synth", "cvxpy", "synth.cli", ["design", "-o", "OUT/gains.toml"]),
    ("record", "zenoh,rerun", "telemetry.recorder", ["--out", "OUT/run.rrd", "--duration", "0.1"]),
    ("telemetry", "zenoh", "controller.cli", ["--interface", "virtual", "--iface", "extras", "--gains", KA,
                                              "--allow-uncertified", "--duration", "0.2", "--telemetry",
                                              "--stats-json", "OUT/stats.json"]),
    ("mon", "rich", "monitor.cli", ["--interface", "virtual", "--iface", "extras"]),
    ("fast", "numba,llvmlite", "plant_emulator.cli", ["table", "--kernel", "compiled", "--duration", "1"]),
    ("fast", "numba,llvmlite", "plant_emulator.cli", ["offline", "--scenario", "paper_bump", "--kernel", "compiled"]),
    ("report", "matplotlib", "hil.report", ["OUT"]),
]


@pytest.mark.parametrize(("extra", "packages", "module", "argv"), CASES,
                         ids=[f"{c[2]}-{c[0]}-{c[3][0]}" for c in CASES])
def test_a_missing_extra_names_what_to_install(extra: str, packages: str, module: str, argv: list[str],
                                               tmp_path: Path) -> None:
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(BLOCKER)
    out = tmp_path / "out"
    out.mkdir()
    env = dict(os.environ, QCAR_TEST_BLOCK=packages, PYTHONPATH=os.pathsep.join([str(site), str(REPO)]))
    r = subprocess.run([sys.executable, "-m", module, *[a.replace("OUT", str(out)) for a in argv]],
                       capture_output=True, text=True, env=env, cwd=REPO, timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and f"pip install 'qcar[{extra}]'" in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert list(out.iterdir()) == []


def test_the_blocker_blocks(tmp_path: Path) -> None:
    """The harness itself: with the blocker, importing a blocked package fails; others still import."""
    (tmp_path / "sitecustomize.py").write_text(BLOCKER)
    env = dict(os.environ, QCAR_TEST_BLOCK="numba", PYTHONPATH=str(tmp_path))
    code = "import numpy\ntry:\n    import numba\nexcept ImportError:\n    print('blocked')\n"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert r.stdout.strip() == "blocked", r.stderr
