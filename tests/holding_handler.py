"""An RpcServer handler for tests of the server's bounds: ``T.hold`` blocks until
``release`` is set (30 s at most) and answers ``"held"``; every other method answers its
params. ``T.hold`` and ``T.quick`` count as blocking calls (they run on worker threads)."""

from __future__ import annotations

import threading


class HoldingHandler:
    def __init__(self) -> None:
        self.release = threading.Event()
        self.holding = 0
        self.lock = threading.Lock()
        self.bad: list[str] = []

    def is_blocking(self, method: str) -> bool:
        return method in ("T.hold", "T.quick")

    def handle(self, method, params, context):
        if method == "T.hold":
            with self.lock:
                self.holding += 1
            self.release.wait(30.0)
            with self.lock:
                self.holding -= 1
            return "held"
        return params

    def on_bad_input(self, peer, reason):
        self.bad.append(reason)
