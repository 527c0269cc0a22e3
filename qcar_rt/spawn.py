"""Run a helper program from a real-time process without lending it the real-time policy.

A child made with fork/exec (``subprocess``) inherits the calling thread's SCHED_FIFO
priority, so its whole start-up (an interpreter, imports) would run real time and
starve everything below it on that CPU. :func:`run_sched_other` starts the child with
``posix_spawn`` and ``POSIX_SPAWN_SETSCHEDULER``: it is SCHED_OTHER from its first
instruction.
"""

from __future__ import annotations

import os
import selectors
import signal
import time
from collections.abc import Sequence
from typing import NamedTuple


class Finished(NamedTuple):
    returncode: int
    stdout: str
    stderr: str


def run_sched_other(argv: Sequence[str], timeout: float) -> Finished:
    """Run ``argv`` (``argv[0]`` a path) as SCHED_OTHER, collect its output, wait for it.

    Raises ``TimeoutError`` (after killing it) if it runs longer than ``timeout`` s, and
    ``OSError`` if it cannot be started.
    """
    r_out, w_out = os.pipe()
    r_err, w_err = os.pipe()
    actions = [(os.POSIX_SPAWN_DUP2, w_out, 1), (os.POSIX_SPAWN_DUP2, w_err, 2),
               (os.POSIX_SPAWN_CLOSE, r_out), (os.POSIX_SPAWN_CLOSE, r_err)]
    try:
        pid = os.posix_spawn(argv[0], list(argv), dict(os.environ), file_actions=actions,
                             scheduler=(os.SCHED_OTHER, os.sched_param(0)))
    finally:
        os.close(w_out)
        os.close(w_err)
    chunks: dict[int, list[bytes]] = {r_out: [], r_err: []}
    end = time.monotonic() + timeout
    with selectors.DefaultSelector() as sel:
        for fd in chunks:
            sel.register(fd, selectors.EVENT_READ)
        try:
            while sel.get_map():
                left = end - time.monotonic()
                if left <= 0:
                    os.kill(pid, signal.SIGKILL)
                    os.waitpid(pid, 0)
                    raise TimeoutError(f"{argv[0]} ran longer than {timeout:g} s")
                for key, _ in sel.select(left):
                    data = os.read(key.fd, 65536)
                    if data:
                        chunks[key.fd].append(data)
                    else:
                        sel.unregister(key.fd)
        finally:
            os.close(r_out)
            os.close(r_err)
    _, status = os.waitpid(pid, 0)
    return Finished(os.waitstatus_to_exitcode(status), b"".join(chunks[r_out]).decode(errors="replace"),
                    b"".join(chunks[r_err]).decode(errors="replace"))
