"""Errors a loop counts and runs on, with the first one's reason kept, so an operator learns why, once."""

from __future__ import annotations


class ErrorTally:
    """:attr:`count` of the errors noted and :attr:`first`, the first one's reason (``where: Type: message``)."""

    __slots__ = ("count", "first")

    def __init__(self) -> None:
        self.count = 0
        self.first: str | None = None

    def note(self, exc: BaseException, where: str = "") -> str | None:
        """Count ``exc``; the reason to say if it is the first (None for every later one)."""
        self.count += 1
        if self.first is not None:
            return None
        self.first = f"{where}{type(exc).__name__}: {exc}"
        return self.first
