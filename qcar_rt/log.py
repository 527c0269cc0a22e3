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


class StderrHandler(logging.Handler):
    """Writes each record to the stream of the moment (``sys.stderr`` unless given), one flushed line.

    The journald format is chosen per record (:func:`to_journal` of that stream) unless
    ``journal`` forces it, so a logger made at import time follows a redirected stderr.
    """

    def __init__(self, prog: str, stream: TextIO | None = None, journal: bool | None = None) -> None:
        super().__init__()
        self.prog = prog
        self.stream = stream
        self.journal = journal

    def emit(self, record: logging.LogRecord) -> None:
        stream = self.stream if self.stream is not None else sys.stderr
        try:
            journal = to_journal(stream) if self.journal is None else self.journal
            msg = record.getMessage()
            line = f"<{sd_priority(record.levelno)}>{msg}" if journal else f"{self.prog}: {msg}"
            stream.write(line + "\n")
            stream.flush()
        except (OSError, ValueError):  # a closed or broken stderr: nothing better to do with the line
            pass


def get_logger(prog: str, stream: TextIO | None = None, journal: bool | None = None) -> logging.Logger:
    """The logger of tool ``prog`` (``qcar.PROG``): one line per record on stderr (or ``stream``).

    ``journal`` forces the format (default: :func:`to_journal`, per record). Calling it
    again for the same ``prog`` replaces the handler.
    """
    log = logging.getLogger(f"qcar.{prog}")
    for h in list(log.handlers):
        log.removeHandler(h)
    log.addHandler(StderrHandler(prog, stream, journal))
    log.setLevel(logging.INFO)
    log.propagate = False
    return log
