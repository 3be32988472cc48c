"""The transport-free simulated NAO, driven tick by tick on a fake clock."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
from nao_duet.robot.exceptions import ArgumentError, NoSuchMethodError, RemoteError
from nao_duet.robot.joints import JOINT_NAMES, NAO_V6
from nao_duet.robot.mock.record import read_record
from nao_duet.robot.mock.simulator import VELOCITY_TOLERANCE, SimulatedNao
from nao_duet.robot.naoqi_api import METHODS, REQUIRED, SERVICES

CYCLE = 0.012
V_HEAD_YAW = NAO_V6.joint("HeadYaw").max_velocity


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def clock():
    return FakeClock()


@pytest.fixture
def sim(clock):
    return SimulatedNao(cycle=CYCLE, clock=clock)


@pytest.fixture
def awake(sim):
    sim.call("ALMotion.setStiffnesses", ["Body", 1.0])
    return sim


def advance(sim, clock, seconds):
    for _ in range(int(round(seconds / CYCLE))):
        clock.t += CYCLE
        sim.tick()


def sensed(sim, name):
    return sim.call("ALMotion.getAngles", [name, True])[0]


def kinds(sim):
    return [(v["kind"], v["joint"]) for v in sim.call("MockRobot.getViolations", [])]


def test_services_have_exactly_the_listed_naoqi_methods(sim):
    for service, methods in SERVICES.items():
        obj = sim.services[service]
        public = {n for n in dir(obj) if not n.startswith("_")}
        assert public == {m.name for m in methods}
        for spec in methods:
            params = list(inspect.signature(getattr(obj, spec.name)).parameters.values())
            assert [p.name for p in params] == [n for n, _ in spec.params]
            for p, (_, default) in zip(params, spec.params, strict=True):
                assert (p.default is inspect.Parameter.empty) == (default is REQUIRED)


def test_every_listed_method_is_callable_through_call(sim):
    for method, spec in METHODS.items():
        with pytest.raises(ArgumentError, match="arguments given"):
            sim.call(method, [None] * (spec.max_args + 1))


def test_unknown_service_or_method(sim):
    with pytest.raises(NoSuchMethodError, match="ALMotion has no method 'ALMotion.fly'"):
        sim.call("ALMotion.fly", [])
    with pytest.raises(NoSuchMethodError, match="no service"):
        sim.call("ALTeleport.go", [])


def test_stiffness_zero_joints_do_not_follow(sim, clock):
    sim.call("ALMotion.setAngles", ["HeadYaw", 0.5, 1.0])
    advance(sim, clock, 0.5)
    assert sensed(sim, "HeadYaw") == 0.0


def test_joint_moves_at_max_velocity_times_fraction(awake, clock):
    awake.call("ALMotion.setAngles", ["HeadYaw", 1.0, 0.1])
    advance(awake, clock, 10 * CYCLE)
    assert sensed(awake, "HeadYaw") == pytest.approx(0.1 * V_HEAD_YAW * 10 * CYCLE)
    advance(awake, clock, 2.0)
    assert sensed(awake, "HeadYaw") == pytest.approx(1.0)
    assert awake.services["ALMotion"].getAngles("HeadYaw", False) == pytest.approx([1.0])


def test_out_of_range_target_is_clamped_and_recorded(awake, clock):
    sent_at = clock.t
    awake.call("ALMotion.setAngles", ["HeadYaw", 3.0, 1.0])
    advance(awake, clock, 1.0)
    upper = NAO_V6.joint("HeadYaw").upper
    assert sensed(awake, "HeadYaw") == pytest.approx(upper)
    [v] = awake.call("MockRobot.getViolations", [])
    assert (v["kind"], v["joint"], v["value"], v["upper"]) == ("position", "HeadYaw", 3.0, upper)
    assert v["method"] == "ALMotion.setAngles" and v["t"] == sent_at


def test_head_coupled_table_is_checked_at_the_commanded_yaw(awake, clock):
    head = next(c for c in NAO_V6.coupled if c.dependent == "HeadPitch")
    lo, hi = head.bounds(2.0)
    awake.call("ALMotion.setAngles", [["HeadYaw", "HeadPitch"], [2.0, float(hi) + 0.1], 1.0])
    assert kinds(awake) == [("coupled_position", "HeadPitch")]
    advance(awake, clock, 1.0)
    assert sensed(awake, "HeadPitch") == pytest.approx(float(hi))


def test_ankle_coupled_table_uses_the_current_pitch_target(awake):
    ankle = next(c for c in NAO_V6.coupled if c.dependent == "LAnkleRoll")
    awake.call("ALMotion.setAngles", ["LAnklePitch", -1.15, 1.0])
    lo, hi = ankle.bounds(-1.15)
    awake.call("ALMotion.setAngles", ["LAnkleRoll", float(hi) + 0.05, 1.0])
    assert kinds(awake) == [("coupled_position", "LAnkleRoll")]


def test_hip_conflict_left_wins_and_is_recorded(awake, clock):
    awake.call("ALMotion.setAngles", [["LHipYawPitch", "RHipYawPitch"], [-0.2, -0.5], 1.0])
    assert kinds(awake) == [("hip_conflict", "RHipYawPitch")]
    advance(awake, clock, 1.0)
    assert awake.call("ALMotion.getAngles", [["LHipYawPitch", "RHipYawPitch"], True]) == (
        pytest.approx([-0.2, -0.2])
    )


def test_right_hip_alone_drives_the_shared_motor(awake, clock):
    awake.call("ALMotion.setAngles", ["RHipYawPitch", -0.3, 1.0])
    advance(awake, clock, 1.0)
    assert sensed(awake, "LHipYawPitch") == pytest.approx(-0.3)
    assert kinds(awake) == []


def test_velocity_check_between_consecutive_received_targets(awake, clock):
    motion = awake.services["ALMotion"]
    motion.setAngles("HeadYaw", 0.0, 1.0)
    clock.t += CYCLE
    allowed = V_HEAD_YAW * (CYCLE + VELOCITY_TOLERANCE)
    motion.setAngles("HeadYaw", allowed * 0.999, 1.0)
    assert kinds(awake) == []
    clock.t += CYCLE
    # The first step spent 99.9 % of the tolerance: the second gets its cycle and the rest.
    left = VELOCITY_TOLERANCE - (allowed * 0.999 / V_HEAD_YAW - CYCLE)
    second = V_HEAD_YAW * (CYCLE + left)
    motion.setAngles("HeadYaw", allowed * 0.999 + second * 1.01, 1.0)
    [v] = awake.call("MockRobot.getViolations", [])
    assert (v["kind"], v["joint"]) == ("velocity", "HeadYaw")
    assert v["upper"] == pytest.approx(allowed * 0.999 + second)


def test_velocity_tolerance_is_a_budget_not_granted_per_message(clock):
    # A burst of small steps, each within max_velocity * (dt + tolerance) of the one
    # before, must not add up to more than max_velocity * (span + tolerance). A tolerance
    # of 0.025 s keeps the 20 steps of the burst within HeadYaw's range.
    tolerance = 0.025
    awake = SimulatedNao(cycle=CYCLE, clock=clock, velocity_tolerance=tolerance)
    awake.call("ALMotion.setStiffnesses", ["Body", 1.0])
    motion = awake.services["ALMotion"]
    motion.setAngles("HeadYaw", -2.0, 1.0)
    step = V_HEAD_YAW * (0.001 + tolerance) * 0.9
    target = -2.0
    for _ in range(20):
        clock.t += 0.001
        target += step
        motion.setAngles("HeadYaw", target, 1.0)
    flagged = [v for v in awake.call("MockRobot.getViolations", []) if v["kind"] == "velocity"]
    assert len(flagged) >= 15
    # Slow steps earn the budget back: after a rest, a step of the full tolerance passes.
    clock.t += 1.0
    motion.setAngles("HeadYaw", target, 1.0)
    clock.t += CYCLE
    motion.setAngles("HeadYaw", target - V_HEAD_YAW * (CYCLE + tolerance) * 0.999, 1.0)
    assert len(awake.call("MockRobot.getViolations", [])) == len(flagged)


def test_angle_interpolation_keeps_coupled_pairs_in_range_along_the_path(awake, clock):
    head = NAO_V6.coupled[0]
    # Both joints together: the end (2.0, 0.5) is outside the table; the pitch is held in.
    awake.call(
        "ALMotion.angleInterpolation",
        [["HeadYaw", "HeadPitch"], [[2.0], [0.5]], [[1.0], [1.0]], True],
    )
    assert ("coupled_position", "HeadPitch") in kinds(awake)
    advance(awake, clock, 1.5)
    yaw, pitch = awake.call("ALMotion.getAngles", [["HeadYaw", "HeadPitch"], True])
    assert yaw == pytest.approx(2.0)
    assert pitch <= float(head.bounds(yaw)[1]) + 1e-9
    # Ends in range, path not: pitch resting at 0.3 while yaw sweeps 0 -> 2.0 crosses the
    # band at 1.53 rad where pitch may reach only 0.2.
    awake.call("ALMotion.angleInterpolation", [["HeadYaw"], [[0.0]], [[1.0]], True])
    awake.call("ALMotion.angleInterpolation", [["HeadPitch"], [[0.3]], [[1.0]], True])
    advance(awake, clock, 1.5)
    awake.call("MockRobot.reset", [])
    awake.call("ALMotion.angleInterpolation", [["HeadYaw"], [[2.0]], [[1.0]], True])
    [v] = awake.call("MockRobot.getViolations", [])
    assert (v["kind"], v["joint"]) == ("coupled_position", "HeadPitch")
    assert v["upper"] == pytest.approx(float(head.bounds(1.526988)[1]), abs=1e-6)
    assert "angleInterpolation" in v["detail"]


def test_joints_leaving_a_coupled_table_between_commands_are_recorded_once(awake, clock):
    # Both ends in range, the way between not: pitch resting at 0.3 while yaw sweeps
    # 0 -> 2.0 crosses the band at 1.53 rad where the pitch may reach only 0.2.
    awake.call("ALMotion.setAngles", [["HeadYaw", "HeadPitch"], [0.0, 0.3], 1.0])
    advance(awake, clock, 1.0)
    awake.call("MockRobot.reset", [])
    awake.call("ALMotion.setAngles", ["HeadYaw", 2.0, 0.5])
    assert kinds(awake) == []  # the command itself is in range
    advance(awake, clock, 2.0)
    [v] = awake.call("MockRobot.getViolations", [])
    assert (v["kind"], v["joint"]) == ("coupled_motion", "HeadPitch")
    assert v["value"] == pytest.approx(0.3)
    assert v["upper"] < 0.3
    # Back and forth again: a second excursion is a second record.
    awake.call("ALMotion.setAngles", ["HeadYaw", 0.0, 0.5])
    advance(awake, clock, 2.0)
    assert [k for k, _ in kinds(awake)] == ["coupled_motion"] * 2


def test_the_tick_thread_records_joints_leaving_a_coupled_table(tmp_path):
    # The same excursion as above, with the simulator on its own thread (as every server
    # and dry run runs it): the thread once died on the record, and nothing was kept.
    from threads import wait_for

    nao = SimulatedNao(cycle=CYCLE).start()
    try:
        nao.call("ALMotion.setStiffnesses", ["Body", 1.0])
        nao.call(
            "ALMotion.angleInterpolation",
            [["HeadYaw", "HeadPitch"], [[0.0], [0.3]], [[0.5], [0.5]], True],
        )
        nao.call("ALMotion.setAngles", ["HeadYaw", 2.0, 1.0])
        wait_for(lambda: kinds(nao), what="the coupled_motion record")
        [v] = nao.call("MockRobot.getViolations", [])
        assert (v["kind"], v["joint"], v["method"]) == ("coupled_motion", "HeadPitch", "(motion)")
        [moved] = [c for c in nao.call("MockRobot.getCommandLog", []) if c["seq"] == v["seq"]]
        assert moved["method"] == "ALMotion.setAngles"  # the command whose motion it is
        # The thread is alive: the head still moves to a new target.
        nao.call("ALMotion.setAngles", ["HeadYaw", 0.0, 1.0])
        wait_for(lambda: abs(sensed(nao, "HeadYaw")) < 0.01, what="HeadYaw back at 0")
    finally:
        nao.stop()


def test_each_command_starts_from_where_the_motion_had_got_to_with_a_late_tick_thread():
    # A tick thread starved for cycles (it shares the interpreter with servers and
    # clients) once moved the joints only at its next tick, from where they had been to
    # the newest command: a path no command asked for (a shim fuzz under load saw
    # HeadPitch leave its table between commands). Here the thread ticks once a second.
    import time

    nao = SimulatedNao(cycle=1.0, catch_up=True).start()
    try:
        nao.call("ALMotion.setStiffnesses", ["Head", 1.0])
        for k in range(1, 11):  # 0.05 rad per 12 ms: 4.2 rad/s, below HeadYaw's speed
            nao.call("ALMotion.setAngles", ["HeadYaw", 0.05 * k, 1.0])
            time.sleep(0.012)
        # Each command moved the head on toward the one before it, as a real robot's
        # motion board does every cycle; the thread's own tick is still to come.
        assert sensed(nao, "HeadYaw") >= 0.40
    finally:
        nao.stop()


def _with_a_broken_tick(monkeypatch) -> tuple[SimulatedNao, list[int]]:
    """A simulated NAO whose every tick raises; the list counts the ticks."""
    nao, ticks = SimulatedNao(cycle=CYCLE), []

    def broken_tick():
        ticks.append(1)
        raise ValueError("boom")

    monkeypatch.setattr(nao, "tick", broken_tick)
    return nao, ticks


def test_a_failing_tick_is_recorded_once_and_the_thread_keeps_ticking(monkeypatch):
    from threads import wait_for

    nao, ticks = _with_a_broken_tick(monkeypatch)
    nao.start()
    try:
        wait_for(lambda: len(ticks) >= 5, what="five ticks")
    finally:
        nao.stop()
    [v] = nao.call("MockRobot.getViolations", [])
    assert v["kind"] == "simulator_error" and "ValueError: boom" in v["detail"]


def test_velocity_tolerance_is_a_parameter(clock):
    strict = SimulatedNao(clock=clock, velocity_tolerance=0.0)
    strict.call("ALMotion.setAngles", ["HeadYaw", 0.0, 1.0])
    clock.t += CYCLE
    strict.call("ALMotion.setAngles", ["HeadYaw", V_HEAD_YAW * CYCLE * 1.2, 1.0])
    assert kinds(strict) == [("velocity", "HeadYaw")]


def test_non_finite_target_is_refused_and_recorded(awake):
    before = awake.call("ALMotion.getAngles", ["HeadYaw", False])
    with pytest.raises(RemoteError, match="ALMotion::setAngles\n\tnon-finite"):
        awake.call("ALMotion.setAngles", [["HeadYaw", "HeadPitch"], [math.nan, 0.0], 1.0])
    assert kinds(awake) == [("non_finite", None)]
    assert awake.call("ALMotion.getAngles", ["HeadYaw", False]) == before


def test_unknown_joint_is_refused_and_recorded_for_commands_only(awake):
    with pytest.raises(RemoteError, match="unknown NAO joint or chain name 'Tail'"):
        awake.call("ALMotion.setAngles", ["Tail", 0.1, 1.0])
    with pytest.raises(RemoteError, match="'Tail'"):
        awake.call("ALMotion.getAngles", ["Tail", True])
    assert kinds(awake) == [("unknown_name", None)]


@pytest.mark.parametrize(
    "params",
    [
        ["HeadYaw", "0.1", 1.0],
        ["HeadYaw", True, 1.0],
        [["HeadYaw", "HeadPitch"], [0.1], 1.0],
        ["HeadYaw", 0.1, "fast"],
    ],
)
def test_wrong_argument_types_are_argument_errors(awake, params):
    with pytest.raises(ArgumentError):
        awake.call("ALMotion.setAngles", params)


def test_speed_fraction_outside_0_1(awake):
    awake.call("ALMotion.setAngles", ["HeadYaw", 0.1, 1.5])
    assert kinds(awake) == [("speed_fraction", None)]
    with pytest.raises(RemoteError, match="fractionMaxSpeed must be in"):
        awake.call("ALMotion.setAngles", ["HeadYaw", 0.1, 0.0])


def test_stiffness_outside_0_1_is_clamped_and_recorded(sim):
    sim.call("ALMotion.setStiffnesses", [["HeadYaw", "HeadPitch"], [1.5, 0.5]])
    assert sim.call("ALMotion.getStiffnesses", ["Head"]) == [1.0, 0.5]
    assert kinds(sim) == [("stiffness", "HeadYaw")]


def test_change_angles_is_relative(awake, clock):
    awake.call("ALMotion.setAngles", ["HeadYaw", 0.2, 1.0])
    awake.call("ALMotion.changeAngles", ["HeadYaw", 0.1, 1.0])
    advance(awake, clock, 0.5)
    assert sensed(awake, "HeadYaw") == pytest.approx(0.3)


def test_angle_interpolation_follows_the_requested_timing(awake, clock):
    awake.call("ALMotion.angleInterpolation", ["HeadYaw", [0.4, 0.2], [1.0, 2.0], True])
    advance(awake, clock, 0.504)
    assert sensed(awake, "HeadYaw") == pytest.approx(0.4 * 0.504, abs=1e-9)
    advance(awake, clock, 0.504)
    assert sensed(awake, "HeadYaw") == pytest.approx(0.4 - 0.2 * 0.008, abs=1e-9)
    advance(awake, clock, 1.2)
    assert sensed(awake, "HeadYaw") == pytest.approx(0.2)
    assert kinds(awake) == []


def test_angle_interpolation_of_several_joints_relative(awake, clock):
    awake.call(
        "ALMotion.angleInterpolation", [["HeadYaw", "HeadPitch"], [0.3, -0.1], [1.0, 1.0], False]
    )
    advance(awake, clock, 1.2)
    assert awake.call("ALMotion.getAngles", ["Head", True]) == pytest.approx([0.3, -0.1])


def test_too_fast_keyframe_is_a_velocity_violation(awake):
    awake.call("ALMotion.angleInterpolation", ["HeadYaw", 2.0, 0.1, True])
    assert kinds(awake) == [("velocity", "HeadYaw")]


def test_angle_interpolation_rejects_bad_times(awake):
    with pytest.raises(RemoteError, match="times must be positive and increasing"):
        awake.call("ALMotion.angleInterpolation", ["HeadYaw", [0.1, 0.2], [1.0, 0.5], True])


def test_angle_interpolation_with_speed(awake, clock):
    awake.call("ALMotion.angleInterpolationWithSpeed", ["HeadPitch", 0.3, 0.5])
    advance(awake, clock, 1.0)
    assert sensed(awake, "HeadPitch") == pytest.approx(0.3)


def test_postures(awake, clock):
    assert awake.call("ALRobotPosture.getPosture", []) == "StandInit"
    assert awake.call("ALRobotPosture.getPostureList", []) == list(NAO_V6.postures)
    awake.call("ALRobotPosture.goToPosture", ["StandZero", 1.0])
    advance(awake, clock, 3.0)
    assert awake.call("ALRobotPosture.getPosture", []) == "StandZero"
    assert awake.call("ALMotion.getAngles", ["Body", True]) == pytest.approx(
        list(NAO_V6.posture("StandZero"))
    )


def test_unknown_posture_is_a_naoqi_style_error(awake):
    with pytest.raises(RemoteError) as info:
        awake.call("ALRobotPosture.goToPosture", ["Crouch", 0.5])
    assert info.value.type_name == "RuntimeError"
    assert info.value.message.startswith("ALRobotPosture::goToPosture\n\tposture 'Crouch'")


def test_wake_up_and_rest_with_the_tick_thread():
    sim = SimulatedNao(cycle=CYCLE).start()
    try:
        motion = sim.services["ALMotion"]
        assert motion.robotIsWakeUp() is False
        motion.wakeUp()  # blocks until StandInit is reached
        assert motion.robotIsWakeUp() is True
        assert motion.getStiffnesses("Body") == [1.0] * len(JOINT_NAMES)
        assert sim.services["ALRobotPosture"].getPosture() == "StandInit"
        motion.rest()
        assert motion.robotIsWakeUp() is False
        assert motion.getStiffnesses("Body") == [0.0] * len(JOINT_NAMES)
        assert motion.getAngles("Body", True) == pytest.approx(
            list(NAO_V6.posture("Stand")), abs=1e-6
        )
    finally:
        sim.stop()


def test_blocking_angle_interpolation_waits_with_the_tick_thread():
    sim = SimulatedNao(cycle=CYCLE).start()
    try:
        motion = sim.services["ALMotion"]
        motion.setStiffnesses("Head", 1.0)
        motion.angleInterpolation("HeadYaw", 0.3, 0.2, True)
        assert motion.getAngles("HeadYaw", True) == pytest.approx([0.3])
    finally:
        sim.stop()


def test_sensors_and_memory_keys(awake, clock):
    awake.call("ALMotion.setAngles", ["HeadYaw", 0.25, 1.0])
    advance(awake, clock, 0.5)
    key = "Device/SubDeviceList/HeadYaw/Position/Sensor/Value"
    assert awake.call("ALMemory.getData", [key]) == pytest.approx(0.25)
    assert awake.call(
        "ALMemory.getListData",
        [["Device/SubDeviceList/HeadYaw/Hardness/Actuator/Value", "robotHasFallen"]],
    ) == [1.0, False]
    with pytest.raises(RemoteError, match="ALMemory::getData\n\tkey 'Nope' does not exist"):
        awake.call("ALMemory.getData", ["Nope"])


def test_freeze_sensors_fault(awake, clock):
    awake.call("MockRobot.injectFault", ["freeze_sensors", {}])
    frozen = sensed(awake, "HeadYaw")
    awake.call("ALMotion.setAngles", ["HeadYaw", 0.5, 1.0])
    advance(awake, clock, 0.5)
    assert sensed(awake, "HeadYaw") == frozen
    key = "Device/SubDeviceList/HeadYaw/Position/Sensor/Value"
    assert awake.call("ALMemory.getData", [key]) == frozen
    assert awake.call("ALMotion.getAngles", ["HeadYaw", False]) == pytest.approx([0.5])
    awake.call("MockRobot.clearFaults", [])
    assert sensed(awake, "HeadYaw") == pytest.approx(0.5)


def test_fall_fault(awake, clock):
    awake.call("MockRobot.injectFault", ["fall", {}])
    assert awake.call("ALMotion.getStiffnesses", ["Body"]) == [0.0] * len(JOINT_NAMES)
    assert awake.call("ALMotion.robotIsWakeUp", []) is False
    assert awake.call("ALMemory.getData", ["robotHasFallen"]) is True
    assert awake.call("ALRobotPosture.getPosture", []) == "Unknown"
    awake.call("ALMotion.setAngles", ["HeadYaw", 0.5, 1.0])
    advance(awake, clock, 0.5)
    assert sensed(awake, "HeadYaw") == 0.0  # no stiffness: nothing moves


def test_refuse_calls_fault(awake):
    awake.call("MockRobot.injectFault", ["refuse_calls", {"methods": ["ALMotion.setAngles"]}])
    with pytest.raises(RemoteError) as info:
        awake.call("ALMotion.setAngles", ["HeadYaw", 0.5, 1.0])
    assert info.value.message == (
        "ALMotion::setAngles\n\tcall refused (fault injected by MockRobot.injectFault)"
    )
    assert awake.call("ALMotion.getAngles", ["HeadYaw", False]) == [0.0]  # not executed
    assert awake.call("MockRobot.getFaults", [])["refuse_calls"]["methods"] == [
        "ALMotion.setAngles"
    ]
    log = awake.call("MockRobot.getCommandLog", [])
    motion_calls = [e["method"] for e in log if e["method"].startswith("ALMotion.")]
    assert motion_calls[-2:] == ["ALMotion.setAngles", "ALMotion.getAngles"]


def test_latency_fault_delays_calls(awake, monkeypatch):
    import time
    from types import SimpleNamespace

    import nao_duet.robot.mock.simulator

    slept: list[float] = []  # a spy for the simulator's sleep: the delays it asked for
    monkeypatch.setattr(
        nao_duet.robot.mock.simulator,
        "time",
        SimpleNamespace(monotonic=time.monotonic, sleep=slept.append),
    )
    awake.call("MockRobot.injectFault", ["latency", {"seconds": 0.05}])
    assert slept == []
    assert awake.call("ALMotion.getAngles", ["HeadYaw", True]) == [0.0]
    assert slept == [0.05]  # the call was held for the fault's 0.05 s, once
    assert awake.call("MockRobot.getFaults", []) == {"latency": {"seconds": 0.05, "methods": None}}


@pytest.mark.parametrize(
    ("kind", "params", "match"),
    [
        ("earthquake", {}, "unknown fault kind 'earthquake'; known: latency"),
        ("latency", {"seconds": -1}, r"seconds must be in \[0, 60\]"),
        ("latency", {"sec": 1}, "unknown parameter"),
        ("drop_connections", {"after_calls": 0}, "after_calls must be an integer >= 1"),
        ("refuse_calls", [], "params must be a map"),
    ],
)
def test_bad_fault_requests(sim, kind, params, match):
    with pytest.raises(ArgumentError, match=match):
        sim.call("MockRobot.injectFault", [kind, params])


def test_command_log_records_every_call_with_its_arrival_time(sim, clock):
    sim.call("ALMotion.getAngles", ["Head", True])
    clock.t += 0.5
    sim.services["ALMotion"].setAngles("HeadYaw", 0.1, 0.5)
    sim.call("MockRobot.getViolations", [])  # reading the record is not logged
    log = sim.call("MockRobot.getCommandLog", [])
    assert [(e["method"], e["params"], e["t"], e["kind"]) for e in log] == [
        ("ALMotion.getAngles", ["Head", True], 100.0, "local"),
        ("ALMotion.setAngles", ["HeadYaw", 0.1, 0.5], 100.5, "local"),
    ]
    assert sim.call("MockRobot.getCommandLog", [log[1]["seq"]]) == log[1:]
    sim.call("MockRobot.reset", [])
    assert sim.call("MockRobot.getCommandLog", []) == []


def test_limits_and_names(sim):
    limits = sim.call("ALMotion.getLimits", ["HeadYaw"])
    j = NAO_V6.joint("HeadYaw")
    assert limits == [[j.lower, j.upper, j.max_velocity, j.max_torque]]
    assert len(sim.call("ALMotion.getLimits", ["Body"])) == len(JOINT_NAMES)
    assert sim.call("ALMotion.getBodyNames", ["Body"]) == list(JOINT_NAMES)
    assert sim.call("ALMotion.getJointNames", ["LLeg"]) == list(NAO_V6.expand("LLeg"))
    assert sim.call("ALMotion.getBodyNames", ["Chains"]) == ["Head", "LArm", "LLeg", "RLeg", "RArm"]
    assert sim.call("ALMotion.getMotionCycleTime", []) == 12
    names, values = sim.call("ALMotion.getRobotConfig", [])
    assert len(names) == len(values) and "Model Type" in names
    assert "HeadYaw" in sim.call("ALMotion.getSummary", [])


def test_kill_all_stops_motion_where_it_is(awake, clock):
    awake.call("ALMotion.setAngles", ["HeadYaw", 1.0, 0.1])
    advance(awake, clock, 0.12)
    awake.call("ALMotion.killAll", [])
    here = sensed(awake, "HeadYaw")
    advance(awake, clock, 0.5)
    assert sensed(awake, "HeadYaw") == pytest.approx(here, abs=1e-9)


def test_record_file_holds_calls_and_violations(tmp_path, clock):
    path = tmp_path / "rec.msgpack"
    sim = SimulatedNao(clock=clock, record=str(path))
    sim.call("ALMotion.setAngles", ["HeadYaw", 9.0, 1.0])
    sim.record_invalid("1.2.3.4:5", "undecodable msgpack")
    sim.stop()
    contents = read_record(path)
    assert contents.truncated_bytes == 0
    types = [r["type"] for r in contents.records]
    assert types == ["call", "violation", "invalid"]
    call, violation, invalid = contents.records
    assert call["params"] == ["HeadYaw", 9.0, 1.0] and call["t"] == 100.0
    assert violation["kind"] == "position" and violation["seq"] == call["seq"]
    assert invalid["reason"] == "undecodable msgpack"


def test_hip_slave_always_equals_master(awake, clock):
    rng = np.random.default_rng(0)
    for _ in range(20):
        awake.call("ALMotion.setAngles", ["LHipYawPitch", float(rng.uniform(-1, 0.7)), 1.0])
        advance(awake, clock, 0.05)
        lhyp, rhyp = awake.call("ALMotion.getAngles", [["LHipYawPitch", "RHipYawPitch"], True])
        assert lhyp == rhyp


def test_command_log_pages(sim):
    for i in range(7):
        sim.call("ALMotion.getAngles", ["HeadYaw", i % 2 == 0])
    seen, since = [], 0
    while page := sim.call("MockRobot.getCommandLog", [since, 3]):
        assert len(page) <= 3
        seen += page
        since = page[-1]["seq"] + 1
    assert seen == sim.call("MockRobot.getCommandLog", [])
    assert len(seen) == 7
    with pytest.raises(ArgumentError, match="maxEntries must be an int >= 0"):
        sim.call("MockRobot.getCommandLog", [0, -1])


def test_stiffness_interpolation_shapes(sim, clock):
    sim.call("ALMotion.stiffnessInterpolation", ["HeadYaw", [0.5, 1.0], [1.0, 2.0]])
    sim.call("ALMotion.stiffnessInterpolation", ["LArm", 0.8, 1.0])
    advance(sim, clock, 1.0)
    assert sim.call("ALMotion.getStiffnesses", ["HeadYaw"]) == pytest.approx([0.5], abs=0.01)
    advance(sim, clock, 1.2)
    assert sim.call("ALMotion.getStiffnesses", ["HeadYaw"]) == [1.0]
    assert sim.call("ALMotion.getStiffnesses", ["LArm"]) == [0.8] * 6
    with pytest.raises(ArgumentError, match="needs one entry per joint"):
        sim.call("ALMotion.stiffnessInterpolation", ["Head", [[1.0], [1.0], [1.0]], 1.0])
    with pytest.raises(RemoteError, match="positive and increasing"):
        sim.call("ALMotion.stiffnessInterpolation", ["Head", 1.0, [[1.0], [-1.0]]])
    assert sim.call("ALMotion.getStiffnesses", ["HeadPitch"]) == [0.0]  # nothing applied


def test_angle_interpolation_shared_trajectory_for_a_chain(awake, clock):
    awake.call("ALMotion.angleInterpolation", ["Head", [0.1, 0.2, 0.3], [0.5, 1.0, 1.5], True])
    advance(awake, clock, 1.6)
    assert awake.call("ALMotion.getAngles", ["Head", True]) == pytest.approx([0.3, 0.3])


def test_memory_log_is_bounded_and_the_record_file_keeps_everything(tmp_path, clock):
    path = tmp_path / "rec.msgpack"
    sim = SimulatedNao(clock=clock, log_capacity=10, record=str(path))
    for _ in range(100):
        sim.call("ALMotion.setAngles", ["HeadYaw", 9.0, 1.0])  # a violation every time
    info = sim.call("MockRobot.getLogInfo", [])
    assert (info["calls"], info["logged"]) == (101, 10)  # getLogInfo is numbered, not kept
    assert (info["violations"], info["violations_kept"]) == (100, 10)
    assert [e["seq"] for e in sim.call("MockRobot.getCommandLog", [])] == list(range(91, 101))
    sim.stop()
    records = read_record(path).records
    assert sum(r["type"] == "call" for r in records) == 100
    assert sum(r["type"] == "violation" for r in records) == 100


def test_a_reset_records_a_tick_that_still_fails(monkeypatch):
    # Every run starts with MockRobot.reset: a judge still broken must still say so.
    from threads import wait_for

    nao, _ = _with_a_broken_tick(monkeypatch)
    nao.start()
    try:
        wait_for(lambda: kinds(nao), what="the first record")
        nao.call("MockRobot.reset", [])
        wait_for(lambda: kinds(nao), what="the record after the reset")
    finally:
        nao.stop()
    assert [k for k, _ in kinds(nao)] == ["simulator_error"]


@pytest.mark.parametrize(
    ("method", "params", "what"),
    [
        ("ALMotion.angleInterpolation", ["HeadYaw", [0.5], [1e308], True], "keyframe time"),
        ("ALMotion.stiffnessInterpolation", ["HeadYaw", [0.5], [1e308]], "stiffness time"),
        ("ALMotion.angleInterpolationWithSpeed", ["HeadYaw", [0.5], 1e-300], "1e-300"),
        ("ALMotion.angleInterpolationWithSpeed", ["HeadYaw", [0.5], 5e-324], "inf s"),
    ],
)
def test_motions_longer_than_the_bound_are_refused_before_anything_moves(
    awake, clock, method, params, what
):
    # Before: the plan was installed (the joint frozen on a 1e308 s path) and a served
    # call failed with InternalError: OverflowError from the wait's timestamp.
    with pytest.raises(RemoteError, match=rf"would last .*{what}.*longest is 3600 s") as info:
        awake.call(method, params)
    assert info.value.type_name == "RuntimeError"
    awake.call("ALMotion.setAngles", ["HeadYaw", 0.3, 1.0])
    advance(awake, clock, 0.5)
    assert sensed(awake, "HeadYaw") == pytest.approx(0.3)  # no plan holds it
    assert awake.call("ALMotion.getStiffnesses", ["HeadYaw"]) == [1.0]


def test_a_posture_at_a_vanishing_speed_is_refused_before_stiffening(sim):
    with pytest.raises(RemoteError, match=r"would last .* at maxSpeedFraction 1e-300"):
        sim.call("ALRobotPosture.goToPosture", ["StandZero", 1e-300])
    assert sim.call("ALMotion.robotIsWakeUp", []) is False
    assert sim.call("ALMotion.getStiffnesses", ["Body"]) == [0.0] * len(JOINT_NAMES)


def test_tick_failures_are_recorded_once_each_and_boundedly(sim):
    for k in range(500):  # a failure whose message changes every tick
        sim._record_tick_failure(ValueError(f"at tick {k}"))
    kinds = [v["detail"] for v in sim.call("MockRobot.getViolations", [])]
    assert len(kinds) == 65
    assert kinds[-1] == "the simulator's tick failed in more than 64 ways"
