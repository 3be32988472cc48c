"""RpcServer's deadlines are totals and its places are shared fairly.

A message must arrive whole within ``message_timeout`` of its first byte, a response be
taken within ``send_timeout`` in all, a connection send its first message within
``first_message_timeout``; one address holds at most ``max_connections_per_address``
places, and every connection's first blocking call runs at once.
"""

from __future__ import annotations

import socket
import types

import msgpack
import pytest
from holding_handler import HoldingHandler
from nao_duet.robot import rpc_server
from nao_duet.robot.rpc_client import RpcClient
from nao_duet.robot.rpc_server import RpcServer, _Connection
from threads import wait_until


@pytest.fixture
def handler():
    h = HoldingHandler()
    yield h
    h.release.set()


def _closed(sock: socket.socket) -> bool:
    """Whether the server closed ``sock`` (read within the hang guard)."""
    sock.settimeout(5.0)
    try:
        return sock.recv(100) == b""
    except ConnectionResetError:
        return True
    finally:
        sock.close()


def test_a_message_trickled_a_byte_at_a_time_is_closed_at_its_total_deadline(handler):
    # Small items: the decoder consumes them as they come, which made the old reader
    # think no message was pending, so only the idle timeout, restarted by each byte, ran.
    srv = RpcServer(handler, message_timeout=0.5, idle_timeout=30.0).start()
    try:
        message = msgpack.packb([0, 1, "T.echo", list(range(60))])
        sock = socket.create_connection((srv.host, srv.port), timeout=5.0)
        sock.settimeout(0.1)  # one byte per 0.1 s at most: 6 s for the whole message
        sent = 0
        for byte in message:
            try:
                sock.send(bytes([byte]))
                sent += 1
                if sock.recv(100) == b"":
                    break
            except TimeoutError:
                continue
            except OSError:
                break
        sock.close()
        assert sent < len(message) // 2, f"{sent} of {len(message)} bytes taken"
        assert any("message incomplete for 0.5 s" in r for r in handler.bad), handler.bad
    finally:
        srv.stop()


class _SlowReaderSocket:
    """A socket to a client that takes 100 bytes per ``send``, each after 0.05 s, as a
    kernel does for a client reading slowly: ``sendall`` is ``send`` in a loop, each with
    its own ``SO_SNDTIMEO``. The clock is the test's, advanced by each send."""

    def __init__(self, clock: list[float]) -> None:
        self.clock = clock
        self.sends = 0

    def setsockopt(self, *args) -> None:
        pass

    def send(self, data) -> int:
        self.sends += 1
        if self.sends > 40:  # 2 s of progress: the send deadline (0.3 s) never fired
            raise RuntimeError("still sending after 40 partial sends")
        self.clock[0] += 0.05
        return min(100, len(data))

    def sendall(self, data) -> None:
        view = memoryview(data)
        while view:
            view = view[self.send(view) :]

    def shutdown(self, how) -> None:
        pass


def test_a_client_reading_slowly_is_closed_at_the_total_send_deadline(handler, monkeypatch):
    clock = [0.0]
    monkeypatch.setattr(
        rpc_server, "time", types.SimpleNamespace(monotonic=lambda: clock[0]), raising=True
    )
    srv = RpcServer(handler, send_timeout=0.3)  # not started: one response, sent here
    try:
        sock = _SlowReaderSocket(clock)
        conn = _Connection(sock, "127.0.0.1:1", address="127.0.0.1")
        assert srv._respond(conn, 7, None, "x" * 100_000) is False
        assert sock.sends <= 0.3 / 0.05 + 1  # stopped at the deadline, not at each lull
        assert any("stopped reading" in r for r in handler.bad), handler.bad
    finally:
        srv._listener.close()


def test_idle_connections_from_one_address_cannot_lock_the_others_out(handler):
    srv = RpcServer(handler, max_connections=8, max_connections_per_address=4).start()
    idle: list[socket.socket] = []
    try:
        idle += [socket.create_connection(("127.0.0.1", srv.port), timeout=5.0) for _ in range(8)]
        assert wait_until(
            lambda: sum("over 4 connections from 127.0.0.1" in r for r in handler.bad) == 4
        )
        # Another host (loopback has all of 127/8): served although 8 connections came.
        sock = socket.create_connection(
            ("127.0.0.1", srv.port), timeout=5.0, source_address=("127.0.0.2", 0)
        )
        idle.append(sock)
        sock.sendall(msgpack.packb([0, 1, "T.echo", ["in"]]))
        assert msgpack.unpackb(sock.recv(100)) == [1, 1, None, ["in"]]
    finally:
        for s in idle:
            s.close()
        srv.stop()


def test_a_connection_that_sends_no_message_is_closed_at_the_first_message_deadline(handler):
    srv = RpcServer(handler, first_message_timeout=0.3, idle_timeout=30.0).start()
    try:
        assert _closed(socket.create_connection(("127.0.0.1", srv.port), timeout=5.0))
        assert any("no complete message within 0.3 s" in r for r in handler.bad), handler.bad
    finally:
        srv.stop()


def test_a_connection_that_has_sent_a_message_keeps_its_idle_timeout(handler):
    srv = RpcServer(handler, first_message_timeout=0.2, idle_timeout=30.0).start()
    try:
        with RpcClient(srv.url, timeout=5.0) as client:
            assert client.call("T.echo", [1]) == [1]
            assert not wait_until(lambda: handler.bad, timeout=0.6)  # past the first deadline
            assert client.call("T.echo", [2]) == [2]
    finally:
        srv.stop()


def test_two_clients_filling_the_workers_leave_a_third_served_at_once(handler):
    srv = RpcServer(handler, workers=16, max_blocking_calls=8).start()
    try:
        with (
            RpcClient(srv.url, timeout=2.0) as first,
            RpcClient(srv.url, timeout=2.0) as second,
            RpcClient(srv.url, timeout=2.0) as third,
        ):
            for client in (first, second):
                for _ in range(8):
                    client.notify("T.hold", [])
            assert wait_until(lambda: handler.holding == 16)
            assert third.call("T.quick", ["now"]) == ["now"]  # not queued behind 16 motions
            third.notify("T.hold", [])
            assert wait_until(lambda: handler.holding == 17)
    finally:
        handler.release.set()
        srv.stop()


def test_deadlines_must_be_positive_and_finite(handler):
    for name in ("first_message_timeout", "message_timeout", "send_timeout", "idle_timeout"):
        with pytest.raises(ValueError, match=rf"{name} must be in \(0, 1e9\) s"):
            RpcServer(handler, **{name: float("inf")})
