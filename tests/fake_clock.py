"""A fake monotonic clock for tests of code that takes ``clock`` and ``sleep``."""

from __future__ import annotations


class FakeClock:
    """A clock that only moves when slept on (or pushed by the test: ``clock.now += s``).

    Args:
        start: the time it starts at [s].

    Attributes:
        now: the current time [s].
        sleeps: every duration slept [s], in order.
    """

    def __init__(self, start: float = 100.0) -> None:
        self.now = start
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, duration: float) -> None:
        self.sleeps.append(duration)
        self.now += duration
