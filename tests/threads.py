"""Running a blocking call on a thread in tests of timeouts."""

from __future__ import annotations

import threading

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
