"""The shim's own joint table reader and safety net, against the package's joint table.

The shim cannot import the package on the robot, so it reads ``nao_v6.json`` itself;
these tests hold its reading and its arithmetic to ``nao_duet.robot.joints.NAO_V6``.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nao_duet.robot.joints import NAO_V6
from nao_duet.robot.shim import JOINT_TABLE, SHIM_PROGRAM
from nao_duet.robot.shim import nao_duet_shim as shim

TABLE = shim.JointTable(shim.default_joint_table_path())
N = len(TABLE.names)
TOL = 0.025


def test_the_shim_finds_the_package_joint_table_in_the_repository():
    assert shim.default_joint_table_path() == str(JOINT_TABLE)
    assert TABLE.path == str(JOINT_TABLE)


def test_the_shim_reads_the_same_table_as_the_package():
    assert TABLE.names == NAO_V6.names
    assert TABLE.lower == list(NAO_V6.lower)
    assert TABLE.upper == list(NAO_V6.upper)
    assert TABLE.max_velocity == list(NAO_V6.max_velocity)
    assert (TABLE.hip_master, TABLE.hip_slave) == (NAO_V6.hip_master, NAO_V6.hip_slave)
    assert TABLE.posture_names == NAO_V6.posture_names
    assert [(c.independent, c.dependent) for c in TABLE.coupled] == [
        (c.independent, c.dependent) for c in NAO_V6.coupled
    ]


@pytest.mark.parametrize("name", sorted(NAO_V6.chain_names()) + list(NAO_V6.names))
def test_names_expand_as_the_package_expands_them(name):
    if name == "Chains":
        with pytest.raises(shim.ShimError):
            TABLE.expand([name])
        return
    assert tuple(TABLE.expand([name])) == NAO_V6.expand(name)


def test_an_unknown_name_is_an_error_naming_it():
    with pytest.raises(shim.ShimError) as info:
        TABLE.expand(["HeadYaw", "Nose"])
    assert info.value.type_name == "RuntimeError"
    assert "'Nose'" in info.value.message and "HeadYaw" in info.value.message


@settings(max_examples=2000, deadline=None)
@given(st.integers(0, len(NAO_V6.coupled) - 1), st.floats(-3.5, 3.5))
def test_coupled_bounds_match_the_package(k, x):
    lo, hi = TABLE.coupled[k].bounds(x)
    ref_lo, ref_hi = NAO_V6.coupled[k].bounds(x)
    assert lo == pytest.approx(float(ref_lo), abs=1e-12)
    assert hi == pytest.approx(float(ref_hi), abs=1e-12)


@pytest.mark.parametrize(
    "edit, fragment",
    [
        (lambda raw: raw["joints"][0].update(min=3.0), "lower < upper"),
        (lambda raw: raw["joints"][1].update(max_velocity=0), "max_velocity"),
        (lambda raw: raw.pop("coupled_limits"), "malformed"),
        (lambda raw: raw["coupled_limits"][0].update(dependent="Nose"), "unknown joint Nose"),
        (lambda raw: raw["coupled_limits"][0]["breakpoints"].reverse(), "must increase"),
    ],
)
def test_a_broken_joint_table_is_refused_with_a_clear_error(tmp_path, edit, fragment):
    raw = json.loads(JOINT_TABLE.read_text())
    edit(raw)
    path = tmp_path / "nao_v6.json"
    path.write_text(json.dumps(raw))
    with pytest.raises(shim.ShimError) as info:
        shim.JointTable(str(path))
    assert fragment in info.value.message and str(path) in info.value.message


# ----------------------------------------------------------------------- the safety net

finite_or_not = st.one_of(
    st.floats(-10, 10), st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300])
)


@st.composite
def commands(draw):
    """A base (in limits), a command on a random subset of joints, and its timing."""
    unit = draw(st.lists(st.floats(0, 1), min_size=N, max_size=N))
    base = [lo + u * (hi - lo) for u, lo, hi in zip(unit, TABLE.lower, TABLE.upper, strict=True)]
    base = shim.SafetyNet(TABLE).clip_posture(base)
    base[TABLE.index[TABLE.hip_slave]] = base[TABLE.index[TABLE.hip_master]]  # one motor
    joints = draw(st.lists(st.sampled_from(TABLE.names), min_size=1, max_size=N, unique=True))
    values = draw(st.lists(finite_or_not, min_size=len(joints), max_size=len(joints)))
    dt = draw(st.one_of(st.floats(0, 0.05), st.floats(0, 2.0)))
    fresh = draw(st.booleans())  # base just measured: no velocity reference yet
    return base, joints, values, dt, fresh


def run(policy, base, joints, values, dt, fresh):
    net = shim.SafetyNet(TABLE, policy, TOL)
    net.set_base(base, 0.0)
    if not fresh:
        net.check_targets(list(TABLE.names), list(base), 0.0)  # base as the last command
    out_joints, out_values = net.check_targets(joints, values, dt)
    return net, out_joints, out_values


def posture_after(base, out_joints, out_values):
    posture = list(base)
    for j, v in zip(out_joints, out_values, strict=True):
        posture[TABLE.index[j]] = v
    return posture


@pytest.mark.slow
@settings(max_examples=2500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(commands())
def test_clamped_commands_are_finite_in_limits_coupled_ranges_and_max_velocity(case):
    base, joints, values, dt, fresh = case
    net, out_joints, out_values = run("clamp", base, joints, values, dt, fresh)
    assert set(joints) <= set(out_joints)
    posture = posture_after(base, out_joints, out_values)
    for j, v in zip(out_joints, out_values, strict=True):
        i = TABLE.index[j]
        assert math.isfinite(v)
        assert TABLE.lower[i] <= v <= TABLE.upper[i]
    for c in NAO_V6.coupled:
        lo, hi = c.bounds(posture[NAO_V6.index(c.independent)])
        d = posture[NAO_V6.index(c.dependent)]
        assert float(lo) - 1e-9 <= d <= float(hi) + 1e-9
    commanded = dict(zip(out_joints, out_values, strict=True))
    if NAO_V6.hip_master in commanded and NAO_V6.hip_slave in commanded:
        assert commanded[NAO_V6.hip_master] == commanded[NAO_V6.hip_slave]
    if fresh:
        return  # no velocity reference: NAOqi moves toward one target at most at max speed
    dependents = {c.dependent for c in NAO_V6.coupled}
    coupled_clamped = {j for j, r in net.clamps.items() if "coupled" in r}
    for j, v in zip(out_joints, out_values, strict=True):
        if j in dependents and j in coupled_clamped:
            continue  # position wins over velocity (documented)
        i = TABLE.index[j]
        assert abs(v - base[i]) <= TABLE.max_velocity[i] * (dt + TOL) + 1e-9


@pytest.mark.slow
@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(commands())
def test_the_refuse_policy_refuses_exactly_what_the_clamp_policy_changes(case):
    base, joints, values, dt, fresh = case
    clamped, out_joints, out_values = run("clamp", base, joints, values, dt, fresh)
    changed = {
        (j, r) for j, reasons in clamped.clamps.items() for r in reasons if r != "hip-coupling"
    }
    try:
        _, refused_joints, refused_values = run("refuse", base, joints, values, dt, fresh)
    except shim.ShimError as exc:
        assert exc.type_name == "SafetyRefused"
        assert changed
        return
    assert not changed
    assert refused_joints == out_joints and refused_values == out_values


def test_a_clamped_step_leaves_half_the_tolerance_for_jitter():
    net = shim.SafetyNet(TABLE, "clamp", TOL)
    net.set_base([0.0] * N, 0.0)
    net.check_targets(["HeadYaw"], [0.0], 1.0)
    _, (v,) = net.check_targets(["HeadYaw"], [2.0], 1.010)
    assert v == pytest.approx(NAO_V6.joint("HeadYaw").max_velocity * (0.010 + TOL / 2))
    _, (w,) = net.check_targets(["HeadYaw"], [v + 0.01], 1.011)  # small step: unchanged
    assert w == v + 0.01


@pytest.mark.parametrize("gap", [0.0, 0.001, 0.004])
def test_a_burst_of_small_steps_never_outruns_max_velocity(gap):
    # Each step is within max_velocity * (dt + tolerance) of the one before: the
    # tolerance must be spent once, not granted again with every message.
    vmax = NAO_V6.joint("HeadYaw").max_velocity
    net = shim.SafetyNet(TABLE, "clamp", TOL)
    net.set_base([0.0] * N, 0.0)
    net.check_targets(["HeadYaw"], [-2.0], 1.0)
    t, wanted, sent = 1.0, -2.0, []
    for _ in range(40):
        t += gap
        wanted += 0.9 * vmax * (gap + TOL)
        _, (v,) = net.check_targets(["HeadYaw"], [wanted], t)
        sent.append((t, v))
    for when, v in sent:
        assert v + 2.0 <= vmax * (when - 1.0 + TOL) + 1e-9
    assert net.clamps["HeadYaw"]["velocity"] >= 30
    # Slower steps earn the tolerance back: after a rest a full-tolerance step passes.
    last = sent[-1][1]
    net.check_targets(["HeadYaw"], [last], t + 1.0)
    _, (v,) = net.check_targets(["HeadYaw"], [last - 0.99 * vmax * (0.01 + TOL)], t + 1.01)
    assert v == last - 0.99 * vmax * (0.01 + TOL)


def test_a_long_step_is_shortened_where_its_path_would_cross_a_coupled_band():
    # Pitch resting at 0.3 rad, yaw 0 -> 2.0 in one command: both ends are in range, but
    # at yaw 1.53 rad the pitch may reach only 0.2, so the yaw stops before the band.
    head = NAO_V6.coupled[0]
    net = shim.SafetyNet(TABLE, "clamp", TOL)
    base = [0.0] * N
    base[TABLE.index["HeadPitch"]] = 0.3
    net.set_base(base, 0.0)
    net.check_targets(["HeadYaw", "HeadPitch"], [0.0, 0.3], 0.0)
    _, (yaw,) = net.check_targets(["HeadYaw"], [2.0], 1.0)
    assert 1.0 < yaw < 2.0
    ys = np.linspace(0.0, yaw, 2001)
    assert np.all(0.3 <= head.bounds(ys)[1] + 1e-9)  # the whole way is in range
    assert float(head.bounds(yaw + 0.01)[1]) < 0.3  # and no further would be
    assert net.clamps["HeadPitch"]["coupled"] == 1
    # A short step of a stream is not touched.
    _, (w,) = net.check_targets(["HeadYaw"], [yaw - 0.05], 1.012)
    assert w == yaw - 0.05


def test_speed_fractions_above_one_are_clamped_and_at_or_below_zero_refused():
    net = shim.SafetyNet(TABLE, "clamp")
    assert net.check_fraction(1.5, "fractionMaxSpeed") == 1.0
    assert net.clamps["fractionMaxSpeed"]["speed"] == 1
    for bad in (0.0, -0.1, math.nan):
        with pytest.raises(shim.ShimError, match="fractionMaxSpeed"):
            net.check_fraction(bad, "fractionMaxSpeed")
    with pytest.raises(shim.ShimError, match="SafetyRefused|refused"):
        shim.SafetyNet(TABLE, "refuse").check_fraction(1.5, "fractionMaxSpeed")


def test_trajectories_are_clamped_in_position_velocity_and_coupled_range():
    net = shim.SafetyNet(TABLE, "clamp")
    base = list(NAO_V6.posture("StandInit"))
    net.set_base(base, 0.0)
    lists, times = net.check_trajectory(
        ["HeadYaw", "HeadPitch"], [[0.9, 0.9], [0.5, 0.5]], [[0.1, 1.0], [0.5, 1.0]], 0.0
    )
    yaw, pitch = lists
    assert yaw[0] == pytest.approx(NAO_V6.joint("HeadYaw").max_velocity * 0.1)
    assert yaw[1] == 0.9
    # Each pitch keyframe is clamped at the yaw of its own time, interpolated.
    yaw_then = float(np.interp(0.5, [0.0, 0.1, 1.0], [0.0, yaw[0], 0.9]))
    bounds = NAO_V6.coupled[0].bounds
    assert pitch == [
        pytest.approx(float(bounds(yaw_then)[1])),
        pytest.approx(float(bounds(0.9)[1])),
    ]
    assert times == [[0.1, 1.0], [0.5, 1.0]]


def test_where_an_unanswered_call_may_take_a_joint_bounds_its_first_keyframe():
    # HeadYaw measured at 0.1 rad, its last answered command 0.1, but a call that timed
    # out may be taking it to 0.5: the first keyframe at 0.05 s (0.373 rad of reach)
    # must be within reach of 0.1 and 0.5, so -0.2 becomes 0.5 - 0.373.
    net = shim.SafetyNet(TABLE, "clamp")
    yaw = TABLE.index["HeadYaw"]
    base = list(NAO_V6.posture("StandInit"))
    base[yaw] = 0.1
    net.set_base(base, 0.0)
    call = net.unanswered({"HeadYaw": [0.5]})
    net.invalidate(["HeadYaw"])  # a re-read base keeps what the call may do
    net.set_base(base, 0.0)
    reach = NAO_V6.joint("HeadYaw").max_velocity * 0.05 * (1 - shim.safety.KEYFRAME_MARGIN)
    saved = net.save()
    lists, _ = net.check_trajectory(["HeadYaw"], [[-0.2]], [[0.05]], 0.0, {"HeadYaw": 0.1})
    assert lists[0][0] == pytest.approx(0.5 - reach)
    net.restore(saved)
    with pytest.raises(shim.ShimError) as info:  # no keyframe at 0.02 s reaches both
        net.check_trajectory(["HeadYaw"], [[0.1]], [[0.02]], 0.0, {"HeadYaw": 0.1})
    assert info.value.type_name == "SafetyRefused"
    assert "HeadYaw is measured at 0.1 rad and may still be moving to 0.5 rad" in str(info.value)
    net.answered_late(call)  # NAOqi is done with it ...
    net.settled(["HeadYaw"])  # ... and a motion sent after it was answered
    lists, _ = net.check_trajectory(["HeadYaw"], [[0.1]], [[0.02]], 0.0, {"HeadYaw": 0.1})
    assert lists == [[0.1]]


@pytest.mark.parametrize("policy", ["clamp", "refuse"])
def test_a_step_is_within_reach_of_an_unanswered_setangles_too(policy):
    # HeadYaw's last answered command: -2.0 rad at 0 s. A setAngles(2.0) whose answer
    # never came may have been taken just now: -2.0 at 1.2 s is within reach of the
    # answered one (9 rad), not of 2.0 (0.19 rad at most, the tolerance, no dt).
    net = shim.SafetyNet(TABLE, policy)
    speed = NAO_V6.joint("HeadYaw").max_velocity
    base = list(NAO_V6.posture("StandInit"))
    base[TABLE.index["HeadYaw"]] = -2.0
    net.set_base(base, 0.0)
    call = net.unanswered({"HeadYaw": [2.0]}, reference=True)
    if policy == "refuse":
        with pytest.raises(shim.ShimError) as info:
            net.check_targets(["HeadYaw"], [-2.0], 1.2)
        assert info.value.type_name == "SafetyRefused"
        assert "a setAngles whose answer never came" in str(info.value)
        return
    joints, values = net.check_targets(["HeadYaw"], [-2.0], 1.2)
    assert values[0] == pytest.approx(2.0 - speed * net.tolerance / 2)
    net.answered_late(call)
    net.settled(["HeadYaw"])  # NAOqi done with it, a motion of it answered: known
    assert net.check_targets(["HeadYaw"], [-2.0], 2.4) == (["HeadYaw"], [-2.0])


def test_an_unanswered_call_counts_until_its_late_answer_and_a_command_after_it():
    # setAngles(RAnklePitch, -0.9) timed out; NAOqi may take it after any later call, so
    # a later command to the pitch, answered, does not end it; its late answer does not
    # either (it may have come after that command): the next command after it does.
    net = shim.SafetyNet(TABLE, "clamp")
    pitch = TABLE.index["RAnklePitch"]
    base = list(NAO_V6.posture("StandInit"))
    net.set_base(base, 0.0)
    call = net.unanswered({"RAnklePitch": [-0.9]}, reference=True)
    net.check_targets(["RAnklePitch"], [-0.75], 1.0)  # answered; the call may come after
    assert net._ends(pitch) == [-0.9]
    net.settled()  # a stop, a posture: the same
    assert net._ends(pitch) == [-0.9]
    saved = net.save()
    net.answered_late(call)  # NAOqi is done with it, maybe after -0.75
    net.restore(saved)  # a command NAOqi refused puts back what it had dropped
    assert net._ends(pitch) == [-0.9]
    net.check_targets(["RAnklePitch"], [-0.75], 2.0)  # sent after the late answer
    assert net._ends(pitch) == []
    later = net.unanswered({"RAnklePitch": [-0.9]})
    since = net.epoch()  # a motion of the pitch is sent ...
    net.answered_late(later)  # ... and the call's late answer comes while it runs
    net.settled(["RAnklePitch"], since)
    assert net._ends(pitch) == [-0.9]
    net.settled(["RAnklePitch"])
    assert net._ends(pitch) == []


def test_a_call_that_times_out_reports_its_late_end():
    import threading

    release = threading.Event()
    with pytest.raises(shim.ShimError) as info:
        shim.run_with_timeout(lambda: release.wait(5.0), 0.05, "ALMotion.setAngles")
    assert info.value.type_name == "TimeoutError"
    ended = threading.Event()
    info.value.late.when_done(ended.set)
    assert not ended.is_set()
    release.set()
    assert ended.wait(5.0)
    info.value.late.when_done(lambda: None)  # already ended: runs at once


def _bound_over(pair, x0, x1, side):
    """The tightest ``side`` (0 lower, 1 upper) bound [rad] of ``pair``'s dependent for
    every independent angle between ``x0`` and ``x1``, on a fine grid."""
    c = NAO_V6.coupled[pair]
    bounds = c.bounds(np.linspace(min(x0, x1), max(x0, x1), 20001))
    return float(np.max(bounds[0]) if side == 0 else np.min(bounds[1]))


@pytest.mark.parametrize("policy", ["clamp", "refuse"])
def test_a_coupled_target_holds_wherever_an_unanswered_call_may_take_its_pair(policy):
    # HeadYaw's last answered command is -0.2 rad; a call that timed out may take it to
    # 1.6. HeadPitch 0.21 is in range at both (up to 0.47 and 0.217) but not at 1.527,
    # a breakpoint between them, where the table ends at 0.200.
    net = shim.SafetyNet(TABLE, policy)
    base = list(NAO_V6.posture("StandInit"))
    base[TABLE.index["HeadYaw"]], base[TABLE.index["HeadPitch"]] = -0.2, 0.0
    net.set_base(base, 0.0)
    call = net.unanswered({"HeadYaw": [1.6]})
    if policy == "refuse":
        with pytest.raises(shim.ShimError) as info:
            net.check_targets(["HeadPitch"], [0.21], 1.0)
        assert info.value.type_name == "SafetyRefused"
        assert "HeadPitch: 0.21 rad outside" in str(info.value)
        assert "HeadYaw may still be moving to 1.6 rad" in str(info.value)
        return
    joints, values = net.check_targets(["HeadPitch"], [0.21], 1.0)
    assert joints == ["HeadPitch"]
    assert _bound_over(0, -0.2, 1.6, 1) == pytest.approx(0.200015, abs=1e-4)
    assert values[0] <= 0.200015  # the table's HeadPitch maximum at HeadYaw 1.526988
    net.answered_late(call)  # NAOqi is done with it, and a motion sent after it was
    net.settled(["HeadYaw"])  # answered: only where it is counts
    assert net.check_targets(["HeadPitch"], [0.21], 2.0) == (["HeadPitch"], [0.21])


def test_a_step_waits_for_a_dependent_an_unanswered_call_may_still_move():
    # RAnkleRoll's last answered command is 0, but a call that timed out may take it to
    # 0.35; RAnklePitch 0 -> -0.9, where the roll may reach only 0.158. The roll is sent
    # into range at once, and the pitch only goes as far as the roll, wherever it is
    # between 0 and 0.35, stays in range all the way (the pair's motion box).
    net = shim.SafetyNet(TABLE, "clamp")
    pitch, roll = TABLE.index["RAnklePitch"], TABLE.index["RAnkleRoll"]
    base = list(NAO_V6.posture("StandInit"))
    base[pitch], base[roll] = 0.0, 0.0
    net.set_base(base, 0.0)
    net.unanswered({"RAnkleRoll": [0.35]})
    joints, values = net.check_targets(["RAnklePitch"], [-0.9], 1.0)
    sent = dict(zip(joints, values, strict=True))
    assert sent["RAnkleRoll"] <= _bound_over(2, 0.0, -0.9, 1) == pytest.approx(0.157625, abs=1e-6)
    assert -0.9 < sent["RAnklePitch"] < -0.7
    assert 0.35 <= _bound_over(2, 0.0, sent["RAnklePitch"], 1)
    assert net.clamps["RAnkleRoll"]["coupled"] >= 1


@pytest.mark.parametrize("policy", ["clamp", "refuse"])
def test_a_joint_heading_anywhere_after_a_rest_bounds_its_pair_and_its_first_keyframe(policy):
    # After a whole-body rest() HeadYaw may be heading for NAOqi's rest posture, whose
    # values the table has not: anywhere in its range (the pitch's own target known
    # here). HeadPitch 0.3 is in range at the measured yaw 0 (up to 0.515) but not
    # everywhere (0.200 at 1.527), and no first keyframe at 0.05 s is within reach of
    # both ends of the yaw's range.
    net = shim.SafetyNet(TABLE, policy)
    base = list(NAO_V6.posture("StandInit"))
    net.set_base(base, 0.0)
    net.anywhere(["HeadYaw"])
    net.invalidate()  # the rest moved them: a re-read base keeps where they may head
    net.set_base(base, 0.0)
    with pytest.raises(shim.ShimError) as info:
        net.check_trajectory(["HeadYaw"], [[0.0]], [[0.05]], 1.0, {"HeadYaw": 0.0})
    assert info.value.type_name == "SafetyRefused"
    assert "-2.0857, 2.0857 rad" in str(info.value)
    saved = net.save()
    if policy == "refuse":
        with pytest.raises(shim.ShimError) as info:
            net.check_targets(["HeadPitch"], [0.3], 1.0)
        assert "HeadYaw may still be moving to -2.0857 to 2.0857 rad" in str(info.value)
    else:
        joints, values = net.check_targets(["HeadPitch"], [0.3], 1.0)
        assert joints == ["HeadPitch"] and values[0] <= _bound_over(0, -2.0857, 2.0857, 1)
    net.restore(saved)
    # A command to the yaw answered: NAOqi's new target replaces the rest posture's.
    assert net.check_targets(["HeadYaw"], [0.0], 2.0) == (["HeadYaw"], [0.0])
    assert net.check_targets(["HeadPitch"], [0.3], 3.0) == (["HeadPitch"], [0.3])
    net.anywhere(["HeadYaw"])
    net.settled()  # a stop, a posture or wakeUp ends it too
    assert net.check_targets(["HeadPitch"], [0.2], 4.0) == (["HeadPitch"], [0.2])


def _head_path_excess(lists, times, base):
    """Worst excess [rad] of HeadPitch over the coupled table along linear keyframes."""
    c = NAO_V6.coupled[0]
    yaw_t, yaw = [0.0] + times[0], [base[0]] + lists[0]
    pitch_t, pitch = [0.0] + times[1], [base[1]] + lists[1]
    t = np.linspace(0.0, max(yaw_t[-1], pitch_t[-1]), 20001)
    y, p = np.interp(t, yaw_t, yaw), np.interp(t, pitch_t, pitch)
    lo, hi = c.bounds(y)
    return float(np.max(np.maximum(p - hi, lo - p)))


@pytest.mark.parametrize(
    "lists, times",
    [
        # Yaw sweeps through the narrow band at 1.53 rad with pitch still high: each
        # keyframe can be clamped into the table, the path between them cannot.
        ([[2.0, 2.0], [0.5, 0.5]], [[0.1, 1.0], [0.5, 1.0]]),
        ([[1.527, 0.0], [0.45, 0.45]], [[0.5, 1.0], [0.1, 1.0]]),
        # Pitch resting at 0.3 while yaw alone goes 0 -> 2.0 (the ends are in range).
        ([[2.0]], [[1.0]]),
    ],
)
def test_a_trajectory_whose_path_leaves_the_coupled_range_is_refused(lists, times):
    net = shim.SafetyNet(TABLE, "clamp")
    base = [0.0] * N
    base[TABLE.index["HeadPitch"]] = 0.3
    net.set_base(base, 0.0)
    joints = ["HeadYaw", "HeadPitch"][: len(lists)]
    if len(lists) == 1:
        lists, times = lists + [[0.3]], times + [[1.0]]  # for the reference path below
    assert _head_path_excess(lists, times, [0.0, 0.3]) > 0.01  # the case is a real violation
    before = net.last_command()
    with pytest.raises(shim.ShimError, match="between keyframes") as info:
        net.check_trajectory(joints, lists[: len(joints)], times[: len(joints)], 0.0)
    assert info.value.type_name == "SafetyRefused"
    assert net.last_command() == before  # nothing committed
    assert net.refusals == 1


@pytest.mark.parametrize(
    "count, values, times, expected",
    [
        (1, 0.5, 1.0, ([[0.5]], [[1.0]])),
        (1, [0.1, 0.2], [0.5, 1.0], ([[0.1, 0.2]], [[0.5, 1.0]])),
        (2, [0.1, 0.2], [0.5, 1.0], ([[0.1], [0.2]], [[0.5], [1.0]])),
        (2, [[0.1, 0.2], [0.3, 0.4]], [0.5, 1.0], ([[0.1, 0.2], [0.3, 0.4]], [[0.5, 1.0]] * 2)),
        (2, [[0.1], [0.3, 0.4]], [[1.0], [0.5, 1.0]], ([[0.1], [0.3, 0.4]], [[1.0], [0.5, 1.0]])),
    ],
)
def test_naoqi_keyframe_forms_are_understood(count, values, times, expected):
    assert shim._keyframes(count, values, times, "angles") == expected


@pytest.mark.parametrize(
    "count, values, times, fragment",
    [
        (1, [0.1, 0.2], [1.0, 0.5], "increasing"),
        (1, [0.1], [0.0], "increasing"),
        (1, [0.1], [math.nan], "finite"),
        (2, [0.1], [1.0], "one angles list per joint"),
        (1, [0.1, 0.2], [1.0], "has 2 values and 1 times"),
        (1, ["a"], [1.0], "must be a number"),
    ],
)
def test_bad_keyframes_are_refused(count, values, times, fragment):
    with pytest.raises(shim.ShimError) as info:
        shim._keyframes(count, values, times, "angles")
    assert fragment in info.value.message


# -------------------------------------------------------------------------- watchdog


def test_the_watchdog_timeout_is_three_periods_but_at_least_the_minimum():
    options = shim.build_parser().parse_args(["--listen", "127.0.0.1:0"])
    gateway = shim.Gateway(TABLE, backend=None, safety=shim.SafetyNet(TABLE), options=options)
    fast, slow = shim.StreamTracker(0.5), shim.StreamTracker(0.5)
    for k in range(10):
        fast.note(k * 0.012)
        slow.note(k * 0.1)
    assert fast.streaming and slow.streaming
    assert gateway.timeout_for(fast) == 0.1  # 3 x 12 ms < 100 ms
    assert gateway.timeout_for(slow) == pytest.approx(0.3)
    options.watchdog_timeout = 0.25
    assert gateway.timeout_for(fast) == 0.25


def test_a_pause_longer_than_the_stream_period_limit_starts_a_new_stream():
    tracker = shim.StreamTracker(max_period=0.5)
    for t in (0.0, 0.1, 0.2):
        tracker.note(t)
    assert tracker.streaming and tracker.silence(0.25) == pytest.approx(0.05)
    tracker.note(5.0)
    assert not tracker.streaming and tracker.silence(5.1) is None


# -------------------------------------------------------------------- command line


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--listen", "nonsense"], "--listen must look like HOST:PORT"),
        (["--listen", "127.0.0.1:99999"], "--listen must look like HOST:PORT"),
        (["--listen", "127.0.0.1:0", "--naoqi", "http://x"], "tcp://HOST:PORT"),
        (["--listen", "127.0.0.1:0", "--watchdog-timeout", "-1"], "--watchdog-timeout"),
        (["--listen", "127.0.0.1:0", "--call-timeout", "0"], "--call-timeout"),
        (["--listen", "127.0.0.1:0", "--safe-posture", "Handstand"], "--safe-posture"),
        (["--listen", "127.0.0.1:0", "--safe-speed", "2"], "--safe-speed"),
        (["--listen", "127.0.0.1:0", "--token-file", "/nonexistent/token"], "--token-file"),
        (["--listen", "127.0.0.1:0", "--joint-table", "/nonexistent.json"], "joint table"),
        (["--listen", "127.0.0.1:0", "--backend", "qi", "--naoqi", "tcp://127.0.0.1:1"], "NAOqi"),
    ],
)
def test_bad_command_lines_exit_2_with_a_clear_message(args, fragment):
    out = subprocess.run(
        [sys.executable, str(SHIM_PROGRAM), "--connect-timeout", "2", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2, out.stderr
    assert fragment in out.stderr


def test_an_empty_token_file_is_refused(tmp_path):
    token = tmp_path / "token"
    token.write_text("  \n")
    with pytest.raises(shim.ShimError, match="empty"):
        shim.read_token(str(token))


def test_to_wire_turns_numpy_scalars_into_floats_and_refuses_objects():
    assert shim.to_wire([np.float64(0.5), (1, 2)]) == [0.5, [1, 2]]
    with pytest.raises(shim.ShimError, match="cannot send a object"):
        shim.to_wire(object())


class _RecordingBackend:
    """A NAOqi backend that records setAngles and refuses the ones it is told to."""

    name = "recording"

    def __init__(self, posture="Stand"):
        self.sent = []
        self.calls = []
        self.refuse_next = False
        self.posture = posture

    def bind(self, service, method):
        def call(args, timeout):
            self.calls.append(method)
            if method == "getAngles":
                return [0.0] * len(args[0])
            if method == "robotIsWakeUp":
                return True
            if method == "getPosture":
                return self.posture
            if method == "setAngles":
                if self.refuse_next:
                    self.refuse_next = False
                    raise shim.ShimError("RuntimeError", "ALMotion::setAngles\n\trefused")
                self.sent.append(args)
            return None

        return call

    def close(self):
        pass


def test_a_command_naoqi_refused_does_not_become_the_velocity_reference(monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(shim.clock, "monotonic", lambda: clock[0])
    options = shim.build_parser().parse_args(["--listen", "127.0.0.1:0"])
    backend = _RecordingBackend()
    gateway = shim.Gateway(TABLE, backend, shim.SafetyNet(TABLE), options)
    client = shim.ClientState(1, "test", True, 0.5)
    vmax = NAO_V6.joint("HeadYaw").max_velocity
    gateway.call(client, "ALMotion.setAngles", ["HeadYaw", 0.0, 1.0])
    clock[0] += 0.010
    gateway.call(client, "ALMotion.setAngles", ["HeadYaw", 0.0, 1.0])  # the reference
    clock[0] += 0.010
    backend.refuse_next = True
    with pytest.raises(shim.ShimError, match="refused"):
        gateway.call(client, "ALMotion.setAngles", ["HeadYaw", 0.2, 1.0])
    clock[0] += 0.010
    gateway.call(client, "ALMotion.setAngles", ["HeadYaw", 0.35, 1.0])
    # 0.35 rad is within reach of the refused 0.2 but not of the 0.0 NAOqi really has.
    assert backend.sent[-1][1] == [pytest.approx(vmax * (0.020 + TOL / 2))]


@pytest.mark.parametrize(
    "posture, blends", [("Stand", True), ("Unknown", True), ("Sit", False), ("LyingBack", False)]
)
def test_the_watchdog_never_makes_a_sitting_or_lying_robot_stand_up(posture, blends):
    options = shim.build_parser().parse_args(["--listen", "127.0.0.1:0"])
    backend = _RecordingBackend(posture)
    gateway = shim.Gateway(TABLE, backend, shim.SafetyNet(TABLE), options)
    gateway.recover("test")
    assert ("goToPosture" in backend.calls) is blends
    assert "rest" not in backend.calls and "setStiffnesses" not in backend.calls
    assert backend.calls[:3] == ["stopMove", "robotIsWakeUp", "killAll"]


def _box_in_table(coupled, start, end) -> bool:
    xs = np.linspace(min(start[0], end[0]), max(start[0], end[0]), 2001)
    lo, hi = coupled.bounds(xs)
    low, high = min(start[1], end[1]), max(start[1], end[1])
    return bool(np.all(lo - 1e-9 <= low) and np.all(high <= hi + 1e-9))


@pytest.mark.parametrize(
    ("independent", "dependent", "start", "goal", "push"),
    [
        ("HeadYaw", "HeadPitch", 0.76, 0.45, -0.7),  # down the head table's lower edge
        ("LAnklePitch", "LAnkleRoll", -0.70, -0.84, -0.40),  # up the ankle's steep edge
    ],
)
def test_a_pair_pushed_along_a_sloped_edge_moves_in_its_table_and_gets_there(
    independent, dependent, start, goal, push
):
    # A client streams 83 Hz steps toward ``goal`` with the dependent pushed past the
    # table. Each forwarded pair's box (the joints moving each at its own speed) must stay
    # in the table, and the pair must still arrive (clamped onto the edge, it could not).
    coupled = next(c for c in NAO_V6.coupled if c.independent == independent)
    net = shim.SafetyNet(TABLE, "clamp", TOL)
    base = [0.0] * N
    base[TABLE.index[independent]] = start
    base[TABLE.index[dependent]] = float(coupled.bounds(start)[0]) + 0.01
    net.set_base(base, 0.0)
    names = [independent, dependent]
    net.check_targets(names, [start, base[TABLE.index[dependent]]], 0.0)
    last, t = (start, base[TABLE.index[dependent]]), 0.0
    for k in range(1, 400):
        t += 0.012
        x = start + (goal - start) * min(1.0, k / 40)
        out_joints, out = net.check_targets(names, [x, push], t)
        sent = dict(zip(out_joints, out, strict=True))
        now = (sent[independent], sent[dependent])
        assert _box_in_table(coupled, last, now), (k, last, now)
        last = now
    assert last[0] == pytest.approx(goal, abs=1e-6)


@pytest.mark.parametrize(
    ("independent", "dependent", "start", "goal"),
    [
        ("HeadYaw", "HeadPitch", (0.0, 0.5149), (0.5, 0.0)),  # pitch at its stop, on the edge
        # Found by fuzzing: bases on (or a hair inside) a table's edge.
        (
            "LAnklePitch",
            "LAnkleRoll",
            (-1.1313039047838567, 0.09084677510522432),
            (-0.4930, 0.4166),
        ),
        ("LAnklePitch", "LAnkleRoll", (0.4687906153967305, -0.3153682893264377), (0.9227, 0.0261)),
        (
            "LAnklePitch",
            "LAnkleRoll",
            (0.810810090992155, -0.07776793874140747),
            (-1.0516, -0.0805),
        ),
        ("HeadYaw", "HeadPitch", (-1.8526356850660526, -0.39937997033746436), (0.2524, 0.0207)),
    ],
)
def test_a_direct_client_reaches_in_range_targets_from_on_or_near_an_edge(
    independent, dependent, start, goal
):
    # A client sending one in-range target at 83 Hz: every forwarded step's box stays in
    # the table, and the pair gets there (a shortened step once froze it on the edge).
    coupled = next(c for c in NAO_V6.coupled if c.independent == independent)
    net = shim.SafetyNet(TABLE, "clamp", TOL)
    base = [0.0] * N
    base[TABLE.index[independent]], base[TABLE.index[dependent]] = start
    net.set_base(base, 0.0)
    last, t = start, 0.0
    for _ in range(800):
        t += 0.012
        out_joints, out = net.check_targets([independent, dependent], list(goal), t)
        sent = dict(zip(out_joints, out, strict=True))
        now = (sent.get(independent, last[0]), sent.get(dependent, last[1]))
        assert _box_in_table(coupled, last, now), (last, now)
        last = now
    assert last == pytest.approx(goal, abs=1e-6)


def _hull_in_table(coupled, points) -> bool:
    xs, ds = [p[0] for p in points], [p[1] for p in points]
    return _box_in_table(coupled, (min(xs), min(ds)), (max(xs), max(ds)))


def _ankle_after_a_burst():
    """A net whose last command is (LAnklePitch -0.72, LAnkleRoll -0.33) rad."""
    net = shim.SafetyNet(TABLE, "clamp", TOL)
    base = [0.0] * N
    base[TABLE.index["LAnklePitch"]], base[TABLE.index["LAnkleRoll"]] = -0.70, -0.36
    net.set_base(base, 0.0)
    net.check_targets(["LAnklePitch", "LAnkleRoll"], [-0.72, -0.33], 0.0)
    return net


def test_a_step_is_boxed_from_where_the_joints_are_measured_as_well_as_the_last_command():
    # After a burst of late messages the ankle is still at (-0.70, -0.36), well behind
    # the last command (-0.72, -0.33). From there the step to (-0.74, -0.32) passes the
    # roll's sloped lower edge (-0.3357 rad at pitch -0.74): from the last command alone
    # it would not. The step is shortened so that the whole box stays in the table.
    coupled = next(c for c in NAO_V6.coupled if c.independent == "LAnklePitch")
    names = ["LAnklePitch", "LAnkleRoll"]
    measured = {"LAnklePitch": -0.70, "LAnkleRoll": -0.36}
    blind = _ankle_after_a_burst()
    assert blind.check_targets(names, [-0.74, -0.32], 0.012)[1] == [-0.74, -0.32]
    net = _ankle_after_a_burst()
    out_joints, out = net.check_targets(names, [-0.74, -0.32], 0.012, measured=measured)
    sent = dict(zip(out_joints, out, strict=True))
    assert -0.74 < sent["LAnklePitch"] < -0.72  # shortened, not held
    assert _hull_in_table(
        coupled, [(-0.70, -0.36), (-0.72, -0.33), (sent["LAnklePitch"], sent["LAnkleRoll"])]
    )
    assert net.clamps["LAnkleRoll"] == {"coupled": 1}


def test_a_measured_pair_a_hair_outside_its_table_is_taken_at_the_edge():
    # Sensor noise puts the measured roll 3 mrad below its limit, with the ankle behind
    # the last command (-0.62, -0.36). Taken as it is, that point would make every box
    # leave the table and be dropped; at the edge it still says where the joints are,
    # and the step into the sloped part of the table (pitch -0.72) is shortened.
    coupled = next(c for c in NAO_V6.coupled if c.independent == "LAnklePitch")
    names = ["LAnklePitch", "LAnkleRoll"]
    net = shim.SafetyNet(TABLE, "clamp", TOL)
    base = [0.0] * N
    base[TABLE.index["LAnklePitch"]], base[TABLE.index["LAnkleRoll"]] = -0.60, -0.39
    net.set_base(base, 0.0)
    net.check_targets(names, [-0.62, -0.36], 0.0)
    measured = {"LAnklePitch": -0.60, "LAnkleRoll": -0.401}
    out_joints, out = net.check_targets(names, [-0.72, -0.36], 0.012, measured=measured)
    sent = dict(zip(out_joints, out, strict=True))
    assert -0.72 < sent["LAnklePitch"] < -0.62
    edge = max(coupled.bounds_at(-0.60)[0], NAO_V6.joint("LAnkleRoll").lower)
    assert _hull_in_table(
        coupled, [(-0.60, edge), (-0.62, -0.36), (sent["LAnklePitch"], sent["LAnkleRoll"])]
    )


def test_a_reading_whose_box_with_the_last_command_leaves_the_table_holds_the_pair():
    # The joints are measured at (-0.70, -0.3904), still far below the last command
    # (-0.72, -0.35): the two already span a box that leaves the roll's sloped lower
    # edge (a noisy reading beside a box the last step left on the edge does the same).
    # The step to (-0.73, -0.35) is in range from the last command alone, but from the
    # joints it is not: the last command is repeated until they catch up. (Dropping the
    # reading let the step through: 98 excursions in 60 fuzzed runs with 0.2 mrad noise.)
    net = shim.SafetyNet(TABLE, "clamp", TOL)
    base = [0.0] * N
    base[TABLE.index["LAnklePitch"]], base[TABLE.index["LAnkleRoll"]] = -0.72, -0.35
    net.set_base(base, 0.0)
    names = ["LAnklePitch", "LAnkleRoll"]
    net.check_targets(names, [-0.72, -0.35], 0.0)
    measured = {"LAnklePitch": -0.70, "LAnkleRoll": -0.3904}
    _, out = net.check_targets(names, [-0.73, -0.35], 0.012, measured=measured)
    assert out == [-0.72, -0.35]
    assert net.clamps["LAnkleRoll"] == {"coupled": 1}
    # Once the joints are measured near the last command, the step goes through.
    measured = {"LAnklePitch": -0.7199, "LAnkleRoll": -0.3501}
    _, out = net.check_targets(names, [-0.73, -0.35], 0.024, measured=measured)
    assert out == [-0.73, -0.35]


@pytest.mark.parametrize(
    "reading, fragment",
    [([0.1], "returned [0.1], not 2 angles"), ([0.1, float("nan")], "HeadPitch = nan")],
)
def test_a_bad_reading_of_a_coupled_pair_refuses_the_command_saying_why(reading, fragment):
    options = shim.build_parser().parse_args(["--listen", "127.0.0.1:0"])
    backend = _RecordingBackend()
    gateway = shim.Gateway(TABLE, backend, shim.SafetyNet(TABLE), options)
    client = shim.ClientState(1, "test", True, 0.5)
    gateway.call(client, "ALMotion.setAngles", ["HeadYaw", 0.0, 1.0])  # the base
    plain = backend.bind

    def bind(service, method):
        call = plain(service, method)
        return (lambda args, timeout: reading) if method == "getAngles" else call

    backend.bind = bind
    gateway._calls.clear()
    with pytest.raises(shim.ShimError) as info:
        gateway.call(client, "ALMotion.setAngles", ["HeadYaw", 0.1, 1.0])
    assert info.value.message.startswith("nothing was sent: the step of the coupled pairs")
    assert fragment in info.value.message
    assert len(backend.sent) == 1


def test_the_dependent_never_outruns_its_velocity_to_follow_its_coupled_range():
    # The ankle at (pitch -0.45, roll 0.70); a client asks for pitch -0.60 in 12 ms,
    # where the roll may reach only 0.44: following it would take the roll 0.27 rad in
    # 12 ms, beyond its max velocity. The roll moves as far as it may, and the pitch
    # only as far as the box of that move stays in range. (It was forwarded whole: a
    # fuzz of direct clients then had the simulated NAO record 257 velocity
    # violations in 60 runs, now none.)
    coupled = next(c for c in NAO_V6.coupled if c.independent == "LAnklePitch")
    names = ["LAnklePitch", "LAnkleRoll"]
    net = shim.SafetyNet(TABLE, "clamp", TOL)
    base = [0.0] * N
    base[TABLE.index["LAnklePitch"]], base[TABLE.index["LAnkleRoll"]] = -0.45, 0.70
    net.set_base(base, 0.0)
    net.check_targets(names, [-0.45, 0.70], 0.0)
    last, t = (-0.45, 0.70), 0.0
    vmax = NAO_V6.joint("LAnkleRoll").max_velocity
    for _ in range(40):
        t += 0.012
        out_joints, out = net.check_targets(names, [-0.60, 0.70], t)
        now = tuple(dict(zip(out_joints, out, strict=True))[n] for n in names)
        assert abs(now[1] - last[1]) <= vmax * (0.012 + TOL) + 1e-12
        assert _box_in_table(coupled, last, now)
        last = now
    # It still gets there: the roll comes down first, then the pitch follows.
    assert last[0] == pytest.approx(-0.60)
    assert last[1] <= coupled.bounds_at(-0.60)[1]


def test_a_dependent_step_within_the_velocity_tolerance_and_in_range_passes_unchanged():
    # A late pitch step that spends most of the velocity slack (beyond half of it, within
    # all of it) with the head well inside its table: nothing to shorten. (The velocity
    # reach of the coupled check once cut it to half the slack, counted as "coupled".)
    net = shim.SafetyNet(TABLE, "clamp", TOL)
    net.set_base([0.0] * N, 0.0)
    net.check_targets(["HeadYaw", "HeadPitch"], [0.0, 0.0], 0.0)
    step = NAO_V6.joint("HeadPitch").max_velocity * (0.012 + 0.8 * TOL)
    _, out = net.check_targets(["HeadYaw", "HeadPitch"], [0.0, step], 0.012)
    assert out == [0.0, step]
    assert net.clamps == {}
