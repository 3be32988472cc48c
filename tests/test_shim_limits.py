"""The shim's input limits: the token file, motion times and speed fractions, the message
size, the names per call (issue 16, findings 7-8 as they reach the shim).

The shim runs in this process on a real socket, its NAOqi calls going to a simulated NAO
whose own record says what was forwarded.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import msgpack
import pytest
from nao_duet.robot import naoqi_api
from nao_duet.robot.mock import simulator
from nao_duet.robot.session import Session
from nao_duet.robot.shim import SHIM_PROGRAM
from nao_duet.robot.shim import nao_duet_shim as shim
from nao_duet.robot.shim.harness import shim_url
from nao_duet.robot.shim.nao_duet_shim import arguments, cli

from tests.conftest import REPO

pytestmark = pytest.mark.integration


def connect(running, timeout: float = 10.0) -> Session:
    return Session(timeout=timeout).connect(shim_url(running))


def forwarded(sim, method: str) -> list[list]:
    log = sim.call("MockRobot.getCommandLog", [0])
    return [e["params"] for e in log if e["peer"] == "shim" and e["method"] == method]


def raw_call(running, method: str, params: list, msgid: int = 7) -> list:
    """``[error, result]`` of one request sent as raw bytes: a direct client, past the
    checks ``Session`` makes before it sends."""
    with socket.create_connection(running.address, timeout=10.0) as sock:
        sock.settimeout(10.0)
        sock.sendall(msgpack.packb([0, msgid, method, params], use_bin_type=True))
        (reply,) = _replies(sock, 1)
    assert reply[:2] == [1, msgid]
    return reply[2:]


def _replies(sock: socket.socket, count: int) -> list:
    """The next ``count`` messages from ``sock`` (fewer if it closes)."""
    unpacker = msgpack.Unpacker(raw=False)
    out = []
    while len(out) < count:
        data = sock.recv(65536)
        if not data:
            break
        unpacker.feed(data)
        out.extend(unpacker)
    return out


# ------------------------------------------------------------------------- 1. token file


@pytest.mark.parametrize(
    "content, fragment",
    [
        (b"a" * 5000, "over 4096 bytes"),
        (b"abc\ndef\n", "one line of printable text"),
        (b"abc\x00def", "one line of printable text"),
        (b"abc\x1b[2Jdef", "one line of printable text"),
        (b"\xff\xfe token", "not UTF-8"),
    ],
    ids=["too-large", "two-lines", "nul", "escape", "not-utf8"],
)
def test_a_token_file_that_is_not_one_short_printable_line_is_refused(tmp_path, content, fragment):
    path = tmp_path / "token"
    path.write_bytes(content)
    path.chmod(0o600)
    with pytest.raises(shim.ShimError, match=fragment) as info:
        shim.read_token(str(path))
    assert "\n" not in info.value.message and str(path) in info.value.message


def test_the_token_file_read_is_capped(tmp_path):
    # Before: f.read() of /dev/zero grew the process to 6.9 GB.
    with pytest.raises(shim.ShimError, match="over 4096 bytes"):
        shim.read_token("/dev/zero")
    path = tmp_path / "token"
    path.write_bytes(b"  0123abcd \xc3\xa9\n")
    path.chmod(0o600)
    assert shim.read_token(str(path)) == "0123abcd \xe9".encode()
    exactly = tmp_path / "exactly"
    exactly.write_bytes(b"t" * cli.MAX_TOKEN_BYTES)
    exactly.chmod(0o600)
    assert shim.read_token(str(exactly)) == b"t" * 4096


def test_the_shim_and_the_client_read_token_files_alike():
    from nao_duet.launch.robot_link import MAX_TOKEN_BYTES

    assert cli.MAX_TOKEN_BYTES == MAX_TOKEN_BYTES


def test_the_program_exits_2_with_one_line_on_a_huge_token_file():
    out = subprocess.run(
        [sys.executable, str(SHIM_PROGRAM), "--listen", "127.0.0.1:0"]
        + ["--token-file", "/dev/zero", "--connect-timeout", "2"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2, out.stderr
    assert "over 4096 bytes" in out.stderr and "Traceback" not in out.stderr


# ------------------------------------------------------- 2. motion times and speed fractions


def test_the_shims_longest_motion_is_the_packages():
    assert arguments.MAX_MOTION_DURATION == naoqi_api.MAX_MOTION_DURATION


@pytest.mark.parametrize(
    "method, params",
    [
        ("ALMotion.angleInterpolation", ["HeadYaw", [0.1], [1e308], True]),
        ("ALMotion.angleInterpolation", ["HeadYaw", [0.1, 0.2], [1.0, 3600.5], True]),
        ("ALMotion.angleInterpolation", [["HeadYaw", "HeadPitch"], [[0.1], [0.1]], [4e3], True]),
        ("ALMotion.stiffnessInterpolation", ["HeadYaw", 1.0, 1e308]),
        ("ALMotion.stiffnessInterpolation", [["HeadYaw", "HeadPitch"], 1.0, 3601.0]),
    ],
    ids=["1e308", "last-keyframe-3600.5", "shared-times-4000", "stiffness-1e308", "stiffness-3601"],
)
def test_motion_times_over_an_hour_are_refused_before_naoqi(sim, start_shim, method, params):
    # Before: forwarded; the simulated NAO refused stiffnessInterpolation(…, 1e308) after
    # the fact and the shim answered InternalError.
    running = start_shim()
    with connect(running) as session:
        session.call("ALMotion.wakeUp")
    error, result = raw_call(running, method, params)
    assert error[0] == "ArgumentError" and result is None
    assert "longest motion is 3600 s" in error[1]
    assert forwarded(sim, method) == []
    assert sim.call("MockRobot.getViolations", [0]) == []


def test_keyframe_times_of_up_to_an_hour_are_accepted():
    values, times = arguments._keyframes(1, [0.1, 0.2], [1.0, 3600.0], "angles")
    assert times == [[1.0, 3600.0]]
    with pytest.raises(shim.ShimError, match="3600.001 s; the longest motion is 3600 s"):
        arguments._keyframes(1, [0.1, 0.2], [1.0, 3600.001], "angles")


@pytest.mark.parametrize(
    "method, params",
    [
        ("ALMotion.angleInterpolationWithSpeed", ["HeadYaw", 1.0, 1e-300]),
        ("ALMotion.angleInterpolationWithSpeed", [["HeadYaw", "HeadPitch"], [2.0, 0.3], 5e-5]),
        ("ALRobotPosture.goToPosture", ["Crouch", 1e-300]),
    ],
    ids=["with-speed-1e-300", "with-speed-5e-5", "posture-1e-300"],
)
def test_a_speed_fraction_that_makes_a_move_last_over_an_hour_is_refused(
    sim, start_shim, method, params
):
    # Before: forwarded; NAOqi would move for ages (the simulated NAO refused it with
    # "the motion would last 1.2e+299 s").
    running = start_shim()
    with connect(running) as session:
        session.call("ALMotion.wakeUp")
        error, result = raw_call(running, method, params)
        assert error[0] == "ArgumentError" and result is None
        assert "the longest motion is 3600 s" in error[1]
        # The refused targets are no reference: a small step from here is still allowed.
        session.call("ALMotion.setAngles", "HeadYaw", 0.0, 0.1)
    assert forwarded(sim, method) == []


def test_a_slow_move_that_ends_within_the_hour_is_forwarded(sim, start_shim):
    running = start_shim()
    with connect(running) as session:
        session.call("ALMotion.wakeUp")
        here = session.call("ALMotion.getAngles", "HeadYaw", True)[0]
        # 1e-6 of max speed could take ~250,000 s over HeadYaw's range; 0 rad takes 0 s.
        session.call("ALMotion.angleInterpolationWithSpeed", "HeadYaw", here, 1e-6)
    assert len(forwarded(sim, "ALMotion.angleInterpolationWithSpeed")) == 1


# -------------------------------------------------------------------- 3. the message size


def _trickle(sock: socket.socket, data: bytes, piece: int = 512) -> None:
    """Send ``data`` a piece at a time, so the shim decodes each before the next."""
    for k in range(0, len(data), piece):
        sock.sendall(data[k : k + piece])
        time.sleep(0.01)


def test_a_message_of_many_small_items_is_held_to_the_size_limit(sim, start_shim):
    # Before: msgpack's buffer dropped each decoded 1-byte item, never filled up, and the
    # 6 KB request trickled in was served (ArgumentError: 3000 names in one call).
    running = start_shim("--max-message-bytes", "4096")
    big = msgpack.packb([0, 77, "ALMotion.getAngles", [[0] * 3000, [0] * 3000]], use_bin_type=True)
    with socket.create_connection(running.address, timeout=10.0) as sock:
        sock.settimeout(10.0)
        try:
            _trickle(sock, big)
        except OSError:
            pass  # closed by the shim once past the limit
        (reply,) = _replies(sock, 1)
    assert reply[:2] == [1, 77]
    assert reply[2][0] == "MessageTooLarge" and "4096" in reply[2][1]
    assert forwarded(sim, "ALMotion.getAngles") == []


def test_a_trickled_message_under_the_limit_is_served(sim, start_shim):
    running = start_shim("--max-message-bytes", "4096")
    names = ["HeadYaw"] * 60  # 60 × 8 bytes: about 500 bytes of many items
    stream = b"".join(
        msgpack.packb([0, k, "ALMotion.getAngles", [names, True]], use_bin_type=True)
        for k in range(10)
    )
    assert len(stream) > 4096  # the count starts again after each complete message
    with socket.create_connection(running.address, timeout=10.0) as sock:
        sock.settimeout(10.0)
        _trickle(sock, stream, piece=64)
        replies = _replies(sock, 10)
    assert [r[:3] for r in replies] == [[1, k, None] for k in range(10)]
    assert all(len(r[3]) == 60 for r in replies)


# ------------------------------------------------------------------ 5. the names per call


def test_the_shims_name_cap_fits_the_simulated_naos_and_both_are_documented():
    assert arguments.MAX_NAMES == 64 and simulator.MAX_NAMES_PER_CALL == 256
    # Each name is expanded once: the shim asks NAOqi for at most the 26 distinct joints.
    assert arguments.MAX_NAMES <= simulator.MAX_NAMES_PER_CALL
    shim_page = (REPO / "docs" / "shim.md").read_text()
    limits_page = (REPO / "docs" / "simulated-nao-limits.md").read_text()
    for page in (shim_page, limits_page):
        assert "At most 64 names per call" in page or "64 names" in page
        assert "256" in page
