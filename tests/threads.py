"""Threads and polling in tests: a blocking call on a thread, waiting for a condition."""

from __future__ import annotations

import threading
import time

HANG_GUARD_S = 10.0  # [s] only so that a broken timeout fails the test instead of hanging


def in_thread(fn) -> tuple[threading.Thread, dict]:
    """Run ``fn`` on a daemon thread; the box gets its ``result`` or ``error``."""
    box: dict = {}

    def target() -> None:
        try:
            box["result"] = fn()
        except BaseException as exc:  # handed to the test
            box["error"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, box


def wait_until(condition, timeout: float = 10.0) -> bool:
    """Poll ``condition`` every 10 ms until it holds (True) or ``timeout`` [s] passes
    (its last answer). The timeout is a hang guard, not a measurement."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return bool(condition())


def wait_for(condition, timeout: float = 10.0, what: str = "condition") -> None:
    """:func:`wait_until` that fails the test, naming ``what``, when ``condition`` does
    not come to hold."""
    if not wait_until(condition, timeout):
        raise AssertionError(f"timed out waiting for {what}")
