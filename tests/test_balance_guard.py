"""The safety chain's balance and self-collision stage (robot/balance_guard.py).

Every check here is made with code independent of the stage's own: the centre of mass and
the soles with ik's kinematic tree (:class:`nao_duet.ik.model.NaoModel`, a separate FK),
the shapes' distances by dense sampling of the shared collision shapes, the support
polygon rebuilt from the foot outlines.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from fake_clock import FakeClock
from nao_duet.ik.model import DATA_FILE, NaoModel
from nao_duet.robot.balance_guard import GRAVITY, GuardConfig, GuardConfigError
from nao_duet.robot.joints import JOINT_NAMES, NAO_V6
from nao_duet.robot.safety import ClampReason, SafetyConfig, SafetyFilter, limits_for
from nao_duet.robot.streamer import Streamer, StreamerConfig

N = len(JOINT_NAMES)
PERIOD = 0.012
STAND = np.array(NAO_V6.posture("StandInit"), dtype=float)
GUARD = GuardConfig()
LIMITS = limits_for(SafetyConfig())
MODEL = NaoModel()
_RAW = json.loads(DATA_FILE.read_text())
_SHAPES = {s["name"]: s for s in _RAW["collision"]["shapes"]}
_PAIRS = [tuple(p) for p in _RAW["collision"]["self_pairs"] if tuple(p) != ("LFoot", "RFoot")]


# ------------------------------------------------------------------ independent checks


def _surface_points(shape: dict, rot: np.ndarray, pos: np.ndarray, n: int = 24):
    """Points in the torso frame standing for a shape: the axis of a capsule (with its
    radius), the centre of a sphere, a dense grid over a box's surface (radius 0)."""
    link = MODEL.link_index(shape["link"])
    r, p = rot[link], pos[link]
    if shape["type"] == "capsule":
        a, b = np.array(shape["from"]), np.array(shape["to"])
        local = a + np.linspace(0, 1, n)[:, None] * (b - a)
        return local @ r.T + p, shape["radius"]
    if shape["type"] == "sphere":
        return (np.array(shape["center"]) @ r.T + p)[None], shape["radius"]
    c, h = np.array(shape["center"]), np.array(shape["half"])
    g = np.linspace(-1, 1, 9)
    faces = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u, v = np.meshgrid(g, g)
            pts = np.zeros((u.size, 3))
            others = [k for k in range(3) if k != axis]
            pts[:, axis] = sign
            pts[:, others[0]], pts[:, others[1]] = u.ravel(), v.ravel()
            faces.append(pts)
    local = c + np.vstack(faces) * h
    return local @ r.T + p, 0.0


def independent_clearance(q: np.ndarray) -> float:
    """Smallest surface distance over the self-contact pairs [m], by sampling (it errs
    high by at most the sampling step, a few mm on a box; the checks allow for it)."""
    rot, pos = MODEL.link_poses(q)
    least = math.inf
    for a, b in _PAIRS:
        pa, ra = _surface_points(_SHAPES[a], rot, pos)
        pb, rb = _surface_points(_SHAPES[b], rot, pos)
        d = np.sqrt(((pa[:, None] - pb[None]) ** 2).sum(-1)).min() - ra - rb
        least = min(least, float(d))
    return least


def _hull_margin(points: np.ndarray, p: np.ndarray) -> float:
    """Signed distance of ``p`` inside the convex hull of ``points`` (2-D) [m]."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points)
    # Each facet: normal . x + offset <= 0 inside (outward unit normals).
    return float(-np.max(hull.equations[:, :2] @ p + hull.equations[:, 2]))


def sole_state(q: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """(right sole in the left sole's frame (4x4), CoM margin [m], CoM in the left sole's
    frame [m]) of one posture, with ik's kinematic tree."""
    poses = MODEL.forward(q)
    left, right = poses["l_sole"], poses["r_sole"]
    rel = np.linalg.inv(left) @ right
    com = MODEL.center_of_mass(q)
    com_in_left = (np.linalg.inv(left) @ np.array([*com, 1.0]))[:3]
    outline_l = MODEL.foot_outline["l_sole"]
    outline_r = MODEL.foot_outline["r_sole"]
    right_pts = (rel[:2, :2] @ outline_r.T).T + rel[:2, 3]
    margin = _hull_margin(np.vstack([outline_l, right_pts]), com_in_left[:2])
    return rel, margin, com_in_left


REFERENCE = sole_state(STAND)[0]


def sole_drift(q: np.ndarray) -> tuple[float, float]:
    """How far the right sole moved relative to the left from StandInit's: [m], [rad]."""
    rel = sole_state(q)[0]
    delta = np.linalg.inv(REFERENCE) @ rel
    angle = math.acos(min(1.0, (np.trace(delta[:3, :3]) - 1) / 2))
    return float(np.linalg.norm(delta[:3, 3])), angle


def _filter(start: np.ndarray = STAND) -> SafetyFilter:
    return SafetyFilter(start, PERIOD, guard=GuardConfig())


def _stream(f: SafetyFilter, targets, ticks_each: int = 1) -> list:
    out = []
    for target in targets:
        for _ in range(ticks_each):
            out.append(f(target, PERIOD))
    return out


def _reasons(results) -> dict[str, int]:
    counts: dict[str, int] = {}
    for r in results:
        for c in r.clamps:
            counts[c.reason.value] = counts.get(c.reason.value, 0) + 1
    return counts


# --------------------------------------------------------------------------- the tests


def _hand_into_thigh() -> np.ndarray:
    q = STAND.copy()
    q[NAO_V6.index("LShoulderPitch")] = 1.75  # arm down
    q[NAO_V6.index("LShoulderRoll")] = -0.25  # and in, across the thigh
    q[NAO_V6.index("LElbowYaw")] = 0.0
    q[NAO_V6.index("LElbowRoll")] = -0.05
    return q


def test_a_hand_driven_into_the_thigh_is_clamped_along_the_way():
    target = _hand_into_thigh()
    assert independent_clearance(target) < -0.005  # the target itself is inside the leg
    f = _filter()
    results = _stream(f, [target], ticks_each=150)
    sent = np.array([r.command for r in results])
    clearances = [independent_clearance(q) for q in sent[::5]] + [independent_clearance(sent[-1])]
    assert min(clearances) >= GUARD.collision_margin - 0.003  # sampling errs by < 3 mm
    assert _reasons(results).get("self_collision", 0) > 0
    # The joint-by-joint chain alone sends the hand into the leg.
    unguarded = _stream(SafetyFilter(STAND, PERIOD), [target], ticks_each=150)
    assert independent_clearance(unguarded[-1].command) < 0
    # Clamped where it meets the margin, not frozen far away: the hand came close.
    assert independent_clearance(sent[-1]) < GUARD.collision_margin + 0.012
    assert np.abs(sent[-1] - STAND).max() > 0.2


def test_the_streamer_runs_the_stage_by_default():
    clock = FakeClock(50.0)

    class Sink:
        position = STAND.copy()
        sent: list[np.ndarray] = []

        def send(self, names, angles):
            self.position = np.array(angles, dtype=float)
            self.sent.append(self.position.copy())

        def read_measured(self):
            return self.position.copy()

    sink = Sink()
    streamer = Streamer(sink, StreamerConfig(), clock=clock, sleep=clock.sleep)
    streamer.set_target(_hand_into_thigh())
    streamer.run(max_ticks=120)
    assert len(sink.sent) == 120
    assert min(independent_clearance(q) for q in sink.sent[::4]) >= GUARD.collision_margin - 0.003
    counts = streamer.filter.counts_by_joint()
    assert any("self_collision" in reasons for reasons in counts.values())


def test_legs_that_would_move_one_sole_are_corrected_and_the_soles_stay():
    target = STAND.copy()
    target[NAO_V6.index("RHipRoll")] = -0.3  # spread the right leg: the foot would move
    target[NAO_V6.index("LKneePitch")] = 1.2  # and bend one knee alone
    f = _filter()
    results = _stream(f, [target], ticks_each=80)
    for r in results[::4] + results[-1:]:
        drift, turn = sole_drift(r.command)
        assert drift <= GUARD.sole_tolerance + 1e-4
        assert turn <= GUARD.sole_rotation_tolerance + 1e-4
    assert _reasons(results).get("feet", 0) > 0
    # Corrected, not frozen: the left knee still bends (the other joints follow it).
    knee = NAO_V6.index("LKneePitch")
    assert results[-1].command[knee] > STAND[knee] + 0.03


def test_a_posture_that_would_topple_is_stopped_at_the_margin():
    # Lean the whole body back over the heels: hips and ankles together.
    target = STAND.copy()
    for side in "LR":
        target[NAO_V6.index(f"{side}AnklePitch")] = 0.5
        target[NAO_V6.index(f"{side}HipPitch")] = 0.3
        target[NAO_V6.index(f"{side}KneePitch")] = -0.05
    assert sole_state(target)[1] < 0  # unbalanced as asked
    f = _filter()
    results = _stream(f, [target], ticks_each=300)
    margins = [sole_state(r.command)[1] for r in results[::5]]
    assert min(margins) >= GUARD.com_margin - 1e-6
    reasons = _reasons(results)
    assert reasons.get("balance_static", 0) + reasons.get("balance_dynamic", 0) > 0
    # Stopped where the margin is, not frozen at the start: it leaned as far as allowed (a
    # held posture's ZMP is its centre of mass, so the larger margin is the one that binds).
    assert sole_state(results[-1].command)[1] < max(GUARD.com_margin, GUARD.zmp_margin) + 0.01


def test_a_fast_arm_swing_is_slowed_to_keep_the_zmp_inside():
    up = STAND.copy()
    for side in "LR":
        up[NAO_V6.index(f"{side}ShoulderPitch")] = -1.2  # both arms raised
    down = STAND.copy()
    for side in "LR":
        down[NAO_V6.index(f"{side}ShoulderPitch")] = 1.7
    f = SafetyFilter(up, PERIOD, guard=GuardConfig())
    slowed = _stream(f, [down], ticks_each=300)  # 194 ticks at the 35 mm margin, 96 at 25
    free = SafetyFilter(up, PERIOD)
    fast = _stream(free, [down], ticks_each=300)
    assert _reasons(slowed).get("balance_dynamic", 0) > 0

    def worst_zmp(results) -> float:
        com = np.array([sole_state(r.command)[2] for r in results])
        b = GUARD.zmp_baseline
        accel = (com[2 * b :] - 2 * com[b:-b] + com[: -2 * b]) / (b * PERIOD) ** 2
        zmp = com[2 * b :, :2] - com[2 * b :, 2:3] / GRAVITY * accel[:, :2]
        rel = sole_state(STAND)[0]
        pts = np.vstack(
            [
                MODEL.foot_outline["l_sole"],
                (rel[:2, :2] @ MODEL.foot_outline["r_sole"].T).T + rel[:2, 3],
            ]
        )
        return min(_hull_margin(pts, z) for z in zmp)

    assert worst_zmp(fast) < GUARD.zmp_margin  # the unguarded swing leaves the margin
    assert worst_zmp(slowed) >= GUARD.zmp_margin - 1e-6
    # Slowed, not stopped: the arms still get down, later than unguarded.
    pitch = NAO_V6.index("LShoulderPitch")
    assert slowed[-1].command[pitch] == pytest.approx(1.7, abs=1e-6)
    arrival = [
        next(i for i, r in enumerate(rs) if r.command[pitch] >= 1.7 - 1e-6) for rs in (fast, slowed)
    ]
    assert arrival[1] > arrival[0]


@pytest.mark.slow
def test_random_targets_never_send_an_unbalanced_or_self_colliding_posture():
    """Property test, seeded: 3000 commands from 60 random target sequences (uniform in
    the joint ranges, jumps from stop to stop, NaN joints, arms aimed into the body, legs
    aimed anywhere). Every sent posture: CoM >= com_margin inside the polygon, every
    shape pair >= collision_margin apart, the soles where they started, and still within
    the limits and velocity steps (the chain's own invariants)."""
    rng = np.random.default_rng(2026)
    sequences, ticks = 60, 50
    checked = 0
    reasons: dict[str, int] = {}
    for k in range(sequences):
        f = _filter()
        last = f.last_command
        for t in range(ticks):
            if t % 10 == 0:
                kind = k % 4
                target = rng.uniform(NAO_V6.lower, NAO_V6.upper)
                if kind == 1:  # stop to stop
                    target = np.where(rng.random(N) < 0.5, NAO_V6.lower, NAO_V6.upper) * 1.2
                elif kind == 2:  # arms into the body, legs standing
                    target = STAND.copy()
                    arm = [NAO_V6.index(n) for n in NAO_V6.expand(["LArm", "RArm"])]
                    target[arm] = rng.uniform(NAO_V6.lower[arm], NAO_V6.upper[arm])
                if rng.random() < 0.2:
                    target[rng.random(N) < 0.3] = np.nan
            result = f(target, PERIOD)
            q = result.command
            assert np.all(q >= NAO_V6.lower - 1e-12) and np.all(q <= NAO_V6.upper + 1e-12)
            assert np.all(np.abs(q - last) <= NAO_V6.max_velocity * 0.9 * PERIOD + 1e-9)
            last = q
            _, margin, _ = sole_state(q)
            assert margin >= GUARD.com_margin - 1e-6, (k, t, margin)
            drift, turn = sole_drift(q)
            assert drift <= GUARD.sole_tolerance + 1e-4 and turn <= 0.01, (k, t, drift, turn)
            if t % 5 == 4:  # the sampled distance check is the slow one
                clear = independent_clearance(q)
                assert clear >= GUARD.collision_margin - 0.003, (k, t, clear)
            checked += 1
            for c in result.clamps:
                reasons[c.reason.value] = reasons.get(c.reason.value, 0) + 1
    assert checked == sequences * ticks == 3000
    for reason in ("feet", "self_collision"):
        assert reasons.get(reason, 0) > 0, reasons
    assert reasons.get("balance_static", 0) + reasons.get("balance_dynamic", 0) > 0, reasons


def test_unsent_commands_leave_the_stage_as_before():
    f = _filter()
    target = STAND.copy()
    target[NAO_V6.index("LShoulderPitch")] = 0.0
    first = f(target, PERIOD).command
    f.unsend()
    again = f(target, PERIOD).command
    np.testing.assert_array_equal(first, again)


def test_a_robot_that_is_not_standing_passes_through():
    lying = STAND.copy()
    lying[NAO_V6.index("LHipRoll")] = 0.5  # one foot out to the side, off the floor
    f = SafetyFilter(lying, PERIOD, guard=GuardConfig())
    assert f.guard is not None and not f.guard.active
    target = lying.copy()
    target[NAO_V6.index("RHipRoll")] = -0.3
    r = f(target, PERIOD)
    assert not [c for c in r.clamps if c.reason is ClampReason.FEET]


def test_bad_settings_are_refused_with_their_name():
    with pytest.raises(GuardConfigError, match="com_margin"):
        GuardConfig(com_margin=-0.01)
    with pytest.raises(GuardConfigError, match="zmp_baseline"):
        GuardConfig(zmp_baseline=0)
    with pytest.raises(GuardConfigError, match="fractions"):
        GuardConfig(fractions=1.5)
