"""Issue 16's ways around the shim's safety net, each tried by a direct client.

The shim runs in this process on a real loopback socket; its NAOqi calls go to a
simulated NAO, whose own record of violations is the judge (never the shim's counters).
"""

from __future__ import annotations

import logging
import socket
import subprocess
import sys
import threading
import time

import pytest
from nao_duet.robot.exceptions import RemoteError, RobotError
from nao_duet.robot.joints import NAO_V6
from nao_duet.robot.session import Session
from nao_duet.robot.shim import SHIM_PROGRAM
from nao_duet.robot.shim.harness import shim_url
from threads import HANG_GUARD_S, in_thread, wait_for

pytestmark = pytest.mark.integration


def connect(shim, timeout: float = 10.0) -> Session:
    return Session(timeout=timeout).connect(shim_url(shim))


def violations(sim, kind: str | None = None) -> list[dict]:
    found = sim.call("MockRobot.getViolations", [0])
    return [v for v in found if kind is None or v["kind"] == kind]


# ------------------------------------------------------------ 1. the velocity reference


@pytest.mark.parametrize("policy", ["clamp", "refuse"])
@pytest.mark.parametrize("stop", ["killAll", "stopMove"])
def test_a_stop_between_two_commands_does_not_reset_the_velocity_check(
    sim, start_shim, stop, policy
):
    # Before: 297 of 300 steps (killAll) and 118 of 120 (stopMove) recorded too fast.
    shim = start_shim("--policy", policy)
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        refused = 0
        for k in range(40):
            try:
                motion.setAngles("HeadYaw", 2.0 if k % 2 else -2.0, 1.0)
            except RemoteError as exc:
                assert exc.type_name == "SafetyRefused"
                refused += 1
            session.call(f"ALMotion.{stop}")
            time.sleep(0.012)
        status = session.call("Shim.getStatus")
    assert violations(sim, "velocity") == []
    # Most of the 40 steps are cut (clamp) or refused; a refused one lets time pass, so
    # a later step may be within reach again.
    if policy == "clamp":
        assert status["clamps"]["HeadYaw"]["velocity"] >= 20
    else:
        assert refused >= 20


@pytest.mark.parametrize("call", ["wakeUp", "angleInterpolationWithSpeed"])
def test_the_end_of_another_clients_blocking_motion_does_not_reset_the_velocity_check(
    sim, start_shim, call
):
    # Before: steps up to 3.96 times too fast right after another client's motion ended.
    shim = start_shim()
    params = {"wakeUp": [], "angleInterpolationWithSpeed": ["LShoulderPitch", 0.8, 0.2]}[call]
    with connect(shim) as streaming, connect(shim) as other:
        motion = streaming.service("ALMotion")
        motion.wakeUp()
        done = threading.Event()

        def move_again_and_again():
            while not done.wait(0.1):
                other.call(f"ALMotion.{call}", *params)
                params[1:2] = [1.6 - params[1]] if params else []

        mover = threading.Thread(target=move_again_and_again)
        mover.start()
        try:
            for k in range(200):
                try:
                    motion.setAngles("HeadYaw", 2.0 if k % 2 else -2.0, 1.0)
                except RemoteError as exc:  # the head is in the other client's motion
                    assert exc.type_name in ("SafetyRefused", "WatchdogActive"), exc
                time.sleep(0.012)
        finally:
            done.set()
            mover.join(30)
        moves = [e for e in sim.call("MockRobot.getCommandLog", [0]) if e["method"].endswith(call)]
    assert len(moves) >= 3
    assert violations(sim, "velocity") == []


# ------------------------------------------------ 2. trajectories start where joints are


def test_an_interpolation_is_checked_from_where_the_joint_is(sim, start_shim):
    # Before: "keyframe 0 needs 100 rad/s" in 40 of 40 tries, up to 26.8 times the limit.
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        outcomes = []
        for k in range(10):
            target = -2.0 if k % 2 == 0 else 2.0
            time.sleep(0.6)
            motion.setAngles("HeadYaw", target, 1.0)
            try:
                motion.angleInterpolation("HeadYaw", [target], [0.02], True)
                outcomes.append("forwarded")
            except RemoteError as exc:
                assert exc.type_name == "SafetyRefused", exc
                assert "HeadYaw" in exc.message
                outcomes.append("refused")
    assert violations(sim, "velocity") == []
    assert outcomes.count("refused") >= 1


HEAD_YAW_SPEED = NAO_V6.joint("HeadYaw").max_velocity
SLOW_TARGET, SLOW_FRACTION = 0.18, 0.02
"""A first step within the velocity window (0.186 rad), at 0.149 rad/s: 1.2 s to go."""


def _first_keyframe_away_from(motion, target: float, seconds: float) -> float:
    """A first keyframe [rad] at ``seconds`` just reachable at max velocity from the
    measured HeadYaw, on the side away from ``target``: from anywhere nearer the target
    (where the joint goes on to while the call is on its way) it is too fast."""
    measured = motion.getAngles("HeadYaw", True)[0]
    away = -1.0 if target > measured else 1.0
    return measured + away * HEAD_YAW_SPEED * seconds * (1 - 1e-5)


def _set_angles_taken_late(sim, motion, joint: str, value: float, fraction: float, seconds: float):
    """``setAngles`` that the simulated NAO takes ``seconds`` [s] late, after the shim's
    call to it timed out: the client sees a TimeoutError, NAOqi has the target anyway."""
    sim.call(
        "MockRobot.injectFault",
        ["latency", {"seconds": seconds, "methods": ["ALMotion.setAngles"]}],
    )
    with pytest.raises(RemoteError) as info:
        motion.setAngles(joint, value, fraction)
    assert info.value.type_name == "TimeoutError"
    sim.call("MockRobot.clearFaults", [])


def _outcome(send, *named: str) -> str:
    """Send one command (``send()``): "forwarded", "refused" when the shim refused it
    naming every one of ``named``, or else what the refusal said."""
    try:
        send()
    except RemoteError as exc:
        assert exc.type_name == "SafetyRefused", exc
        if all(n in exc.message for n in named):
            return "refused"
        return f"refused without naming {', '.join(named)}: {exc.message}"
    return "forwarded"


def _assert_clamped_or_refused(sim, policy: str, outcome: str, clamps, joint: str, kind: str):
    """The simulated NAO recorded no violation, and the shim clamped ``joint`` (``kind``)
    under the clamp policy or refused the command under the refuse policy."""
    found = violations(sim)
    assert found == [], str(found)
    if policy == "clamp":
        assert clamps.get(joint, {}).get(kind, 0) >= 1
    else:
        assert outcome == "refused"


def _interpolate_from_a_moving_joint(session, target: float) -> str:
    """HeadYaw on its slow way to ``target``: an angleInterpolation whose first keyframe
    is only just reachable from the measured angle; how the shim answered it."""
    motion = session.service("ALMotion")
    wait_for(lambda: motion.getAngles("HeadYaw", True)[0] > 0.02, what="HeadYaw to move")
    first = _first_keyframe_away_from(motion, target, 0.15)
    try:
        motion.angleInterpolation("HeadYaw", [first], [0.15], True)
    except RemoteError as exc:
        assert exc.type_name == "SafetyRefused", exc
        if "HeadYaw is measured at" in exc.message and f"{target:.6g}" in exc.message:
            return "refused"
        return f"refused without naming the target: {exc.message}"
    clamps = session.call("Shim.getStatus")["clamps"]
    return "clamped" if clamps.get("HeadYaw", {}).get("velocity", 0) >= 1 else "forwarded"


@pytest.mark.parametrize("policy", ["clamp", "refuse"])
def test_an_interpolation_from_a_joint_heading_for_an_unanswered_command(sim, start_shim, policy):
    # A setAngles whose answer never came (the shim's call timed out) may have been taken:
    # NAOqi took it late here, and HeadYaw went on to it at 0.75 rad/s. Before: the shim
    # knew only its last answered command and the measured angle, so a first keyframe
    # just reachable from there went through: 7.46 rad/s needed more than that from where
    # the joint had got to when the call arrived (a velocity violation, 10 of 10 runs).
    shim = start_shim("--call-timeout", "0.1", "--policy", policy)
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        _set_angles_taken_late(sim, motion, "HeadYaw", SLOW_TARGET, SLOW_FRACTION, 0.3)
        outcome = _interpolate_from_a_moving_joint(session, SLOW_TARGET)
    assert violations(sim) == []
    assert outcome == ("clamped" if policy == "clamp" else "refused")


PITCH_LATE = -0.9
"""RAnklePitch [rad] of a setAngles taken late: RAnkleRoll's range there ends at 0.158."""


@pytest.mark.parametrize("policy", ["clamp", "refuse"])
def test_a_coupled_command_while_its_pair_heads_for_an_unanswered_target(sim, start_shim, policy):
    # A setAngles(RAnklePitch, -0.9) whose answer never came was taken late; then
    # setAngles(RAnkleRoll, 0.35), in range at the last answered pitch. Before: the shim
    # checked the roll only there, so the pair's targets left the table where the pitch
    # was going (a coupled_position violation). The roll must be in range over every
    # pitch the joint may still be moving to.
    shim = start_shim("--call-timeout", "0.1", "--policy", policy)
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        before = motion.getAngles("RAnklePitch", True)[0]
        motion.setAngles("RAnklePitch", before, 0.05)  # answered: the velocity reference
        time.sleep(0.3)  # so that the step to -0.9 is within max velocity
        _set_angles_taken_late(sim, motion, "RAnklePitch", PITCH_LATE, 0.05, 0.3)
        wait_for(
            lambda: motion.getAngles("RAnklePitch", True)[0] < before - 0.02,
            what="RAnklePitch to move",
        )
        outcome = _outcome(
            lambda: motion.setAngles("RAnkleRoll", 0.35, 0.1), "RAnkleRoll", f"{PITCH_LATE:.6g}"
        )
        clamps = session.call("Shim.getStatus")["clamps"]
    _assert_clamped_or_refused(sim, policy, outcome, clamps, "RAnkleRoll", "coupled")


PITCH_OVERTAKEN = -0.75
"""RAnklePitch [rad] of a setAngles answered while an earlier one (to -0.9) is still on its
way: RAnkleRoll's range ends at 0.32 there, at 0.158 at -0.9."""


@pytest.mark.parametrize("policy", ["clamp", "refuse"])
def test_a_timed_out_command_that_reaches_naoqi_after_a_later_one_still_counts(
    sim, start_shim, policy
):
    # setAngles(RAnklePitch, -0.9) times out (--call-timeout 0.1) and NAOqi takes it 0.6 s
    # late, after setAngles(RAnklePitch, -0.75), which is answered at once; then
    # setAngles(RAnkleRoll, 0.28), in range at -0.75. Before: the answer to -0.75 made the
    # shim drop what the timed-out call may still do, and when it arrived the pitch went
    # to -0.9 with the roll at 0.28 (a coupled_position violation). Its possible target
    # counts until its own late answer has come.
    shim = start_shim("--call-timeout", "0.1", "--policy", policy)
    pitch = NAO_V6.index("RAnklePitch")
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        before = motion.getAngles("RAnklePitch", True)[0]
        motion.setAngles("RAnklePitch", before, 0.05)  # answered: the velocity reference
        time.sleep(0.3)  # so that the steps to -0.9 and -0.75 are within max velocity
        _set_angles_taken_late(sim, motion, "RAnklePitch", PITCH_LATE, 0.05, 0.6)
        motion.setAngles("RAnklePitch", PITCH_OVERTAKEN, 0.05)  # NAOqi takes it first
        outcome = _outcome(
            lambda: motion.setAngles("RAnkleRoll", 0.28, 0.1), "RAnkleRoll", f"{PITCH_LATE:.6g}"
        )
        clamps = session.call("Shim.getStatus")["clamps"]
        wait_for(
            lambda: abs(sim.snapshot()["target"][pitch] - PITCH_LATE) < 1e-9,
            what="the timed-out setAngles to reach the simulated NAO",
        )
    _assert_clamped_or_refused(sim, policy, outcome, clamps, "RAnkleRoll", "coupled")


def test_a_motion_that_fails_late_keeps_the_other_joints_commands(sim, start_shim):
    # Another client's angleInterpolation of LShoulderPitch times out (NAOqi takes it 1 s
    # late, --motion-timeout 0.3) while this client streams HeadYaw from 0 to 1.5 rad.
    # Before: the failed motion put back the safety net as it was at its check, the yaw's
    # velocity reference too (0 rad, 0.5 s old), and -1.5 went through: a 3 rad step from
    # the 1.5 NAOqi had (a velocity violation).
    shim = start_shim("--motion-timeout", "0.3")
    with connect(shim) as session, connect(shim) as other:
        motion = session.service("ALMotion")
        motion.wakeUp()
        sim.call(
            "MockRobot.injectFault",
            ["latency", {"seconds": 1.0, "methods": ["ALMotion.angleInterpolation"]}],
        )
        thread, box = in_thread(
            lambda: other.service("ALMotion").angleInterpolation(
                "LShoulderPitch", [1.2], [0.2], True
            )
        )
        wait_for(lambda: shim.gateway.safety.busy, what="the interpolation to start")
        yaw = 0.0
        while thread.is_alive():
            yaw = min(1.5, yaw + 0.04)  # 3.3 rad/s: within max velocity
            motion.setAngles("HeadYaw", yaw, 1.0)
            time.sleep(0.012)
        thread.join(HANG_GUARD_S)
        assert "TimeoutError" in str(box.get("error")), box
        sim.call("MockRobot.clearFaults", [])
        try:
            motion.setAngles("HeadYaw", -1.5, 1.0)
        except RemoteError as exc:
            assert exc.type_name == "SafetyRefused", exc
        session.call("Shim.release")  # the stream's end: no watchdog
        clamps = session.call("Shim.getStatus")["clamps"]
    assert clamps.get("HeadYaw", {}).get("velocity", 0) >= 1
    found = violations(sim)
    assert found == [], str(found)


class _SlowKillAll:
    """The simulated NAO's backend, but NAOqi's answer to killAll comes 0.3 s late."""

    def __init__(self, backend) -> None:
        self.backend, self.name = backend, backend.name

    def bind(self, service: str, method: str):
        call = self.backend.bind(service, method)
        if method != "killAll":
            return call

        def slow(args, timeout):
            result = call(args, timeout)
            time.sleep(0.3)
            return result

        return slow

    def close(self) -> None:
        self.backend.close()


def test_a_command_sent_while_killall_is_answered_stays_where_the_joint_heads(sim):
    # Before: killAll was forwarded outside the motion lock, and the stop then made the
    # shim forget every joint's last command. A setAngles taken between NAOqi's stop and
    # its answer was forgotten too: HeadYaw went on to 1.5 rad while the shim took the
    # measured angle for its base, and a first keyframe just reachable from there needed
    # more than max velocity from where the joint was (a velocity violation).
    from nao_duet.robot.shim.harness import SimulatedNaoBackend, start_shim_in_thread

    shim = start_shim_in_thread(_SlowKillAll(SimulatedNaoBackend(sim)))
    try:
        with connect(shim) as session, connect(shim) as stopper:
            session.service("ALMotion").wakeUp()
            stop = threading.Thread(target=lambda: stopper.call("ALMotion.killAll"))
            stop.start()
            time.sleep(0.1)  # NAOqi has stopped; its answer is still on its way
            session.call("ALMotion.setAngles", "HeadYaw", SLOW_TARGET, SLOW_FRACTION)
            stop.join(10.0)
            outcome = _interpolate_from_a_moving_joint(session, SLOW_TARGET)
    finally:
        shim.stop()
    assert violations(sim) == []
    assert outcome == "clamped"


def test_an_interpolation_after_a_posture_whose_answer_never_came(sim, start_shim):
    # A goToPosture the shim gave up on (its motion timeout) goes on: LShoulderPitch on
    # its way from StandInit's 1.40 rad to StandZero's 0 at 0.40 rad/s. Before: the shim
    # re-read the base and forgot where the posture takes the joint, so a first keyframe
    # just reachable from the measured angle, away from 0, went through too fast.
    shim = start_shim("--motion-timeout", "1.0")
    speed = NAO_V6.joint("LShoulderPitch").max_velocity
    with connect(shim, timeout=30.0) as session:
        motion = session.service("ALMotion")
        with pytest.raises(RemoteError) as info:
            session.call("ALRobotPosture.goToPosture", "StandZero", 0.05)
        assert info.value.type_name == "TimeoutError"
        measured = motion.getAngles("LShoulderPitch", True)[0]
        assert 0.3 < measured < 1.3  # on its way
        first = measured + speed * 0.1 * (1 - 1e-5)  # below its 2.09 rad limit
        motion.angleInterpolation("LShoulderPitch", [first], [0.1], True)
        clamps = session.call("Shim.getStatus")["clamps"]
    assert violations(sim) == []
    assert clamps.get("LShoulderPitch", {}).get("velocity") == 1


def _head_pitch_outcome(session, pitch: float, fraction: float) -> str:
    """``setAngles(HeadPitch, pitch, fraction)``: how the shim answered it."""
    try:
        session.service("ALMotion").setAngles("HeadPitch", pitch, fraction)
    except RemoteError as exc:
        assert exc.type_name == "SafetyRefused", exc
        return "refused" if "HeadPitch" in exc.message else f"refused: {exc.message}"
    clamps = session.call("Shim.getStatus")["clamps"]
    return "clamped" if clamps.get("HeadPitch", {}).get("coupled", 0) >= 1 else "forwarded"


LIMP_YAW = 1.631
"""HeadYaw [rad] an interpolation leaves as NAOqi's target while the head is limp: the
HeadPitch table ends at 0.224 there and at 0.200 at 1.527, on the way."""


@pytest.mark.parametrize("policy", ["clamp", "refuse"])
def test_a_coupled_command_beside_a_limp_joint_that_keeps_its_interpolation_target(
    sim, start_shim, policy
):
    # The head limp (allowed), then angleInterpolation(HeadYaw, 1.631): answered, but the
    # joint stayed at 0 and NAOqi keeps 1.631 as its target, where it goes once stiff
    # again. Before: the shim re-read the base at the motion's end, took the measured 0
    # for where the yaw is and heads, and let HeadPitch 0.3 through, where the table at
    # the yaw's target ends at 0.224 (a coupled_position violation; the fuzz with the
    # catch-up on, about 1 run in 16).
    shim = start_shim("--policy", policy)
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        motion.setStiffnesses("Head", 0.0)
        motion.angleInterpolation("HeadYaw", [LIMP_YAW], [0.5], True)
        assert abs(motion.getAngles("HeadYaw", True)[0]) < 0.01  # limp: it never moved
        outcome = _head_pitch_outcome(session, 0.3, 0.1)
        motion.setStiffnesses("Head", 1.0)  # the yaw now goes on to its target
        wait_for(
            lambda: motion.getAngles("HeadYaw", True)[0] > LIMP_YAW - 1e-3,
            what="HeadYaw to reach its target",
        )
    found = violations(sim)
    assert found == [], str(found)
    assert outcome == ("clamped" if policy == "clamp" else "refused")


def test_a_first_keyframe_of_a_joint_that_keeps_its_interpolation_target_while_limp(
    sim, start_shim
):
    # The left arm limp, angleInterpolation(LElbowRoll, -1.5): answered, the joint still
    # where it was; stiff again, it goes on to -1.5. Before: the shim took only the
    # measured angle for where the joint is, so a first keyframe just reachable from
    # there, away from -1.5, went through too fast (keyframe 0 at 6.8-7.0 rad/s against
    # 6.47: the class of the qi fuzz's 7.61 rad/s, whose own cause is the next test's).
    shim = start_shim()
    speed = NAO_V6.joint("LElbowRoll").max_velocity
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        start = motion.getAngles("LElbowRoll", True)[0]
        motion.setStiffnesses("LArm", 0.0)
        motion.angleInterpolation("LElbowRoll", [-1.5], [0.5], True)
        motion.setStiffnesses("LArm", 1.0)
        wait_for(
            lambda: motion.getAngles("LElbowRoll", True)[0] < start - 0.05,
            what="LElbowRoll to move",
        )
        measured = motion.getAngles("LElbowRoll", True)[0]
        first = measured + speed * 0.05 * (1 - 1e-5)  # away from -1.5
        outcome = _outcome(
            lambda: motion.angleInterpolation("LElbowRoll", [first], [0.05], True),
            "may still be moving to -1.5 rad",
        )
        clamps = session.call("Shim.getStatus")["clamps"]
    found = violations(sim)
    assert found == [], str(found)
    assert outcome == "refused" or clamps.get("LElbowRoll", {}).get("velocity") == 1


REST_ELBOW = -1.5
"""LElbowRoll [rad] where the left arm is when it goes limp, before a whole-body rest()."""


@pytest.mark.parametrize("route", ["legs limp", "crouched"])
def test_a_first_keyframe_of_a_joint_limp_before_a_whole_body_rest(sim, start_shim, route):
    # rest() sends the joints to NAOqi's rest posture, whose values the shim does not have;
    # a joint limp before it keeps that posture (or its own last target) as NAOqi's
    # target and goes there once stiff again. The power rules refuse rest() on a standing
    # robot with stiff legs; the allowed routes: legs already limp (the simulated NAO's
    # rest then sets the limp arm's target to its rest posture, Stand's -0.59 rad), or
    # crouched (it rests where it is: the limp arm keeps the interpolation target it never
    # reached). Before: the shim took the rest's answer for "every joint is where it is
    # and heads nowhere", so a first keyframe just reachable from the measured angle,
    # away from where the elbow was going, went through too fast.
    shim = start_shim()
    elbow = NAO_V6.joint("LElbowRoll")
    with connect(shim, timeout=30.0) as session:
        motion = session.service("ALMotion")
        if route == "crouched":
            motion.wakeUp()
            crouch = {"LHipPitch": -0.8, "RHipPitch": -0.8, "LKneePitch": 1.9, "RKneePitch": 1.9}
            motion.angleInterpolationWithSpeed(list(crouch), list(crouch.values()), 0.5)
            motion.setStiffnesses("LArm", 0.0)
            motion.angleInterpolation("LElbowRoll", [REST_ELBOW], [0.5], True)  # never moves
            sign, moved = -1.0, 0.05  # from StandInit's -1.05 down to -1.5, at max velocity
        else:  # the robot as powered up: StandInit, every joint limp
            motion.setStiffnesses("LArm", 1.0)
            motion.angleInterpolationWithSpeed("LElbowRoll", REST_ELBOW, 1.0)
            motion.setStiffnesses("LArm", 0.0)
            # up to -0.59 at 0.3 of max velocity: far enough from -1.5 that the keyframe
            # away from it stays in the joint's range
            sign, moved = 1.0, 0.35
        motion.rest()
        assert max(leg_stiffness(sim)) == 0.0
        start = motion.getAngles("LElbowRoll", True)[0]
        motion.setStiffnesses("LArm", 1.0)  # no wakeUp, no posture: it goes to its target
        wait_for(
            lambda: sign * (motion.getAngles("LElbowRoll", True)[0] - start) > moved,
            what="LElbowRoll to move",
        )
        measured = motion.getAngles("LElbowRoll", True)[0]
        first = measured - sign * elbow.max_velocity * 0.05 * (1 - 1e-5)  # away from it
        assert elbow.lower < first < elbow.upper
        before = _velocity_clamps(session, "LElbowRoll")
        outcome = _outcome(lambda: motion.angleInterpolation("LElbowRoll", [first], [0.05], True))
        clamped = _velocity_clamps(session, "LElbowRoll") - before
    found = violations(sim)
    assert found == [], str(found)
    assert outcome == "refused" or clamped == 1


@pytest.mark.parametrize("policy", ["clamp", "refuse"])
def test_a_coupled_command_beside_a_joint_limp_before_a_whole_body_rest(sim, start_shim, policy):
    # The robot as powered up (every joint limp, so rest() cuts nothing), then rest(): the
    # simulated NAO sets every target to its rest posture, Stand, and LAnkleRoll keeps
    # Stand's -0.107 as its target while it stays limp at 0. Then only LAnklePitch is
    # stiffened and sent to -1.1, where the roll's range ends at -0.083. Before: the shim
    # checked the roll where it was measured (0), in range there, and the pitch went on
    # beside the roll's target (a coupled_position violation).
    shim = start_shim("--policy", policy)
    with connect(shim, timeout=30.0) as session:
        motion = session.service("ALMotion")
        motion.rest()
        motion.setStiffnesses("LAnklePitch", 1.0)
        outcome = _outcome(
            lambda: motion.angleInterpolationWithSpeed("LAnklePitch", -1.1, 0.3), "LAnkleRoll"
        )
        clamps = session.call("Shim.getStatus")["clamps"]
    _assert_clamped_or_refused(sim, policy, outcome, clamps, "LAnkleRoll", "coupled")


def _velocity_clamps(session, joint: str) -> int:
    return session.call("Shim.getStatus")["clamps"].get(joint, {}).get("velocity", 0)


def test_a_first_keyframe_from_a_joint_beyond_its_range(sim, start_shim):
    # StandZero leaves LElbowRoll at 0, 0.035 rad beyond its range (-1.545 to -0.035);
    # the arm limp, a setAngles(-0.3) moves only its target. Before: the shim clipped the
    # measured angle into the range, so a first keyframe of -0.25 at 0.035 s, within reach
    # of -0.035 and -0.3, went through; from 0, where NAOqi starts, it needs 7.1 rad/s
    # against 6.47 (the fuzz over qi: keyframe 0 at 7.61 rad/s, 1 run in 12, and in the
    # same way in 3 of 12 before).
    shim = start_shim()
    with connect(shim, timeout=30.0) as session:
        motion = session.service("ALMotion")
        session.call("ALRobotPosture.goToPosture", "StandZero", 1.0)
        assert motion.getAngles("LElbowRoll", True)[0] > NAO_V6.joint("LElbowRoll").upper
        motion.setStiffnesses("LArm", 0.0)
        motion.setAngles("LElbowRoll", -0.3, 0.5)
        before = _velocity_clamps(session, "LElbowRoll")
        outcome = _outcome(lambda: motion.angleInterpolation("LElbowRoll", [-0.25], [0.035], True))
        clamped = _velocity_clamps(session, "LElbowRoll") - before
    found = violations(sim)
    assert found == [], str(found)
    assert outcome == "refused" or clamped == 1


@pytest.mark.parametrize("policy", ["clamp", "refuse"])
def test_a_coupled_command_while_its_pair_runs_through_keyframes_beyond_its_last(
    sim, start_shim, policy
):
    # Another client's angleInterpolation(HeadYaw, [1.527, 0.0]) runs; HeadPitch 0.4 is
    # in range where the yaw is measured and at its last keyframe (0.515 at 0), not at
    # the first (0.200). Before: the shim knew only the last keyframe, and the pitch went
    # to 0.4 while the yaw went on to 1.527 (a coupled_motion violation).
    shim = start_shim("--policy", policy)
    with connect(shim) as session, connect(shim) as other:
        motion = session.service("ALMotion")
        motion.wakeUp()
        motion.setAngles("HeadPitch", 0.0, 1.0)
        time.sleep(0.3)  # so that the pitch step is within max velocity
        thread, box = in_thread(
            lambda: other.service("ALMotion").angleInterpolation(
                "HeadYaw", [1.527, 0.0], [0.4, 0.8], True
            )
        )
        wait_for(lambda: shim.gateway.safety.busy, what="the interpolation to start")
        outcome = _head_pitch_outcome(session, 0.4, 1.0)
        thread.join(HANG_GUARD_S)
        assert "error" not in box, box
    found = violations(sim)
    assert found == [], str(found)
    assert outcome == ("clamped" if policy == "clamp" else "refused")


@pytest.mark.parametrize("policy", ["clamp", "refuse"])
def test_a_step_after_an_unanswered_command_is_checked_from_it_too(sim, start_shim, policy):
    # setAngles(HeadYaw, 2.0) whose answer never came (--call-timeout 0.1), taken 0.15 s
    # late; then -2.0 from the same client, 4 rad in about 0.2 s from where NAOqi's last
    # target is. Before: the velocity check measured only from the last answered command
    # (-2.0, 1 s before) and let it through (a velocity violation).
    shim = start_shim("--call-timeout", "0.1", "--policy", policy)
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        motion.angleInterpolationWithSpeed("HeadYaw", -2.0, 0.5)
        motion.setAngles("HeadYaw", -2.0, 1.0)  # answered: the velocity reference
        time.sleep(0.6)  # so that the step to 2.0 is within max velocity
        _set_angles_taken_late(sim, motion, "HeadYaw", 2.0, 1.0, 0.15)
        wait_for(lambda: motion.getAngles("HeadYaw", True)[0] > -1.9, what="HeadYaw to move")
        outcome = _outcome(lambda: motion.setAngles("HeadYaw", -2.0, 1.0), "answer never came")
        clamps = session.call("Shim.getStatus")["clamps"]
    _assert_clamped_or_refused(sim, policy, outcome, clamps, "HeadYaw", "velocity")


# ------------------------------------------------------------------------------ 3. power


def leg_stiffness(sim) -> list[float]:
    snapshot = sim.snapshot()["stiffness"]
    return [snapshot[i] for i, n in enumerate(NAO_V6.names) if NAO_V6.joint(n).chain in LEGS]


LEGS = ("LLeg", "RLeg")


@pytest.mark.parametrize(
    ("method", "params"),
    [
        ("setStiffnesses", ["Body", 0.0]),
        ("setStiffnesses", ["LLeg", [0.0] * 6]),
        ("stiffnessInterpolation", ["Body", 0.0, 0.05]),
        ("rest", []),
        ("rest", ["RLeg"]),
    ],
)
def test_a_remote_call_never_cuts_the_power_of_a_standing_robot(sim, start_shim, method, params):
    # Before: each of these was forwarded and the standing robot's legs went limp.
    shim = start_shim()
    with connect(shim) as session:
        session.call("ALMotion.wakeUp")
        with pytest.raises(RemoteError) as info:
            session.call(f"ALMotion.{method}", *params)
        assert info.value.type_name == "SafetyRefused"
        assert "crouch" in info.value.message and "--allow-power-cut" in info.value.message
        assert session.call("Shim.getStatus")["power"]["refusals"] == 1
    assert min(leg_stiffness(sim)) == 1.0
    assert violations(sim) == []


def test_arms_may_go_limp_and_a_robot_at_rest_may_be_set_to_zero(sim, start_shim):
    shim = start_shim()
    with connect(shim) as session:
        session.call("ALMotion.setStiffnesses", "Body", 0.0)  # at rest already: nothing cut
        session.call("ALMotion.wakeUp")
        session.call("ALMotion.setStiffnesses", "LArm", 0.0)
        session.call("ALMotion.rest", "RArm")
        session.call("ALMotion.setStiffnesses", "Legs", 0.7)  # lower, still above 0.5
    assert min(leg_stiffness(sim)) == pytest.approx(0.7)
    assert violations(sim) == []


def test_a_crouched_robot_may_rest(sim, start_shim):
    shim = start_shim()
    crouch = {"LHipPitch": -0.8, "RHipPitch": -0.8, "LKneePitch": 1.9, "RKneePitch": 1.9}
    with connect(shim, timeout=30.0) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        motion.angleInterpolationWithSpeed(list(crouch), list(crouch.values()), 0.5)
        motion.rest()
    assert max(leg_stiffness(sim)) == 0.0
    assert violations(sim) == []


def test_the_deploy_option_allows_cutting_the_power(sim, start_shim):
    shim = start_shim("--allow-power-cut", "always")
    with connect(shim) as session:
        session.call("ALMotion.wakeUp")
        session.call("ALMotion.setStiffnesses", "Body", 0.0)
    assert max(leg_stiffness(sim)) == 0.0
    assert {v["kind"] for v in violations(sim)} == {"power_cut_standing"}  # as documented


def test_stiffness_commands_are_refused_while_the_watchdog_recovers(sim, start_shim):
    # Before: setStiffnesses was forwarded in the middle of the watchdog's blend.
    shim = start_shim("--watchdog-min-timeout", "0.3", "--safe-speed", "0.05")
    with connect(shim, timeout=30.0) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        for _ in range(20):
            motion.setAngles("LShoulderPitch", 0.0, 1.0, _notify=True)  # StandInit: 1.4 rad
            time.sleep(0.02)
        wait_for(shim.gateway._recovering.is_set, what="the watchdog's blend")
        for method, params in (
            ("setStiffnesses", ["LArm", 0.8]),
            ("stiffnessInterpolation", ["LArm", 0.8, 0.5]),
        ):
            with pytest.raises(RemoteError) as info:
                session.call(f"ALMotion.{method}", *params)
            assert info.value.type_name == "WatchdogActive"
        wait_for(lambda: shim.gateway.watchdog_fires, timeout=30.0)
    forwarded = [e for e in sim.call("MockRobot.getCommandLog", [0]) if "tiffness" in e["method"]]
    assert forwarded == []


# --------------------------------------------------------------------- 4. exposure and token


def test_the_shim_refuses_to_listen_beyond_loopback_without_a_token(sim):
    # Before: the control script's 0.0.0.0:9560 with no token started without a word.
    done = subprocess.run(
        [sys.executable, str(SHIM_PROGRAM), "--listen", "0.0.0.0:0", "--connect-timeout", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "refusing to listen on 0.0.0.0 without a token" in done.stderr
    assert "--insecure" in done.stderr and "Traceback" not in done.stderr


def test_insecure_is_explicit_and_loud(sim, start_shim, caplog, tmp_path):
    with caplog.at_level(logging.WARNING, logger="nao_duet_shim"):
        shim = start_shim("--listen", "0.0.0.0:0", "--insecure")
    assert shim.address[0] == "0.0.0.0"
    assert sum("INSECURE" in r.getMessage() for r in caplog.records) >= 3
    token = tmp_path / "token"
    token.write_text("s3cret\n")
    token.chmod(0o600)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="nao_duet_shim"):
        start_shim("--listen", "0.0.0.0:0", "--token-file", str(token))
    assert not any("INSECURE" in r.getMessage() for r in caplog.records)


# ------------------------------------------------------------------------- 5. admission


def idle_sockets(shim, count: int) -> list[socket.socket]:
    return [socket.create_connection(shim.address, timeout=5.0) for _ in range(count)]


def test_idle_connections_do_not_lock_the_client_out(sim, start_shim):
    # Before: four idle connections (--max-clients 4, idle timeout 600 s) refused it.
    shim = start_shim()
    squatters = idle_sockets(shim, 4)
    try:
        time.sleep(1.2)
        with connect(shim) as session:
            assert session.call("Shim.getStatus")["policy"] == "clamp"
    finally:
        for s in squatters:
            s.close()


def test_connections_without_the_token_never_take_the_clients_place(sim, start_shim, tmp_path):
    # Before: an attacker re-opening connections that never present the token (each
    # held up to the 10 s authentication timeout) let the client in 1 time of 30.
    token = tmp_path / "token"
    token.write_text("s3cret\n")
    token.chmod(0o600)
    shim = start_shim("--token-file", str(token))
    done = threading.Event()
    opened = [0]

    def attack():
        held = []
        while not done.is_set():
            try:
                held.append(socket.create_connection(shim.address, timeout=1.0))
                opened[0] += 1
            except OSError:
                pass
            for s in held[:-20]:
                s.close()
            held = held[-20:]
            time.sleep(0.005)
        for s in held:
            s.close()

    attacker = threading.Thread(target=attack)
    attacker.start()
    successes = 0
    try:
        time.sleep(0.3)
        for _ in range(15):
            # A client that fails once retries (a loaded machine can time one attempt
            # out); before, most clients failed every attempt.
            for _attempt in range(2):
                try:
                    with connect(shim, timeout=5.0) as session:
                        session.call("Shim.authenticate", "s3cret")
                        session.call("Shim.getStatus")
                        successes += 1
                        break
                except RobotError:
                    pass
            time.sleep(0.05)
    finally:
        done.set()
        attacker.join(10)
    assert opened[0] > 100
    assert successes == 15


def test_a_client_without_the_token_is_closed_within_about_a_second(sim, start_shim, tmp_path):
    token = tmp_path / "token"
    token.write_text("s3cret\n")
    token.chmod(0o600)
    shim = start_shim("--token-file", str(token))
    (s,) = idle_sockets(shim, 1)
    s.settimeout(5.0)
    t0 = time.monotonic()
    assert s.recv(1) == b""
    assert time.monotonic() - t0 < 3.0  # the deadline is 1 s, polled every 50 ms
    s.close()


def test_a_name_list_is_capped_and_each_name_is_asked_once(sim, start_shim):
    # Before: getAngles(["Body"] * 2000, True) expanded to 52,000 names and took 1.1 s,
    # another client's 50 Hz stream went from 10 ms to 455 ms per call.
    shim = start_shim()
    with connect(shim) as session:
        motion = session.service("ALMotion")
        with pytest.raises(RemoteError) as info:
            motion.getAngles(["Body"] * 2000, True)
        assert info.value.type_name == "ArgumentError" and "limit is 64" in info.value.message
        before = len(sim.call("MockRobot.getCommandLog", [0]))
        angles = motion.getAngles(["Body"] * 64, True)
        keys = session.service("ALMemory").getListData(["robotHasFallen"] * 64)
        log = sim.call("MockRobot.getCommandLog", [0])[before:]
    body = sim.call("ALMotion.getAngles", ["Body", True])
    assert angles == pytest.approx(body * 64, abs=1e-3)
    assert keys == [False] * 64
    asked = [e["params"][0] for e in log if e["peer"] == "shim"]
    assert asked == [list(NAO_V6.names), ["robotHasFallen"]]


# ------------------------------------------------------------ 9. the end of a stream


@pytest.mark.parametrize("token", [False, True])
def test_the_normal_end_of_nao_duet_stream_is_a_clean_hand_over(
    sim, start_shim, tmp_path, capsys, token
):
    # Before: every normal end tripped the watchdog (7 of 7, "silent 0.104 s > 0.100 s").
    from nao_duet.launch.cli import main

    args = []
    if token:
        secret = tmp_path / "token"
        secret.write_text("s3cret\n")
        secret.chmod(0o600)
        args = ["--token-file", str(secret)]
    # A 0.5 s watchdog: a stall of the stream itself (this process paused for 0.1 s on a
    # loaded machine) is the watchdog's job, not this test's; the end is what is judged.
    shim = start_shim(*args, "--watchdog-min-timeout", "0.5")
    targets = tmp_path / "targets.csv"
    targets.write_text("time,HeadYaw\n0.0,0.0\n0.3,0.2\n0.6,-0.1\n")
    code = main(
        [
            "stream",
            str(targets),
            "--robot",
            shim_url(shim),
            "--wake-up",
            "--blend",
            "0.3",
            "--telemetry",
            str(tmp_path / "t.telemetry"),
            *args,
        ]
    )
    assert code == 0, capsys.readouterr().err
    time.sleep(1.5)  # three times the watchdog's timeout
    assert shim.gateway.watchdog_fires == []
    assert violations(sim) == []


def test_release_ends_a_stream_but_a_stall_still_trips_the_watchdog(sim, start_shim):
    shim = start_shim("--watchdog-min-timeout", "0.2")
    with connect(shim) as session:
        motion = session.service("ALMotion")
        motion.wakeUp()
        for _ in range(10):
            motion.setAngles("HeadYaw", 0.0, 1.0)
            time.sleep(0.012)
        assert session.call("Shim.release") is True
        time.sleep(0.5)
        assert shim.gateway.watchdog_fires == []
        for _ in range(10):  # a new stream, then a stall
            motion.setAngles("HeadYaw", 0.0, 1.0)
            time.sleep(0.012)
        wait_for(lambda: shim.gateway.watchdog_fires, what="the watchdog")


# ------------------------------------------- 1. the client-side chain has no "none" either


def test_the_client_chain_always_has_a_velocity_reference():
    # SafetyFilter starts from the measured posture and unsend() goes back to the command
    # before: its reference is never "none", so a far request is always one step away.
    import numpy as np
    from nao_duet.robot.safety import SafetyFilter

    period = 0.012
    measured = np.array(NAO_V6.posture("StandInit"), dtype=float)
    chain = SafetyFilter(measured, period)
    head = NAO_V6.index("HeadYaw")
    step = NAO_V6.joint("HeadYaw").max_velocity * chain.config.velocity_scale * period
    for _ in range(3):
        chain.unsend()  # nothing sent yet, or the newest taken back: still a reference
        request = chain.last_command.copy()
        request[head] += 2.0
        out = chain(request, period).command
        assert abs(out[head] - measured[head]) <= step + 1e-12
        chain.unsend()
    assert chain.last_command[head] == measured[head]


def test_a_watchdog_that_cannot_hold_keeps_the_targets_the_joints_head_for(sim, start_shim):
    # Before: a stall on a robot that was stiff but not woken up (no killAll to hold it)
    # made the shim forget every joint's last command and take the measured angles
    # instead; RAnkleRoll, still on its slow way to 0.37 rad, then let RAnklePitch go to
    # -0.88 rad, where the roll table ends at 0.165 (the fuzz: 0.377 outside, in 1 of 6).
    shim = start_shim("--watchdog-min-timeout", "0.2")
    with connect(shim, timeout=30.0) as session:
        motion = session.service("ALMotion")
        motion.setStiffnesses("RLeg", 1.0)  # stiff, but never woken up: no hold
        for _ in range(5):
            motion.setAngles("RAnkleRoll", 0.37, 0.02)  # 0.09 rad/s: 4 s to get there
            time.sleep(0.012)
        wait_for(lambda: shim.gateway.watchdog_fires, what="the watchdog")
        assert "hold" not in shim.gateway.watchdog_fires[0]["steps"]
        for _ in range(20):
            motion.setAngles("RAnklePitch", -0.88, 1.0)
            time.sleep(0.012)
        target = sim.snapshot()["target"]
    assert violations(sim) == []
    pitch, roll = (target[NAO_V6.index(n)] for n in ("RAnklePitch", "RAnkleRoll"))
    assert pitch < -0.5 and roll < 0.2  # the pitch went on and took the roll along
