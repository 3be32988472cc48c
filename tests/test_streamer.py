"""The streamer against an in-process sink, on a fake clock (deterministic, no timing)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from fake_clock import FakeClock
from nao_duet.robot.exceptions import ConnectionLostError, RobotTimeoutError, UnknownJointError
from nao_duet.robot.joints import JOINT_NAMES, NAO_V6
from nao_duet.robot.safety import SafetyConfig, limits_for, project_into_limits
from nao_duet.robot.streamer import Streamer, StreamerConfig, StreamerError
from nao_duet.robot.telemetry import TelemetryWriter, read_telemetry, summarize

N = len(JOINT_NAMES)
STAND = NAO_V6.posture("StandInit")
SAFE = project_into_limits(STAND)
LIMITS = limits_for(SafetyConfig())


class RecordingSink:
    """Tracks commands perfectly (measured = last command) and records what it got."""

    def __init__(self, clock: FakeClock, start: np.ndarray = STAND) -> None:
        self.clock = clock
        self.position = np.array(start, dtype=float)
        self.sent: list[tuple[float, np.ndarray]] = []
        self.fail_next: Exception | None = None

    def send(self, names, angles) -> None:
        assert tuple(names) == JOINT_NAMES
        if self.fail_next is not None:
            exc, self.fail_next = self.fail_next, None
            raise exc
        self.position = np.array(angles, dtype=float)
        self.sent.append((self.clock(), self.position.copy()))

    def read_measured(self) -> np.ndarray | None:
        return self.position.copy()

    def commands(self) -> np.ndarray:
        return np.array([a for _, a in self.sent])


def _make(
    config: StreamerConfig | None = None, **kwargs
) -> tuple[Streamer, RecordingSink, FakeClock]:
    clock = FakeClock(50.0)
    sink = RecordingSink(clock)
    streamer = Streamer(sink, config or StreamerConfig(), clock=clock, sleep=clock.sleep, **kwargs)
    return streamer, sink, clock


def _assert_safe(commands: np.ndarray, period: float, start: np.ndarray = SAFE) -> None:
    assert np.all(np.isfinite(commands))
    assert np.all(commands >= LIMITS.lower - 1e-12) and np.all(commands <= LIMITS.upper + 1e-12)
    steps = np.abs(np.diff(np.vstack([start, commands]), axis=0))
    assert np.all(steps <= NAO_V6.max_velocity * 0.9 * period + 1e-12)


def test_adversarial_producer_only_ever_yields_safe_commands():
    streamer, sink, clock = _make()
    rng = np.random.default_rng(7)
    for k in range(400):
        target = rng.normal(size=N) * (10.0 if k % 3 else 0.01)
        target[rng.random(N) < 0.2] = rng.choice([math.nan, math.inf, -math.inf])
        streamer.set_target(target)
        streamer.run(max_ticks=streamer.stats.ticks + 1)
    commands = sink.commands()
    assert len(commands) == 400
    _assert_safe(commands, streamer.rate.period)
    hip = NAO_V6.index("LHipYawPitch"), NAO_V6.index("RHipYawPitch")
    assert np.all(commands[:, hip[0]] == commands[:, hip[1]])


def test_stall_skips_ticks_and_never_jumps():
    # The velocity limit is judged alone: the balance stage slows a fast arm raise further
    # (its ZMP margin), which is tested in tests/test_balance_guard.py.
    streamer, sink, clock = _make(StreamerConfig(guard=None))
    far = STAND.copy()
    far[NAO_V6.index("LShoulderPitch")] = -2.0  # 3.4 rad away
    streamer.set_target(far)
    streamer.run(max_ticks=3)
    clock.now += 0.150  # the whole process was paused for 150 ms
    streamer.set_target(far)
    streamer.run(max_ticks=5)
    assert streamer.stats.missed == 11  # ticks due at 36..156 ms; the one at 168 ms runs
    assert streamer.rate.ticks + streamer.rate.skipped == streamer.rate.nominal_ticks(
        clock.now + 1e-9
    )
    steps = np.abs(np.diff(sink.commands()[:, NAO_V6.index("LShoulderPitch")]))
    allowed = NAO_V6.joint("LShoulderPitch").max_velocity * 0.9 * streamer.rate.period
    assert steps.max() <= allowed + 1e-12  # the step after the stall too
    assert steps.max() == pytest.approx(allowed)


def test_stale_producer_holds_then_blends_to_the_safe_posture_and_recovers():
    config = StreamerConfig(rate_hz=100.0, stale_after=0.2, hold_time=0.1, blend_duration=0.5)
    streamer, sink, clock = _make(config)
    pose = STAND.copy()
    pose[NAO_V6.index("HeadYaw")] = 0.5
    streamer.set_target(pose)
    streamer.run(max_ticks=10)
    assert streamer.mode == "run"
    streamer.run(max_ticks=25)  # 250 ms without a new target
    assert streamer.mode == "hold"
    held = sink.commands()[-1].copy()
    streamer.run(max_ticks=30)
    assert streamer.mode == "hold"
    assert np.array_equal(sink.commands()[-1], held)
    streamer.run(max_ticks=200)
    assert streamer.mode == "blend"
    np.testing.assert_allclose(sink.commands()[-1], SAFE, atol=1e-9)
    _assert_safe(sink.commands(), streamer.rate.period)
    streamer.set_target(pose)  # the producer is back
    streamer.run(max_ticks=201)
    assert streamer.mode == "run"


class SwitchEStop:
    def __init__(self) -> None:
        self.reason: str | None = None

    def check(self) -> str | None:
        return self.reason


def test_estop_stops_producer_targets_on_the_next_tick_and_reaches_the_safe_posture(tmp_path):
    estop = SwitchEStop()
    config = StreamerConfig(rate_hz=100.0, hold_time=0.1, blend_duration=0.5)
    clock = FakeClock(50.0)
    sink = RecordingSink(clock)
    telemetry = TelemetryWriter(tmp_path / "t.telemetry", JOINT_NAMES, 100.0, clock=clock)
    streamer = Streamer(sink, config, telemetry, estop, clock=clock, sleep=clock.sleep)
    yaw = NAO_V6.index("HeadYaw")
    for k in range(20):
        pose = STAND.copy()
        pose[yaw] = 1.5 * math.sin(k / 5)
        streamer.set_target(pose)
        streamer.run(max_ticks=k + 1)
    estop.reason = "STOP byte received"
    before = sink.commands()[-1].copy()
    pose[yaw] = -2.0
    streamer.set_target(pose)  # the producer keeps going: it must be ignored
    streamer.run(max_ticks=21)
    assert streamer.mode == "estop"
    # the first e-stop tick holds the measured posture, not the producer's target
    np.testing.assert_array_equal(sink.commands()[-1], before)
    estop.reason = None  # even if the button comes back, the stop is latched
    for _ in range(150):
        streamer.set_target(pose)
        streamer.run(max_ticks=streamer.stats.ticks + 1)
    assert streamer.mode == "estop"
    np.testing.assert_allclose(sink.commands()[-1], SAFE, atol=1e-9)
    _assert_safe(sink.commands(), streamer.rate.period)
    telemetry.close()
    summary = summarize(read_telemetry(tmp_path / "t.telemetry"))
    assert summary.events.get("estop") == 1
    assert summary.modes["estop"] == 151


def _hold_the_arm_out(streamer: Streamer, ticks: int = 100) -> None:
    """Stream StandInit with LShoulderRoll at 1.2 rad for ``ticks`` ticks."""
    pose = STAND.copy()
    pose[NAO_V6.index("LShoulderRoll")] = 1.2
    for _ in range(ticks):
        streamer.set_target(pose)
        streamer.run(max_ticks=streamer.stats.ticks + 1)


def test_stop_blends_to_the_safe_posture_then_ends():
    streamer, sink, clock = _make(StreamerConfig(rate_hz=100.0, blend_duration=0.3))
    _hold_the_arm_out(streamer)
    streamer.stop()
    streamer.run()  # returns once the safe posture is reached
    np.testing.assert_allclose(sink.commands()[-1], SAFE, atol=1e-3)
    _assert_safe(sink.commands(), streamer.rate.period)
    assert streamer.stats.modes["stopping"] > 0


@pytest.mark.parametrize("second_blend", [True, False])
def test_stop_twice_or_without_blend_ends_at_once_holding_the_last_command(second_blend):
    streamer, sink, clock = _make()
    streamer.run(max_ticks=3)
    streamer.stop()
    streamer.stop(blend=second_blend)
    streamer.run()
    assert len(sink.sent) == 3


def test_smoothing_turns_30fps_steps_into_bounded_acceleration():
    def run(smoothing: bool) -> np.ndarray:
        streamer, sink, clock = _make(StreamerConfig(rate_hz=100.0, smoothing=smoothing))
        yaw = NAO_V6.index("HeadYaw")
        for k in range(300):
            if k % 3 == 0:  # a new target every 30 ms, as the model produces them
                pose = STAND.copy()
                pose[yaw] = 0.8 * math.sin(k / 40)
                streamer.set_target(pose)
            streamer.run(max_ticks=k + 1)
        return sink.commands()[:, yaw]

    raw, smooth = run(False), run(True)
    acc_raw = np.abs(np.diff(raw, 2)).max()
    acc_smooth = np.abs(np.diff(smooth, 2)).max()
    assert acc_smooth < acc_raw / 3
    # still tracks the target: the smoothed path ends near the raw one
    assert abs(smooth[-1] - raw[-1]) < 0.1


def test_named_targets_update_only_those_joints():
    streamer, sink, clock = _make()
    streamer.set_target({"HeadYaw": 0.05})
    streamer.set_target([0.1, -0.2], names="Head")
    streamer.run(max_ticks=40)
    last = sink.commands()[-1]
    assert last[NAO_V6.index("HeadYaw")] == pytest.approx(0.1)
    assert last[NAO_V6.index("HeadPitch")] == pytest.approx(-0.2)
    np.testing.assert_allclose(last[2:], SAFE[2:])
    with pytest.raises(UnknownJointError, match="Nose"):
        streamer.set_target({"Nose": 1.0})
    with pytest.raises(StreamerError, match="2 names but 3 values"):
        streamer.set_target([1.0, 2.0, 3.0], names=["HeadYaw", "HeadPitch"])
    with pytest.raises(StreamerError, match="26 values"):
        streamer.set_target([1.0, 2.0])


def test_send_errors_are_counted_and_connection_loss_ends_the_run():
    streamer, sink, clock = _make()
    sink.fail_next = RobotTimeoutError("robot did not accept the message within 50 ms")
    streamer.run(max_ticks=2)
    assert streamer.stats.send_errors == 1
    sink.fail_next = ConnectionLostError("connection to tcp://x lost")
    with pytest.raises(ConnectionLostError):
        streamer.run(max_ticks=5)


class NoPostureSink(RecordingSink):
    def __init__(self, clock, measured):
        super().__init__(clock)
        self.measured = measured

    def read_measured(self):
        return self.measured


@pytest.mark.parametrize(
    "measured, message",
    [(None, "no measured posture"), (np.full(N, math.nan), "not finite")],
)
def test_cannot_start_without_a_measured_posture(measured, message):
    with pytest.raises(StreamerError, match=message):
        Streamer(NoPostureSink(FakeClock(50.0), measured))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"rate_hz": 0}, "rate_hz"),
        ({"stale_after": -1.0}, "stale_after"),
        ({"safe_posture": "Crouch"}, "Crouch"),
        ({"read_every": 0}, "read_every"),
    ],
)
def test_bad_settings_are_refused(kwargs, message):
    with pytest.raises(StreamerError, match=message):
        StreamerConfig(**kwargs)


def test_background_thread_join_times_out_then_stops():
    sink = RecordingSink(FakeClock(50.0))
    streamer = Streamer(sink, StreamerConfig(rate_hz=200.0))
    streamer.start()
    try:
        assert streamer.join(timeout=0.05) is False  # still running: the timeout fired
    finally:
        streamer.stop(blend=False)
    assert streamer.join(timeout=5.0) is True
    assert streamer.done


class BlockingReadSink(RecordingSink):
    """The first read (the start posture) answers; later reads block until released."""

    def __init__(self, clock) -> None:
        super().__init__(clock)
        self.release = threading.Event()
        self.reads = 0
        self.lose_link = False

    def read_measured(self):
        self.reads += 1
        if self.reads > 1:
            self.release.wait(timeout=10.0)
            if self.lose_link:
                raise ConnectionLostError("link lost while reading")
        return self.position.copy()


def _wait_until(condition, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.005)


def test_background_reads_never_hold_up_a_tick():
    sink = BlockingReadSink(time.monotonic)
    streamer = Streamer(sink, StreamerConfig(rate_hz=200.0, background_reads=True)).start()
    try:
        _wait_until(lambda: sink.reads >= 2)  # the reader is stuck in a read...
        _wait_until(lambda: len(sink.sent) >= 20)  # ...and commands keep going
        assert sink.reads == 2
    finally:
        sink.release.set()
        streamer.stop(blend=False)
    assert streamer.join(timeout=10.0)


def test_background_read_connection_loss_ends_the_run():
    sink = BlockingReadSink(time.monotonic)
    sink.lose_link = True
    streamer = Streamer(sink, StreamerConfig(rate_hz=200.0, background_reads=True)).start()
    sink.release.set()
    with pytest.raises(ConnectionLostError, match="while reading"):
        streamer.join(timeout=10.0)


class FailingSink(RecordingSink):
    """Refuses the sends of chosen ticks (0-based call numbers) with ``error``."""

    def __init__(self, clock, failing: set[int], error: Exception) -> None:
        super().__init__(clock)
        self.failing, self.error, self.calls = failing, error, 0

    def send(self, names, angles) -> None:
        self.calls += 1
        if self.calls - 1 in self.failing:
            raise self.error
        super().send(names, angles)


def test_a_failed_send_is_not_taken_as_the_last_command():
    # 10 refused sends while the target is far away (and still fresh): the first command
    # that gets through is one velocity step from the last one the robot did get, not 11.
    clock = FakeClock(50.0)
    sink = FailingSink(clock, set(range(5, 15)), OSError("no buffer space"))
    streamer = Streamer(sink, StreamerConfig(), clock=clock, sleep=clock.sleep)
    target = np.array(SAFE)
    target[NAO_V6.index("HeadYaw")] = 1.5
    streamer.set_target(target)
    streamer.run(max_ticks=8)
    assert streamer.stats.send_errors == 10
    assert streamer.stats.ticks == 8 == len(sink.sent)
    _assert_safe(sink.commands(), streamer.rate.period)  # steps between received commands
    yaw = NAO_V6.index("HeadYaw")
    gap = sink.sent[5][1][yaw] - sink.sent[4][1][yaw]
    assert 0 < gap <= NAO_V6.max_velocity[yaw] * 0.9 * streamer.rate.period + 1e-12


def test_sends_failing_in_a_row_end_the_run():
    from nao_duet.robot.streamer import MAX_CONSECUTIVE_SEND_ERRORS

    clock = FakeClock(50.0)
    sink = FailingSink(clock, set(range(3, 1000)), OSError("no buffer space"))
    streamer = Streamer(sink, StreamerConfig(), clock=clock, sleep=clock.sleep)
    with pytest.raises(StreamerError, match=f"{MAX_CONSECUTIVE_SEND_ERRORS} sends in a row"):
        streamer.run(max_ticks=100)
    assert streamer.stats.send_errors == MAX_CONSECUTIVE_SEND_ERRORS
    assert len(sink.sent) == 3


def test_a_closed_session_ends_the_run():
    from nao_duet.robot.exceptions import RobotConnectionError

    clock = FakeClock(50.0)
    sink = FailingSink(clock, {2}, RobotConnectionError("the session is closed"))
    streamer = Streamer(sink, StreamerConfig(), clock=clock, sleep=clock.sleep)
    with pytest.raises(RobotConnectionError, match="closed"):
        streamer.run(max_ticks=10)
    assert len(sink.sent) == 2


class BrokenReadSink(RecordingSink):
    """Answers the start posture, then ``answers`` in turn, then raises ``error``."""

    def __init__(self, clock, answers, error) -> None:
        super().__init__(clock)
        self.answers, self.error, self.reads = list(answers), error, 0

    def read_measured(self):
        self.reads += 1
        if self.reads == 1:
            return self.position.copy()
        if self.answers:
            return self.answers.pop(0)
        raise self.error


def test_an_unexpected_error_in_the_background_reader_ends_the_run():
    sink = BrokenReadSink(time.monotonic, [], ValueError("malformed answer"))
    streamer = Streamer(sink, StreamerConfig(rate_hz=200.0, background_reads=True)).start()
    with pytest.raises(StreamerError, match="reader failed: ValueError: malformed answer"):
        streamer.join(timeout=10.0)
    assert streamer.done


def test_malformed_measurements_are_read_errors():
    clock = FakeClock(50.0)
    answers = [[0.1, 0.2], ["a"] * N, np.zeros(N)]
    sink = BrokenReadSink(clock, answers, RobotTimeoutError("no answer"))
    streamer = Streamer(sink, StreamerConfig(), clock=clock, sleep=clock.sleep)
    streamer.run(max_ticks=4)
    assert streamer.stats.read_errors == 3  # the short one, the strings, the timeout
    assert streamer.stats.ticks == 4


def test_an_estop_during_the_stop_blend_holds_the_robot_then_ends_at_the_safe_posture():
    estop = SwitchEStop()
    config = StreamerConfig(rate_hz=100.0, hold_time=0.1, blend_duration=0.5)
    clock = FakeClock(50.0)
    sink = RecordingSink(clock)
    streamer = Streamer(sink, config, estop=estop, clock=clock, sleep=clock.sleep)
    _hold_the_arm_out(streamer)
    streamer.stop()
    streamer.run(max_ticks=110)  # ten ticks into the blend to the safe posture
    assert streamer.mode == "stopping"
    estop.reason = "STOP byte received"
    streamer.run(max_ticks=115)
    assert streamer.mode == "estop"
    held = sink.commands()[-5:]
    np.testing.assert_array_equal(held, np.repeat(held[:1], 5, axis=0))  # the blend halted
    streamer.run()  # the e-stop's own blend, then the loop ends there
    np.testing.assert_allclose(sink.commands()[-1], SAFE, atol=1e-3)
    _assert_safe(sink.commands(), streamer.rate.period)
