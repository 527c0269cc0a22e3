"""A stop flag set by SIGTERM / SIGINT, for tools whose main loop polls it (witness, observer, plant, qcar-mon)."""

from __future__ import annotations

import signal
from types import FrameType


class StopFlag:
    """``bool(flag)`` turns True once SIGTERM or SIGINT arrives (installed in the main thread)."""

    def __init__(self) -> None:
        self.set = False
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.set = True

    def __bool__(self) -> bool:
        return self.set
