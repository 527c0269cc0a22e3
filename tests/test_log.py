"""Log lines: journald priorities when stderr is the journal stream systemd gave, plain lines otherwise."""

from __future__ import annotations

import io
import logging
import os
import subprocess
import sys
from pathlib import Path

from conftest import REPO

from qcar_rt.log import get_logger, sd_priority, to_journal


def test_levels_map_to_sd_daemon_priorities() -> None:
    assert [sd_priority(lv) for lv in (logging.ERROR, logging.WARNING, logging.INFO, logging.DEBUG)] == [3, 4, 6, 7]
    assert sd_priority(logging.CRITICAL) == 2 and sd_priority(logging.WARNING + 5) == 4


def test_the_journal_is_recognised_only_by_its_device_and_inode(tmp_path: Path) -> None:
    with open(tmp_path / "stream", "w") as f, open(tmp_path / "other", "w") as g:
        st = os.fstat(f.fileno())
        env = {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
        assert to_journal(f, env) and not to_journal(g, env)
        assert not to_journal(f, {}) and not to_journal(f, {"JOURNAL_STREAM": "x:y"})
    assert not to_journal(io.StringIO(), env)  # no file descriptor


def test_a_logger_writes_prefixed_or_plain_lines() -> None:
    buf = io.StringIO()
    log = get_logger("qcar-test", buf, journal=True)
    log.warning("mode ACTIVE -> FAILSAFE: state 20 ms old")
    log.info("ready")
    log.error("loop failed")
    assert buf.getvalue().splitlines() == ["<4>mode ACTIVE -> FAILSAFE: state 20 ms old", "<6>ready", "<3>loop failed"]
    buf = io.StringIO()
    get_logger("qcar-test", buf, journal=False).warning("refused")
    assert buf.getvalue() == "qcar-test: refused\n"


def test_qcar_ctrl_under_a_journal_stream_marks_refused_input_as_a_warning(tmp_path: Path) -> None:
    err = tmp_path / "stderr"
    with open(err, "w") as f:
        st = os.fstat(f.fileno())
        env = dict(os.environ, JOURNAL_STREAM=f"{st.st_dev}:{st.st_ino}", PYTHONPATH=str(REPO))
        r = subprocess.run([sys.executable, "-m", "controller.cli", "--interface", "virtual", "--iface", "j",
                            "--gains", str(tmp_path / "missing.toml")], stderr=f, env=env, timeout=60)
    assert r.returncode == 2
    lines = err.read_text().splitlines()
    assert len(lines) == 1 and lines[0].startswith("<4>") and "missing.toml" in lines[0], lines
    # the same run with stderr elsewhere: a plain line
    r2 = subprocess.run([sys.executable, "-m", "controller.cli", "--interface", "virtual", "--iface", "j",
                         "--gains", str(tmp_path / "missing.toml")], capture_output=True, text=True, env=env,
                        timeout=60)
    assert r2.returncode == 2 and r2.stderr.startswith("qcar-ctrl: "), r2.stderr
