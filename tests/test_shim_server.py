"""The on-robot shim on a real loopback socket, its NAOqi calls going to a simulated NAO.

The shim runs in this process (``nao_duet.robot.shim.harness.start_shim_in_thread``); the
simulated NAO keeps its own record of every call the shim forwarded (peer ``"shim"``)
and of every limit violation, which is what these tests check against.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import msgpack
import numpy as np
import pytest
from nao_duet.robot.exceptions import ConnectionLostError, RemoteError, RobotConnectionError
from nao_duet.robot.joints import NAO_V6
from nao_duet.robot.session import Session
from nao_duet.robot.shim.harness import shim_url
from threads import wait_for

pytestmark = pytest.mark.integration


def connect(shim, timeout: float = 5.0) -> Session:
    return Session(timeout=timeout).connect(shim_url(shim))


def forwarded(sim, method: str) -> list[list]:
    """Params of every ``method`` call the shim forwarded to the simulator."""
    log = sim.call("MockRobot.getCommandLog", [0])
    return [e["params"] for e in log if e["peer"] == "shim" and e["method"] == method]


def violations(sim) -> list[dict]:
    return sim.call("MockRobot.getViolations", [0])


def raw_socket(shim) -> socket.socket:
    sock = socket.create_connection(shim.address, timeout=5.0)
    sock.settimeout(5.0)
    return sock


def read_message(sock: socket.socket):
    unpacker = msgpack.Unpacker(raw=False)
    while True:
        data = sock.recv(65536)
        if not data:
            return None
        unpacker.feed(data)
        for obj in unpacker:
            return obj


def closed_by_peer(sock: socket.socket) -> bool:
    try:
        while True:
            data = sock.recv(65536)
            if not data:
                return True
    except ConnectionResetError:
        return True


# ----------------------------------------------------------------------------- forwarding


def ready(motion, seconds: float = 0.6) -> None:
    """Wake the robot and let the velocity allowance grow: the first command is checked
    from the measured angles, so a far target right after it would be cut short."""
    motion.wakeUp()
    motion.changeAngles("Head", [0.0, 0.0], 0.1)  # the reference: where the head is
    time.sleep(seconds)


def test_angles_set_through_the_shim_arrive_and_sensor_reads_come_back(sim, start_shim):
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        ready(motion)
        motion.setAngles(["HeadYaw", "LShoulderPitch"], [0.1, 1.0], 0.5)
        shoulder = NAO_V6.index("LShoulderPitch")
        # Both joints must have arrived: a joint still moving reads differently on two calls.
        wait_for(
            lambda: (
                abs(sim.snapshot()["sensed"][0] - 0.1) < 1e-3
                and abs(sim.snapshot()["sensed"][shoulder] - 1.0) < 1e-3
            ),
            what="HeadYaw at 0.1 and LShoulderPitch at 1.0",
        )
        through_shim = motion.getAngles(["HeadYaw", "LShoulderPitch"], True)
        direct = sim.call("ALMotion.getAngles", [["HeadYaw", "LShoulderPitch"], True])
        key = "Device/SubDeviceList/HeadYaw/Position/Sensor/Value"
        memory = session.service("ALMemory").getData(key)
    assert through_shim == pytest.approx(direct, abs=1e-3)
    assert through_shim == pytest.approx([0.1, 1.0], abs=1e-3)
    assert memory == pytest.approx(0.1, abs=1e-3)
    assert forwarded(sim, "ALMotion.setAngles")[-1] == [
        ["HeadYaw", "LShoulderPitch"],
        [0.1, 1.0],
        0.5,
    ]
    assert violations(sim) == []


def test_notifications_are_executed_without_an_answer(sim, start_shim):
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        motion.setAngles("HeadYaw", 0.05, 0.3, _notify=True)
        wait_for(lambda: forwarded(sim, "ALMotion.setAngles"), what="the notification")
    assert forwarded(sim, "ALMotion.setAngles") == [[["HeadYaw"], [0.05], 0.3]]


def test_a_blocking_call_does_not_block_its_connection(sim, start_shim):
    shim = start_shim()
    with connect(shim, timeout=30.0) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        posture = session.service("ALRobotPosture")
        done = threading.Event()

        def slow_posture():
            posture.goToPosture("StandZero", 0.05)
            done.set()

        mover = threading.Thread(target=slow_posture)
        mover.start()
        wait_for(lambda: forwarded(sim, "ALRobotPosture.goToPosture"), what="goToPosture")
        angles = motion.getAngles("Body", True)  # answered while goToPosture still runs
        still_moving = not done.is_set()
        mover.join(30.0)
    assert len(angles) == 26
    assert still_moving
    assert done.is_set()


# ------------------------------------------------------------------------------ lock-down


@pytest.mark.parametrize(
    "method",
    [
        "MockRobot.reset",  # exists on the simulator behind, but is not allowlisted
        "ALMotion.__init__",
        "ALMotion.setAngles.__class__",
        "ALBehaviorManager.runBehavior",
        "ALMotion.moveTo",
        "handlers",
        "",
    ],
)
def test_only_allowlisted_methods_are_served(sim, start_shim, method):
    shim = start_shim()
    with connect(shim) as session:
        with pytest.raises(RemoteError) as info:
            session.call(method)
        assert info.value.type_name in ("NoSuchMethod", "InvalidRequest")
        assert session.call("ALMotion.robotIsWakeUp") is False  # still serving
    reached = {e["method"] for e in sim.call("MockRobot.getCommandLog", [0]) if e["peer"] == "shim"}
    assert reached == {"ALMotion.robotIsWakeUp"}


def test_listen_binds_only_the_configured_address(start_shim):
    shim = start_shim("--listen", "127.0.0.1:0")
    port = shim.address[1]
    socket.create_connection(("127.0.0.1", port), timeout=2.0).close()
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.2", port), timeout=2.0)


@pytest.fixture
def token_file(tmp_path):
    path = tmp_path / "token"
    path.write_text("s3cret-token\n")
    path.chmod(0o600)
    return path


def test_with_a_token_file_nothing_is_served_before_the_token(sim, start_shim, token_file):
    shim = start_shim("--token-file", str(token_file))
    with connect(shim) as session:
        with pytest.raises(RemoteError) as info:
            session.call("ALMotion.getAngles", "Body", True)
        assert info.value.type_name == "AuthenticationRequired"
        with pytest.raises(RobotConnectionError):
            session.call("ALMotion.getAngles", "Body", True)
    with connect(shim) as session:
        with pytest.raises(RemoteError) as info:
            session.call("Shim.authenticate", "wrong")
        assert info.value.type_name == "AuthenticationFailed"
        with pytest.raises(ConnectionLostError):
            session.call("ALMotion.robotIsWakeUp")
    with connect(shim) as session:
        assert session.call("Shim.authenticate", "s3cret-token") is True
        assert len(session.call("ALMotion.getAngles", "Body", True)) == 26
    assert len(forwarded(sim, "ALMotion.getAngles")) == 1


def test_a_client_that_never_presents_its_token_is_closed(start_shim, token_file):
    shim = start_shim("--token-file", str(token_file), "--auth-timeout", "0.3")
    sock = raw_socket(shim)
    try:
        assert closed_by_peer(sock)
    finally:
        sock.close()


def test_an_oversized_message_is_answered_and_only_its_connection_closed(sim, start_shim):
    shim = start_shim("--max-message-bytes", "4096")
    with connect(shim) as bystander:
        bystander.call("ALMotion.wakeUp")
        sock = raw_socket(shim)
        try:
            big = msgpack.packb([0, 77, "ALMemory.getData", ["x" * 10_000]], use_bin_type=True)
            sock.sendall(big)
            reply = read_message(sock)
            assert reply[:2] == [1, 77]
            assert reply[2][0] == "MessageTooLarge"
            assert "4096" in reply[2][1]
            assert closed_by_peer(sock)
        finally:
            sock.close()
        assert bystander.call("ALMotion.robotIsWakeUp") is True
    assert forwarded(sim, "ALMemory.getData") == []


@pytest.mark.parametrize(
    "garbage",
    [b"\xc1", b"\x94\x00\x01\xa3ALM\xc1", b"\x94\x00\x01\xa2\xff\xfe\x90"],
    ids=["never-used-byte", "bad-byte-inside-a-request", "invalid-utf8-method"],
)
def test_undecodable_bytes_close_only_that_connection(start_shim, garbage):
    shim = start_shim()
    with connect(shim) as bystander:
        sock = raw_socket(shim)
        try:
            sock.sendall(garbage)
            assert closed_by_peer(sock)
        finally:
            sock.close()
        assert bystander.call("ALMotion.robotIsWakeUp") is False


@pytest.mark.parametrize(
    "message, reason",
    [
        ([0, 5, 42, []], "method"),
        ([0, 5, "ALMotion.getAngles", "Body"], "params"),
        ([0, 5, "ALMotion.getAngles"], "request"),
        ([3, 5, "x", []], "request"),
        ([0, 5, "ALMotion." + "x" * 600, []], "method"),  # past the name length limit
    ],
)
def test_an_invalid_request_with_a_msgid_gets_an_error_and_the_connection_goes_on(
    start_shim, message, reason
):
    shim = start_shim()
    sock = raw_socket(shim)
    try:
        sock.sendall(msgpack.packb(message, use_bin_type=True))
        if message[0] == 3:  # not a request type: nothing to answer, connection closed
            assert closed_by_peer(sock)
            return
        reply = read_message(sock)
        assert reply[:2] == [1, 5] and reply[2][0] == "InvalidRequest"
        assert reason in reply[2][1]
        sock.sendall(msgpack.packb([0, 6, "ALMotion.robotIsWakeUp", []], use_bin_type=True))
        assert read_message(sock) == [1, 6, None, False]
    finally:
        sock.close()


@pytest.mark.parametrize(
    "method, params",
    [
        ("ALMotion.angleInterpolation", [[], [], [], True]),
        ("ALMotion.stiffnessInterpolation", [[], [], []]),
        ("ALMotion.setAngles", [[], [], 0.5]),
    ],
)
def test_a_command_naming_no_joint_is_an_argument_error(sim, start_shim, method, params):
    shim = start_shim()
    with connect(shim) as session:
        with pytest.raises(RemoteError) as info:
            session.call(method, *params)
        assert info.value.type_name == "ArgumentError"
        assert "no joint named" in info.value.message
        assert session.call("ALMotion.robotIsWakeUp") is False  # still serving
    assert forwarded(sim, method) == []


@pytest.mark.parametrize(
    "params, fragment",
    [
        ([["HeadYaw"], [0.1]], "takes 3 arguments"),
        (["HeadYaw", "0.1", 0.5], "must be a number"),
        ([["HeadYaw", "HeadPitch"], [0.1], 0.5], "1 angles for 2 joints"),
        ([["Nose"], [0.1], 0.5], "unknown NAO joint"),
        ([["HeadYaw", "Head"], [0.1, 0.1, 0.1], 0.5], "named twice"),
        ([["HeadYaw"], [0.1], 0.0], "fractionMaxSpeed"),
        ([["HeadYaw"], [0.1], float("nan")], "fractionMaxSpeed"),
        ([[7], [0.1], 0.5], "must be a string"),
    ],
)
def test_bad_arguments_are_answered_with_a_clear_error_and_never_forwarded(
    sim, start_shim, params, fragment
):
    shim = start_shim()
    with connect(shim) as session:
        with pytest.raises(RemoteError) as info:
            session.call("ALMotion.setAngles", *params)
        assert fragment in info.value.message
    assert forwarded(sim, "ALMotion.setAngles") == []


def test_a_naoqi_call_that_hangs_times_out_and_the_shim_keeps_serving(sim, start_shim):
    shim = start_shim("--call-timeout", "0.2")
    sim.call(
        "MockRobot.injectFault", ["latency", {"seconds": 3.0, "methods": ["ALMemory.getData"]}]
    )
    with connect(shim) as session:
        with pytest.raises(RemoteError) as info:
            session.call("ALMemory.getData", "robotHasFallen")
        assert info.value.type_name == "TimeoutError"
        assert "0.200 s" in info.value.message
        assert session.call("ALMotion.robotIsWakeUp") is False


def test_a_client_silent_past_the_idle_timeout_is_closed(start_shim):
    shim = start_shim("--idle-timeout", "0.3")
    sock = raw_socket(shim)
    try:
        assert closed_by_peer(sock)
    finally:
        sock.close()


def test_a_client_that_stops_reading_is_closed_after_the_send_timeout(start_shim):
    shim = start_shim("--send-timeout", "0.3")
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # fills after a few replies
    sock.connect(shim.address)
    try:
        requests = [[0, k, "ALMotion.getSummary", []] for k in range(3000)]
        sock.sendall(b"".join(msgpack.packb(r) for r in requests))  # and never read
        wait_for(lambda: not shim.gateway._clients, what="the shim to drop the client")
        with connect(shim) as bystander:
            assert bystander.call("ALMotion.robotIsWakeUp") is False
    finally:
        sock.close()


def test_a_message_left_incomplete_is_closed_after_the_message_timeout(start_shim):
    shim = start_shim("--message-timeout", "0.3")
    sock = raw_socket(shim)
    try:
        sock.sendall(msgpack.packb([0, 1, "ALMotion.robotIsWakeUp", []])[:5])
        assert closed_by_peer(sock)
    finally:
        sock.close()


# ----------------------------------------------------------------------------- safety net


def test_out_of_range_targets_are_clamped_and_counted(sim, start_shim):
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        ready(motion)
        motion.setAngles(["HeadYaw", "LElbowRoll"], [5.0, 1.0], 0.2)
        status = session.call("Shim.getStatus")
    sent = forwarded(sim, "ALMotion.setAngles")[-1]
    assert sent[1][0] == NAO_V6.joint("HeadYaw").upper
    assert sent[1][1] == NAO_V6.joint("LElbowRoll").upper
    assert status["clamps"]["HeadYaw"]["position"] == 1
    assert status["clamps"]["LElbowRoll"]["position"] == 1
    assert violations(sim) == []


def test_under_the_refuse_policy_an_unsafe_command_is_refused_and_not_forwarded(sim, start_shim):
    shim = start_shim("--policy", "refuse")
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        with pytest.raises(RemoteError) as info:
            motion.setAngles(["HeadYaw", "HeadPitch"], [5.0, 0.0], 0.2)
        assert info.value.type_name == "SafetyRefused"
        assert "HeadYaw" in info.value.message and "2.0857" in info.value.message
        motion.setAngles(["HeadYaw", "HeadPitch"], [0.01, 0.0], 0.2)
        assert session.call("Shim.getStatus")["refusals"] == 1
    assert forwarded(sim, "ALMotion.setAngles") == [[["HeadYaw", "HeadPitch"], [0.01, 0.0], 0.2]]


def test_non_finite_targets_hold_the_last_command(sim, start_shim):
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        motion.setAngles("HeadYaw", 0.02, 0.2)
        motion.setAngles(["HeadYaw", "HeadPitch"], [math.nan, math.inf], 0.2)
        status = session.call("Shim.getStatus")
    last = forwarded(sim, "ALMotion.setAngles")[-1]
    assert last[1][0] == 0.02
    assert math.isfinite(last[1][1])
    assert status["clamps"]["HeadYaw"]["non-finite"] == 1
    assert status["clamps"]["HeadPitch"]["non-finite"] == 1
    assert violations(sim) == []


def _box_in_head_table(start, end) -> bool:
    """Every point of the box two head joints pass moving each at its own speed."""
    yaws = np.linspace(min(start[0], end[0]), max(start[0], end[0]), 2001)
    lo, hi = NAO_V6.coupled[0].bounds(yaws)
    low, high = min(start[1], end[1]), max(start[1], end[1])
    return bool(np.all(lo - 1e-9 <= low) and np.all(high <= hi + 1e-9))


def test_the_coupled_head_table_limits_pitch_at_the_commanded_yaw(sim, start_shim):
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        ready(motion)
        motion.setAngles(["HeadYaw", "HeadPitch"], [2.0, -0.3], 0.1)  # pitch low enough
        wait_for(lambda: abs(motion.getAngles("HeadYaw", True)[0] - 2.0) < 1e-3, what="yaw 2.0")
        motion.setAngles(["HeadYaw", "HeadPitch"], [2.0, 0.5], 0.1)
        # The pitch is clamped a little inside the table at the commanded yaw.
        sent = forwarded(sim, "ALMotion.setAngles")[-1]
        lo, hi = NAO_V6.coupled[0].bounds(2.0)
        assert sent[1][0] == 2.0
        assert sent[1][1] == pytest.approx(float(hi) - 0.005)
        wait_for(lambda: abs(motion.getAngles("HeadPitch", True)[0] - sent[1][1]) < 1e-3)
    assert violations(sim) == []


def test_a_step_whose_motion_box_leaves_the_head_table_is_shortened(sim, start_shim):
    # From yaw 0, pitch -0.3 to (2.0, pitch up): at fraction 0.1 the pitch gets there in
    # 0.8 s, the yaw in 2.4 s, so the head would cross the band at yaw 1.53 (pitch at most
    # 0.2) with the pitch already up. The yaw stops where the whole box is in the table.
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        ready(motion)
        motion.setAngles(["HeadYaw", "HeadPitch"], [0.0, -0.3], 0.1)
        wait_for(lambda: abs(motion.getAngles("HeadPitch", True)[0] + 0.3) < 1e-3)
        motion.setAngles(["HeadYaw", "HeadPitch"], [2.0, 0.5], 0.1)
        (y0, p0), (y1, p1) = (v for _, v, _ in forwarded(sim, "ALMotion.setAngles")[-2:])
        assert y1 < 2.0 and _box_in_head_table((y0, p0), (y1, p1))
        assert session.call("Shim.getStatus")["clamps"]["HeadPitch"]["coupled"] >= 1
        wait_for(lambda: abs(motion.getAngles("HeadYaw", True)[0] - y1) < 1e-3, what="yaw")
    assert violations(sim) == []


def test_a_coupled_command_whose_measured_angles_cannot_be_read_is_refused(sim, start_shim):
    # The motion box starts where the joints are measured: without the reading the shim
    # cannot check the step, so nothing is forwarded, the client is told why, and the
    # next command, with the sensors back, goes through.
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        ready(motion)
        motion.setAngles(["HeadYaw", "HeadPitch"], [0.1, -0.2], 0.2)
        time.sleep(0.3)
        before = len(forwarded(sim, "ALMotion.setAngles"))
        sim.call("MockRobot.injectFault", ["refuse_calls", {"methods": ["ALMotion.getAngles"]}])
        with pytest.raises(RemoteError) as info:
            motion.setAngles(["HeadYaw", "HeadPitch"], [0.15, -0.2], 0.2)
        assert "without their measured angles" in info.value.message
        assert "ALMotion.getAngles" in info.value.message
        assert len(forwarded(sim, "ALMotion.setAngles")) == before
        motion.setAngles(["LShoulderPitch"], [1.0], 0.2)  # no coupled joint: no reading
        assert len(forwarded(sim, "ALMotion.setAngles")) == before + 1
        sim.call("MockRobot.clearFaults", [])
        motion.setAngles(["HeadYaw", "HeadPitch"], [0.15, -0.2], 0.2)
        assert forwarded(sim, "ALMotion.setAngles")[-1][:2] == [
            ["HeadYaw", "HeadPitch"],
            [0.15, -0.2],
        ]


def test_a_step_whose_path_crosses_the_narrow_head_band_stops_before_it(sim, start_shim):
    # From (0, 0.5) straight to (2.0, 0.33): both ends are in range, the line is not
    # (at yaw 1.53 the pitch may reach only 0.2), so the step is cut where it would leave.
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        ready(motion)
        motion.setAngles(["HeadYaw", "HeadPitch"], [0.0, 0.5], 0.1)
        time.sleep(0.5)
        motion.setAngles(["HeadYaw", "HeadPitch"], [2.0, 0.5], 0.1)
        clamps = session.call("Shim.getStatus")["clamps"]
    (y0, p0), (y1, p1) = (v for _, v, _ in forwarded(sim, "ALMotion.setAngles")[-2:])
    assert y1 < 1.6
    line = np.linspace(0.0, 1.0, 2001)
    lo, hi = NAO_V6.coupled[0].bounds(y0 + line * (y1 - y0))
    pitch = p0 + line * (p1 - p0)
    assert np.all((lo - 1e-12 <= pitch) & (pitch <= hi + 1e-12))
    assert clamps["HeadPitch"]["coupled"] >= 1
    assert violations(sim) == []


def test_moving_yaw_alone_adds_the_pitch_that_its_new_range_needs(sim, start_shim):
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        ready(motion)
        motion.setAngles(["HeadYaw", "HeadPitch"], [0.0, 0.5], 0.1)
        time.sleep(0.3)  # let the velocity allowance grow
        motion.setAngles("HeadYaw", 1.6, 0.1)
    names, values, _ = forwarded(sim, "ALMotion.setAngles")[-1]
    assert names == ["HeadYaw", "HeadPitch"]
    assert values[1] <= float(NAO_V6.coupled[0].bounds(values[0])[1]) + 1e-12
    assert violations(sim) == []


def test_a_jump_between_streamed_commands_is_limited_to_max_velocity(sim, start_shim):
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        # Each jump would need over 0.24 s between the calls to pass unclamped: a VM pause
        # (up to ~0.1 s here) cannot make room for it.
        for target in (0.0, 2.0, -2.0, 2.0):
            motion.setAngles("HeadYaw", target, 1.0)
        status = session.call("Shim.getStatus")
    sent = [p[1][0] for p in forwarded(sim, "ALMotion.setAngles") if p[0] == ["HeadYaw"]]
    assert sent[0] == 0.0
    assert all(abs(b - a) < 1.0 for a, b in zip(sent, sent[1:], strict=False))
    assert status["clamps"]["HeadYaw"]["velocity"] == 3
    assert violations(sim) == []


def test_the_hip_motor_is_one_joint(sim, start_shim):
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        motion.setAngles(["LHipYawPitch", "RHipYawPitch"], [-0.1, -0.3], 0.1)
        status = session.call("Shim.getStatus")
    assert forwarded(sim, "ALMotion.setAngles")[-1][1] == [-0.1, -0.1]
    assert status["clamps"]["RHipYawPitch"]["hip-coupling"] == 1


def test_interpolation_keyframes_are_checked(sim, start_shim):
    shim = start_shim()
    with connect(shim, timeout=20.0) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        # 3 rad in 0.1 s is far beyond HeadYaw's 7.46 rad/s; 9 rad is out of range.
        motion.angleInterpolation("HeadYaw", [3.0, 9.0], [0.1, 1.0], True)
        status = session.call("Shim.getStatus")
    names, angles, times, absolute = forwarded(sim, "ALMotion.angleInterpolation")[-1]
    assert names == "HeadYaw" and times == [0.1, 1.0] and absolute is True
    assert angles[0] <= NAO_V6.joint("HeadYaw").max_velocity * 0.1 + 1e-9
    assert angles[1] == NAO_V6.joint("HeadYaw").upper
    assert status["clamps"]["HeadYaw"]["velocity"] >= 1
    assert violations(sim) == []


def test_stiffness_outside_zero_to_one_is_clamped(sim, start_shim):
    shim = start_shim()
    with connect(shim) as session:
        session.call("ALMotion.setStiffnesses", "Head", [1.5, -0.5])
    assert forwarded(sim, "ALMotion.setStiffnesses") == [[["HeadYaw", "HeadPitch"], [1.0, 0.0]]]


def test_change_angles_are_checked_as_absolute_targets(sim, start_shim):
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        ready(motion)
        motion.setAngles("HeadYaw", 2.0, 0.1)
        time.sleep(0.2)
        motion.changeAngles("HeadYaw", 0.5, 0.1)  # 2.5 rad: beyond HeadYaw's 2.0857
    assert forwarded(sim, "ALMotion.changeAngles") == []
    assert forwarded(sim, "ALMotion.setAngles")[-1] == [
        ["HeadYaw"],
        [NAO_V6.joint("HeadYaw").upper],
        0.1,
    ]


def test_stiffness_interpolation_is_checked(sim, start_shim):
    shim = start_shim()
    with connect(shim, timeout=20.0) as session:
        session.call("ALMotion.stiffnessInterpolation", "HeadYaw", [0.5, 1.5], [0.2, 0.4])
        with pytest.raises(RemoteError) as info:
            session.call("ALMotion.stiffnessInterpolation", "HeadYaw", [0.5], [-1.0])
        assert "increasing" in info.value.message
        values = session.service("ALMemory").getListData(["robotHasFallen"])
    assert forwarded(sim, "ALMotion.stiffnessInterpolation") == [
        ["HeadYaw", [0.5, 1.0], [0.2, 0.4]]
    ]
    assert values == [False]


# ----------------------------------------------------------------------------- watchdog


def stream(session, seconds: float, period: float = 0.02, joint: str = "HeadYaw") -> None:
    motion = session.service("ALMotion")
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        motion.setAngles(joint, 0.05 * math.sin(time.monotonic() - t0), 1.0, _notify=True)
        time.sleep(period)
    motion.robotIsWakeUp()  # a round trip: every notification above has been handled


def test_the_watchdog_stops_a_stalled_stream_and_blends_to_the_safe_posture(sim, start_shim):
    shim = start_shim("--watchdog-min-timeout", "0.5")
    with connect(shim, timeout=30.0) as session:
        session.call("ALMotion.wakeUp")
        stream(session, 0.6)
        assert session.call("Shim.getStatus")["watchdog"]["fires"] == 0
        wait_for(lambda: session.call("Shim.getStatus")["watchdog"]["fires"] == 1, what="fire")
        wait_for(lambda: not session.call("Shim.getStatus")["watchdog"]["recovering"])
        event = session.call("Shim.getStatus")["watchdog"]["events"][0]
    assert event["steps"] == [
        "stopMove",
        "robotIsWakeUp",
        "hold",
        "getPosture",
        "goToPosture",
    ]
    assert "stopped streaming" in event["reason"]
    assert forwarded(sim, "ALRobotPosture.goToPosture") == [["StandInit", 0.3]]
    assert forwarded(sim, "ALMotion.rest") == []
    assert forwarded(sim, "ALMotion.setStiffnesses") == []
    assert min(sim.snapshot()["stiffness"]) == 1.0
    assert violations(sim) == []


def test_a_streaming_client_that_disconnects_trips_the_watchdog(sim, start_shim):
    shim = start_shim("--watchdog-min-timeout", "0.5", "--safe-posture", "none")
    with connect(shim) as session:
        session.call("ALMotion.wakeUp")
        stream(session, 0.4)
    wait_for(lambda: shim.gateway.watchdog_fires, what="the watchdog")
    assert shim.gateway.watchdog_fires[0]["steps"] == [
        "stopMove",
        "robotIsWakeUp",
        "hold",
    ]
    assert forwarded(sim, "ALRobotPosture.goToPosture") == []


def test_a_stream_ended_on_purpose_does_not_trip_the_watchdog(sim, start_shim):
    shim = start_shim("--watchdog-min-timeout", "0.5")
    with connect(shim) as session:
        session.call("ALMotion.wakeUp")
        stream(session, 0.4)
        session.call("ALMotion.stopMove")
        time.sleep(0.8)
        assert session.call("Shim.getStatus")["watchdog"]["fires"] == 0


def test_the_watchdog_never_stiffens_a_robot_at_rest(sim, start_shim):
    shim = start_shim("--watchdog-min-timeout", "0.3")
    with connect(shim) as session:
        stream(session, 0.4)  # stiffness 0: NAO does not move, the stream still counts
        wait_for(lambda: shim.gateway.watchdog_fires, what="the watchdog")
    assert shim.gateway.watchdog_fires[0]["steps"] == ["stopMove", "robotIsWakeUp"]
    assert forwarded(sim, "ALRobotPosture.goToPosture") == []
    assert max(sim.snapshot()["stiffness"]) == 0.0


def test_while_the_watchdog_recovers_joint_commands_are_refused(sim, start_shim):
    shim = start_shim("--watchdog-min-timeout", "0.3", "--safe-speed", "0.05")
    with connect(shim, timeout=30.0) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        stream(session, 0.4, joint="LShoulderPitch")  # ~0 rad; StandInit is ~1.4 rad away
        wait_for(shim.gateway._recovering.is_set, what="the watchdog's blend")
        with pytest.raises(RemoteError) as info:
            motion.setAngles("HeadYaw", 0.0, 0.1)
        assert info.value.type_name == "WatchdogActive"
        wait_for(lambda: shim.gateway.watchdog_fires, timeout=30.0)
    assert [p[0] for p in forwarded(sim, "ALMotion.setAngles")].count(["HeadYaw"]) == 0
