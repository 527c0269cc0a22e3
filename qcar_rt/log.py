"""Log lines for the command-line tools: ``logging`` to stderr, with journald priorities under systemd.

Under systemd, stderr is a stream to journald and ``$JOURNAL_STREAM`` names it
(``device:inode``). A line that begins ``<N>`` is then stored with syslog priority N
(sd-daemon(3)), so ``journalctl -p warning`` finds a FAILSAFE transition. Elsewhere
(a terminal, a test, a pipe) lines are plain ``prog: message``.

Levels, as the tools use them:

* ERROR (``<3>``): the process cannot go on or a loop failed (exit 1 follows);
* WARNING (``<4>``): FAILSAFE, DEGRADED, refused input, uncertified gains, a
  real-time setting that failed;
* INFO (``<6>``): start-up, ready, stop, recoveries, figures.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import TextIO

#: syslog priorities of the logging levels (sd-daemon(3) prefixes).
SD_PRIORITY = {logging.CRITICAL: 2, logging.ERROR: 3, logging.WARNING: 4, logging.INFO: 6, logging.DEBUG: 7}


def sd_priority(level: int) -> int:
    """The syslog priority of a logging level (levels between the named ones round down in severity)."""
    for lv in (logging.CRITICAL, logging.ERROR, logging.WARNING, logging.INFO):
        if level >= lv:
            return SD_PRIORITY[lv]
    return SD_PRIORITY[logging.DEBUG]


def to_journal(stream: TextIO, env: dict[str, str] | None = None) -> bool:
    """Whether ``stream`` is the journald stream systemd gave this process (``$JOURNAL_STREAM`` matches it)."""
    value = (os.environ if env is None else env).get("JOURNAL_STREAM", "")
    dev, _, ino = value.partition(":")
    if not (dev.isdigit() and ino.isdigit()):
        return False
    try:
        st = os.fstat(stream.fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return st.st_dev == int(dev) and st.st_ino == int(ino)


class JournalFormatter(logging.Formatter):
    """``<N>message``: journald reads the priority and adds the unit and process name itself."""

    def format(self, record: logging.LogRecord) -> str:
        return f"<{sd_priority(record.levelno)}>{record.getMessage()}"


class PlainFormatter(logging.Formatter):
    def __init__(self, prog: str) -> None:
        super().__init__()
        self.prog = prog

    def format(self, record: logging.LogRecord) -> str:
        return f"{self.prog}: {record.getMessage()}"


def get_logger(prog: str, stream: TextIO | None = None, journal: bool | None = None) -> logging.Logger:
    """The logger of tool ``prog``, writing to ``stream`` (default stderr) one line per record, flushed.

    ``journal`` forces the format (default: :func:`to_journal`). Calling it again for
    the same ``prog`` replaces the handler (tests call ``main()`` many times).
    """
    stream = sys.stderr if stream is None else stream
    log = logging.getLogger(f"qcar.{prog}")
    for h in list(log.handlers):
        log.removeHandler(h)
    handler = logging.StreamHandler(stream)
    use_journal = to_journal(stream) if journal is None else journal
    handler.setFormatter(JournalFormatter() if use_journal else PlainFormatter(prog))
    log.addHandler(handler)
    log.setLevel(logging.INFO)
    log.propagate = False
    return log
