"""Property tests of the safety chain: 2,500 generated cases per property.

Each case draws a request (anything: in range, far out, NaN, inf), a valid last command,
an optional measurement and any elapsed time (negative, zero, NaN, huge), and checks one
invariant of :func:`nao_duet.robot.safety.apply_limits`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nao_duet.robot.joints import JOINT_NAMES, NAO_V6
from nao_duet.robot.safety import (
    ClampReason,
    SafetyConfig,
    apply_limits,
    limits_for,
    project_into_limits,
)

pytestmark = pytest.mark.slow  # ~3-6 s of CPU per property (2,500 cases); runs in CI

N = len(JOINT_NAMES)
PERIOD = NAO_V6.cycle_time
CONFIG = SafetyConfig()
LIMITS = limits_for(CONFIG)
MASTER, SLAVE = NAO_V6.index(NAO_V6.hip_master), NAO_V6.index(NAO_V6.hip_slave)
TOL = 1e-9
CASES = settings(
    max_examples=2_500,  # 10,000 took 4 of CI's 20 minutes; 20,000 cases in all
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

elapsed_times = st.one_of(
    st.floats(0.0, 0.05),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, PERIOD, 10 * PERIOD, -PERIOD, math.nan]),
)
# Hypothesis draws a seed and the elapsed time; numpy builds the case's structure and its
# 26-vectors from the seed, which keeps one case well under a millisecond.
SPECIAL_VALUES = np.array([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, -0.0])


def _valid_posture(fraction: np.ndarray) -> np.ndarray:
    return project_into_limits(NAO_V6.lower + fraction * (NAO_V6.upper - NAO_V6.lower), CONFIG)


STRUCTURE = st.tuples(
    st.integers(0, 2**32 - 1),  # seed of the case's structure and vectors
    elapsed_times,  # any elapsed time, from hypothesis itself (NaN, inf, negative, huge)
)
KINDS = ("in_range", "near", "far", "huge")  # where the request lies
MEASURED = ("none", "near", "any")


def _case(structure):
    # Two draws per case keep hypothesis' own cost near 0.3 ms; the seed picks the rest.
    seed, elapsed = structure
    rng = np.random.default_rng(seed)
    last = _valid_posture(rng.random(N))
    kind = KINDS[rng.integers(len(KINDS))]
    if kind == "in_range":
        request = NAO_V6.lower + rng.random(N) * (NAO_V6.upper - NAO_V6.lower)
    else:
        scale = {"near": 0.05, "far": 3.0, "huge": 1e6}[kind]
        request = last + rng.normal(size=N) * scale
    specials = int(rng.integers(0, N + 1))  # how many NaN, inf, 1e308 ... values
    where = rng.permutation(N)[:specials]
    request[where] = SPECIAL_VALUES[rng.integers(0, len(SPECIAL_VALUES), size=specials)]
    if rng.random() < 0.5:
        request[SLAVE] = request[MASTER]  # a consistent hip request
    measured = None
    measured_kind = MEASURED[rng.integers(len(MEASURED))]
    if measured_kind == "near":
        measured = last + rng.normal(size=N) * 0.05
    elif measured_kind == "any":
        measured = NAO_V6.lower + rng.random(N) * (NAO_V6.upper - NAO_V6.lower)
    if measured is not None:
        measured[rng.random(N) < 0.1] = math.nan  # unknown measurements
    return request, last, elapsed, measured


def cases():
    return STRUCTURE.map(_case)


@CASES
@given(cases())
def test_position_always_inside_the_margins(case):
    request, last, elapsed, measured = case
    command = apply_limits(request, last, elapsed, PERIOD, measured).command
    assert np.all(np.isfinite(command))
    assert np.all(command >= LIMITS.lower - TOL)
    assert np.all(command <= LIMITS.upper + TOL)
    # and never closer than the margin to a hard stop
    assert np.all(command >= NAO_V6.lower + CONFIG.hand_margin - TOL)


@CASES
@given(cases())
def test_coupled_ranges_hold_at_the_final_independent_value(case):
    request, last, elapsed, measured = case
    command = apply_limits(request, last, elapsed, PERIOD, measured).command
    for coupled in NAO_V6.coupled:
        x = command[NAO_V6.index(coupled.independent)]
        y = command[NAO_V6.index(coupled.dependent)]
        lo, hi = coupled.bounds(x)  # the table itself, without our margin
        assert lo - TOL <= y <= hi + TOL, (coupled.independent, x, coupled.dependent, y)


@CASES
@given(cases())
def test_velocity_step_bounded_for_any_elapsed_time(case):
    request, last, elapsed, measured = case
    command = apply_limits(request, last, elapsed, PERIOD, measured).command
    dt = min(elapsed, PERIOD) if math.isfinite(elapsed) and elapsed > 0 else 0.0
    allowed = NAO_V6.max_velocity * CONFIG.velocity_scale * dt
    assert np.all(np.abs(command - last) <= allowed + TOL)


@CASES
@given(cases())
def test_non_finite_requests_hold_the_last_command_and_are_counted(case):
    request, last, elapsed, measured = case
    result = apply_limits(request, last, elapsed, PERIOD, measured)
    reasons: dict[str, set[ClampReason]] = {}
    for clamp in result.clamps:
        reasons.setdefault(clamp.joint, set()).add(clamp.reason)
    for i in np.flatnonzero(~np.isfinite(request)):
        name = JOINT_NAMES[i]
        assert ClampReason.NON_FINITE in reasons[name]
        moved_by = reasons[name] - {ClampReason.NON_FINITE}
        # a held value only moves when another rule forces it (coupling, or a measurement)
        if result.command[i] != last[i] and i != SLAVE:  # the slave follows the master
            assert moved_by, name
    # every finite request that was changed has a reason
    for i in np.flatnonzero(np.isfinite(request) & (result.command != request)):
        assert JOINT_NAMES[i] in reasons


@CASES
@given(cases())
def test_hip_yaw_pitch_is_one_motor(case):
    request, last, elapsed, measured = case
    result = apply_limits(request, last, elapsed, PERIOD, measured)
    assert result.command[SLAVE] == result.command[MASTER]
    hip_reported = any(
        c.reason is ClampReason.HIP_COUPLING and c.joint == NAO_V6.hip_slave for c in result.clamps
    )
    master_value = request[MASTER] if math.isfinite(request[MASTER]) else last[MASTER]
    conflict = math.isfinite(request[SLAVE]) and request[SLAVE] != master_value
    assert hip_reported == conflict


def _case_any_start(structure):
    request, _valid_last, elapsed, measured = _case(structure)
    rng = np.random.default_rng(structure[0] + 1)
    # a start posture anywhere inside the hard stops: margins and coupled ranges ignored
    last = NAO_V6.lower + rng.random(N) * (NAO_V6.upper - NAO_V6.lower)
    last[SLAVE] = last[MASTER]
    return request, last, elapsed, measured


@CASES
@given(STRUCTURE.map(_case_any_start))
def test_any_start_posture_is_left_without_a_jump_and_inside_the_hard_stops(case):
    request, last, elapsed, measured = case
    command = apply_limits(request, last, elapsed, PERIOD, measured).command
    assert np.all(np.isfinite(command))
    assert np.all(command >= NAO_V6.lower) and np.all(command <= NAO_V6.upper)
    dt = min(elapsed, PERIOD) if math.isfinite(elapsed) and elapsed > 0 else 0.0
    allowed = NAO_V6.max_velocity * CONFIG.velocity_scale * dt
    assert np.all(np.abs(command - last) <= allowed + TOL)


def _box_in_table(coupled, x0, x1, d0, d1) -> bool:
    """Dense check, independent of the chain's own: every point of the box spanned by two
    commands of a pair lies in the table (the path of joints moving in any order)."""
    xs = np.linspace(min(x0, x1), max(x0, x1), 2001)
    inner = coupled.breakpoints[(coupled.breakpoints > xs[0]) & (coupled.breakpoints < xs[-1])]
    lo, hi = coupled.bounds(np.concatenate((xs, inner)))
    return bool(np.all(lo - TOL <= min(d0, d1)) and np.all(max(d0, d1) <= hi + TOL))


def _edge_case(structure):
    """A last command whose pairs' dependents sit on the narrowed range's edge, and a
    request that moves the independents by up to 0.5 rad (where the table's edges slope)."""
    seed, elapsed = structure
    rng = np.random.default_rng(seed)
    last = np.array(_valid_posture(rng.random(N)))
    request = last + rng.normal(size=N) * 0.05
    for coupled in NAO_V6.coupled:
        i, d = NAO_V6.index(coupled.independent), NAO_V6.index(coupled.dependent)
        lo, hi = LIMITS.coupled_bounds(coupled, np.array(last[i]))
        last[d] = float(lo) if rng.random() < 0.5 else float(hi)
        request[i] = last[i] + rng.uniform(-0.5, 0.5)
        request[d] = last[d] + rng.uniform(-0.5, 0.5)
    request[SLAVE] = request[MASTER]
    return request, last, elapsed, None


@CASES
@given(st.one_of(cases(), STRUCTURE.map(_edge_case)))
def test_a_coupled_pair_moving_in_any_order_stays_in_its_table(case):
    request, last, elapsed, measured = case
    command = apply_limits(request, last, elapsed, PERIOD, measured).command
    for coupled in NAO_V6.coupled:
        i, d = NAO_V6.index(coupled.independent), NAO_V6.index(coupled.dependent)
        assert _box_in_table(coupled, last[i], command[i], last[d], command[d]), (
            coupled.independent,
            (last[i], last[d]),
            (command[i], command[d]),
        )


def _box3_in_table(coupled, points) -> bool:
    xs = [p[0] for p in points]
    ds = [p[1] for p in points]
    return _box_in_table(coupled, min(xs), max(xs), min(ds), max(ds))


@CASES
@given(STRUCTURE.map(_edge_case), STRUCTURE.map(_edge_case))
def test_with_the_command_before_last_the_box_covers_a_late_message_too(first, second):
    # The joints may still be on their way from the command before last when the new one
    # arrives (the last came late): the box over all three must stay in the table.
    request, before, elapsed, _ = first
    last = np.array(apply_limits(request, before, PERIOD, PERIOD).command)
    request2 = second[0]
    command = apply_limits(request2, last, elapsed, PERIOD, None, CONFIG, NAO_V6, before).command
    for coupled in NAO_V6.coupled:
        i, d = NAO_V6.index(coupled.independent), NAO_V6.index(coupled.dependent)
        earlier = [(before[i], before[d]), (last[i], last[d])]
        if not _box3_in_table(coupled, earlier):
            continue  # the chain came in from outside: nothing to keep
        assert _box3_in_table(coupled, [*earlier, (command[i], command[d])]), coupled.independent
