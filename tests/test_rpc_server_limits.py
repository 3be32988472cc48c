"""RpcServer's bounds on blocking calls: a per-connection cap, and a stop that does not hang."""

from __future__ import annotations

import logging
import pathlib
import subprocess
import sys
import threading

import pytest
from holding_handler import HoldingHandler
from nao_duet.robot.exceptions import ConnectionLostError, RemoteError
from nao_duet.robot.rpc_client import RpcClient
from nao_duet.robot.rpc_server import RpcServer
from threads import wait_until

REPO = pathlib.Path(__file__).resolve().parent.parent

REFUSED = (
    "T.hold: refused, already 8 blocking calls in flight on this connection"
    " (the server's max_blocking_calls); wait for one to finish"
)


@pytest.fixture
def handler():
    h = HoldingHandler()
    yield h
    h.release.set()


@pytest.fixture
def server(handler):
    srv = RpcServer(handler).start()
    yield srv
    handler.release.set()
    srv.stop()


def test_one_connection_cannot_starve_the_others(server, handler):
    with RpcClient(server.url, timeout=2.0) as greedy, RpcClient(server.url, timeout=2.0) as other:
        for _ in range(16):  # as many as the server has workers
            greedy.notify("T.hold", [])
        assert wait_until(lambda: len(handler.bad) == 8)
        assert handler.holding == 8
        assert handler.bad == [REFUSED] * 8
        assert other.call("T.quick", ["quick"]) == ["quick"]  # served, not queued behind the greedy


def test_the_excess_request_gets_an_error_naming_the_limit(server, handler):
    with RpcClient(server.url, timeout=2.0) as client:
        for _ in range(8):
            client.notify("T.hold", [])
        assert wait_until(lambda: handler.holding == 8)
        with pytest.raises(RemoteError) as info:
            client.call("T.hold", [])
        assert (info.value.type_name, info.value.message) == ("RuntimeError", REFUSED)
        handler.release.set()  # finished calls free their places
        assert wait_until(lambda: handler.holding == 0)
        assert client.call("T.quick", ["quick"]) == ["quick"]


@pytest.mark.parametrize(("workers", "cap"), [(16, 16), (16, 0), (4, 8)])
def test_the_cap_must_leave_workers_for_other_connections(handler, workers, cap):
    with pytest.raises(ValueError, match=rf"max_blocking_calls must be in 1\.\.{workers - 1}"):
        RpcServer(handler, workers=workers, max_blocking_calls=cap)


def test_stop_gives_up_on_running_blocking_calls_after_worker_timeout(handler, caplog):
    srv = RpcServer(handler).start()
    with RpcClient(srv.url, timeout=10.0) as client:
        outcome: list[Exception] = []

        def call() -> None:
            try:
                client.call("T.hold", [])
            except Exception as exc:  # the test inspects it
                outcome.append(exc)

        caller = threading.Thread(target=call)
        caller.start()
        assert wait_until(lambda: handler.holding == 1)
        with caplog.at_level(logging.WARNING, logger="nao_duet.robot.rpc_server"):
            srv.stop(worker_timeout=0.3)
        # stop returned while the call still holds (it is released only below, or after
        # 30 s): it did not wait for it, and says it gave up after the worker timeout
        assert handler.holding == 1
        assert not handler.release.is_set()
        assert "1 blocking calls still running 0.3 s after stop; not waited for" in [
            r.getMessage() for r in caplog.records
        ]
        caller.join(timeout=30.0)  # hang guard only
        assert not caller.is_alive()
    assert len(outcome) == 1 and isinstance(outcome[0], ConnectionLostError)


def test_a_blocked_call_does_not_keep_the_process_alive_after_stop():
    script = """
import threading
import time
from nao_duet.robot.rpc_client import RpcClient
from nao_duet.robot.rpc_server import RpcServer

class Handler:
    def is_blocking(self, method): return method == "T.hold"
    def handle(self, method, params, context):
        if method == "T.hold":
            threading.Event().wait(3600)
    def on_bad_input(self, peer, reason): pass

srv = RpcServer(Handler()).start()
client = RpcClient(srv.url, timeout=5.0)
client.notify("T.hold", [])
time.sleep(0.3)  # the worker is now blocked in the hour-long call
srv.stop(worker_timeout=0.1)
print("stopped", flush=True)
"""
    # The hour-long call is still blocked when the script ends: an interpreter exit that
    # joined its worker would hang until the hang guard (timeout=) fails the test.
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=60.0
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "stopped"
