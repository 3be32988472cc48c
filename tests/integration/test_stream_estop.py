"""E-stop and dead-man heartbeat through the streamer to the simulated NAO (another process)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import serial
from nao_duet.launch.cli import main
from nao_duet.robot.estop import SerialEStop
from nao_duet.robot.joints import JOINT_NAMES, NAO_V6
from nao_duet.robot.mock.server import spawn_mock_process
from nao_duet.robot.safety import project_into_limits
from nao_duet.robot.session import Session
from nao_duet.robot.streamer import MotionSink, Streamer, StreamerConfig
from nao_duet.robot.telemetry import TelemetryWriter, read_telemetry

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def mock():
    with spawn_mock_process() as process:
        session = Session(timeout=5.0).connect(process.url, timeout=5.0)
        session.service("ALMotion").wakeUp(_timeout=30.0)
        yield process.url, session
        session.close()


class Heartbeat:
    """The button: ALIVE every 20 ms on the port until stopped."""

    def __init__(self, port: serial.SerialBase) -> None:
        self.port = port
        self.beating = threading.Event()
        self.beating.set()
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.done.wait(0.02):
            if self.beating.is_set():
                self.port.write(b"U")

    def close(self) -> None:
        self.done.set()
        self.thread.join(timeout=5.0)


def _wild_producer(streamer: Streamer, stop: threading.Event) -> None:
    stand = NAO_V6.posture("StandInit")
    k = 0
    while not stop.wait(1 / 30):
        target = stand.copy()
        target[NAO_V6.index("HeadYaw")] = 3.0 * math.sin(k)  # jumps and out of range
        target[NAO_V6.index("LShoulderPitch")] = 2.0 * math.cos(k)
        streamer.set_target(target)
        k += 1


def _wait_for(condition, timeout: float = 10.0) -> float:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.001)
    return time.monotonic()


@pytest.mark.parametrize("trigger", ["stop_byte", "heartbeat_lost"])
def test_estop_ends_producer_commands_within_a_cycle_and_stays_safe(mock, tmp_path, trigger):
    url, admin = mock
    mock_robot = admin.service("MockRobot")
    mock_robot.reset()
    port = serial.serial_for_url("loop://", timeout=0.01)
    heartbeat = Heartbeat(port)
    estop = SerialEStop(port).start()
    session = Session(timeout=2.0).connect(url, timeout=5.0)
    telemetry = TelemetryWriter(tmp_path / "estop.telemetry", JOINT_NAMES, 100.0)
    config = StreamerConfig(rate_hz=100.0, hold_time=0.1, blend_duration=0.5)
    stop_producer = threading.Event()
    try:
        estop.wait_alive(timeout=5.0)
        streamer = Streamer(MotionSink(session), config, telemetry, estop)
        producer = threading.Thread(target=_wild_producer, args=(streamer, stop_producer))
        producer.start()
        streamer.start()
        _wait_for(lambda: streamer.stats.modes["run"] >= 40)
        if trigger == "stop_byte":
            port.write(b"!")
            tripped_at = _wait_for(lambda: estop.latched is not None)
        else:
            heartbeat.beating.clear()  # the dead-man lets go
            tripped_at = _wait_for(lambda: estop.check() is not None)
        _wait_for(lambda: streamer.stats.modes["estop"] >= 80)  # hold, blend, settle
        streamer.stop()
        assert streamer.join(timeout=10.0)
    finally:
        stop_producer.set()
        heartbeat.close()
        estop.close()
        telemetry.close()
        session.close()
    assert mock_robot.getViolations(0) == []
    commands = read_telemetry(tmp_path / "estop.telemetry").of_kind("command")
    # every tick that started after the trip was observed is an e-stop tick
    late_run = [c for c in commands if c["mode"] == "run" and c["woke"] > tripped_at]
    assert late_run == []
    first_estop = next(i for i, c in enumerate(commands) if c["mode"] == "estop")
    assert all(c["mode"] in ("estop", "stopping") for c in commands[first_estop:])
    expected = "STOP" if trigger == "stop_byte" else "heartbeat lost"
    assert expected in streamer.stop_reason
    safe = project_into_limits(NAO_V6.posture("StandInit"))
    np.testing.assert_allclose(commands[-1]["sent"], safe, atol=1e-3)


def test_cli_refuses_to_move_without_a_heartbeat(mock, tmp_path, capsys):
    url, _ = mock
    path = tmp_path / "t.npz"
    np.savez(path, time=np.arange(3) / 30, HeadYaw=np.zeros(3))
    rc = main(["stream", str(path), "--robot", url, "--estop", "loop://", "--estop-wait", "0.2"])
    assert rc == 2
    assert "refusing to move" in capsys.readouterr().err
