"""Faults of the bridge's own resources end in the stop blend to the safe posture.

The judge is the simulated NAO's own record: the last command it received is the safe
posture (StandInit as the chain can reach it), and it recorded no violation on the way.
"""

from __future__ import annotations

import errno
import time

import numpy as np
import pytest
from full_disk import full_disk_folder
from nao_duet.launch.cli import main
from nao_duet.robot import telemetry as telemetry_module
from nao_duet.robot.joints import JOINT_NAMES, NAO_V6
from nao_duet.robot.mock.server import start_mock_in_thread
from nao_duet.robot.safety import SafetyConfig, project_into_limits
from nao_duet.robot.session import Session
from nao_duet.robot.streamer import MotionSink, Streamer, StreamerConfig, StreamerError
from nao_duet.robot.telemetry import TelemetryWriter, read_telemetry

pytestmark = pytest.mark.integration

HEAD_YAW = NAO_V6.index("HeadYaw")


@pytest.fixture
def robot():
    with start_mock_in_thread() as server:
        admin = Session(timeout=5.0).connect(server.url, timeout=5.0)
        admin.service("ALMotion").wakeUp(_timeout=30.0)
        yield server.url, admin.service("MockRobot")
        admin.close()


def _received(mock_robot) -> np.ndarray:
    """Every setAngles the simulated NAO received, in order (commands x 26) [rad]."""
    calls = [c for c in mock_robot.getCommandLog(0, 0) if c["method"] == "ALMotion.setAngles"]
    assert all(c["params"][0] == list(JOINT_NAMES) for c in calls)
    return np.array([c["params"][1] for c in calls], dtype=float)


def _assert_ended_at_the_safe_posture(mock_robot, margin: float = 0.02) -> np.ndarray:
    safe = project_into_limits(NAO_V6.posture("StandInit"), SafetyConfig(margin=margin), NAO_V6)
    # The commands are notifications: the last may still be on its way to the simulated
    # NAO when the stream has ended (CI, under load: 1.35 mrad short, one message behind).
    deadline = time.monotonic() + 5.0
    while True:
        received = _received(mock_robot)
        if np.max(np.abs(received[-1] - safe)) < 1e-3 or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert np.max(np.abs(received[-1] - safe)) < 1e-3, "the robot was left mid-motion"
    assert mock_robot.getViolations(0) == []
    return received


def test_a_write_that_fails_degrades_the_telemetry_and_never_raises(tmp_path, monkeypatch):
    stand = NAO_V6.posture("StandInit")
    with full_disk_folder(tmp_path, monkeypatch, telemetry_module) as folder:
        writer = TelemetryWriter(folder / "run.telemetry", JOINT_NAMES, 100.0)
        for k in range(400):  # ~420 B each: 64 KiB hold ~150
            writer.measured(k * 0.01, stand)
            writer.command(k * 0.01, k, k * 0.01, 0.01, "run", stand, stand, [])
        writer.event(4.0, "stale", "after the failure")
        writer.flush()
        writer.close()
        status = writer.status()
        assert writer.failed and "No space left on device" in status["failure"]
        assert status["records"] + status["lost"] == 1 + 800 + 1 + 1  # header, 800, event, end
        assert 40 < status["records"] < 400  # the disk filled part way
        telemetry = read_telemetry(folder / "run.telemetry")  # what reached the disk
    assert not telemetry.complete
    assert 1 + len(telemetry.records) == status["records"]  # every record counted is there


def test_telemetry_on_a_full_disk_ends_the_stream_in_the_stop_blend(
    robot, tmp_path, monkeypatch, capsys
):
    url, mock_robot = robot
    t = np.arange(0, 6, 1 / 30)
    targets = tmp_path / "sway.npz"
    np.savez(targets, time=t, HeadYaw=0.8 * np.sin(t))
    with full_disk_folder(tmp_path, monkeypatch, telemetry_module) as folder:
        rc = main(["stream", str(targets), "--robot", url, "--telemetry", str(folder / "s.tel")])
    err = capsys.readouterr().err
    assert rc == 1
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if "error" in line]
    assert len(lines) == 1 and "No space left on device" in lines[0], err
    assert "record(s) not written" in lines[0] and "blended to StandInit" in lines[0]
    received = _assert_ended_at_the_safe_posture(mock_robot)
    # The disk filled about 1 s into a 6 s sway: mid-motion, far from StandInit's yaw.
    assert np.max(np.abs(received[:, HEAD_YAW])) > 0.2


@pytest.mark.parametrize(
    "fault",
    [RuntimeError("a bug in the tick"), MemoryError(), OSError(errno.ENOSPC, "No space")],
    ids=["bug", "memory", "oserror"],
)
def test_an_exception_in_the_tick_path_ends_in_the_stop_blend(robot, fault):
    url, mock_robot = robot
    session = Session(timeout=2.0).connect(url, timeout=5.0)
    try:
        streamer = Streamer(MotionSink(session), StreamerConfig(rate_hz=100.0, blend_duration=1.0))
        target = NAO_V6.posture("StandInit").copy()
        target[HEAD_YAW] = 1.0
        ticks = {"n": 0}
        choose = streamer._choose_mode

        def failing_choose(now):  # the thread dies here 60 ticks in, mid-motion
            ticks["n"] += 1
            if ticks["n"] == 60:
                raise fault
            return choose(now)

        streamer._choose_mode = failing_choose
        streamer.start()
        for _ in range(400):  # 4 s at most
            if streamer.done:
                break
            streamer.set_target(target)
            time.sleep(0.01)
        with pytest.raises(StreamerError, match=r"tick failed .*; blended to StandInit"):
            streamer.join(timeout=10.0)
    finally:
        session.close()
    received = _assert_ended_at_the_safe_posture(mock_robot)
    assert np.max(np.abs(received[:, HEAD_YAW])) > 0.2  # it was mid-motion
    assert streamer.stop_reason.startswith("fault: ")


def test_the_run_pipeline_on_a_full_disk_ends_in_the_stop_blend(robot, tmp_path, monkeypatch):
    import nao_duet.launch.pipeline as pipeline
    from nao_duet.launch.sources import ReplaySource
    from test_launch_recording import Neutral, _config

    url, mock_robot = robot
    t = np.arange(0, 5, 1 / 30)
    human = np.broadcast_to(0.5 * np.sin(t)[:, None, None], (len(t), 15, 3)).copy()
    config = _config(tmp_path).replace("streamer", warmup_s=0.1)
    with (
        full_disk_folder(tmp_path, monkeypatch, telemetry_module) as folder,
        Session(timeout=5.0).connect(url) as session,
    ):
        link = pipeline.RobotLink(session=session, url=url)
        result, streamer, _, _ = pipeline.stream_live(
            config,
            link,
            Neutral(),
            lambda: ReplaySource(human, fps=30.0),
            folder / "telemetry.msgpack",
            pipeline.LatencyRecorder(),
        )
    assert streamer.done and streamer.stop_reason.startswith("telemetry ")
    assert "No space left on device" in streamer.telemetry.status()["failure"]
    assert result.frames < len(t)  # the run ended early, not at the input's end
    _assert_ended_at_the_safe_posture(mock_robot, margin=config.streamer.margin_rad)
