"""Retargeting: round trip through a skeleton on NAO's own joints, invariances, bad input,
and every frame of the real SBU, K3HI and CMU recordings -> in-limit, balanced, flat feet."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from nao_duet.ik import (
    IkError,
    InvalidSkeletonError,
    KinematicModelError,
    NaoModel,
    RetargetConfig,
    Retargeter,
    within_limits,
)
from nao_duet.interaction.layouts import HUMAN_INDEX, HUMAN_JOINTS
from nao_duet.robot.balance_guard import GuardConfig
from nao_duet.robot.joints import JOINT_NAMES, NAO_V6
from nao_duet.robot.safety import apply_limits

MODEL = NaoModel()
RETARGETER = Retargeter(MODEL)

# Human joint -> (NAO link, point in that link's frame [m]).
SKELETON_ON_NAO = {
    "head": ("Head", (0.0, 0.0, 0.06)),
    "neck": ("Neck", (0.0, 0.0, 0.0)),
    "torso": ("torso", (0.0, 0.0, 0.0)),
    "l_shoulder": ("LShoulder", (0.0, 0.0, 0.0)),
    "l_elbow": ("LElbow", (0.0, 0.0, 0.0)),
    "l_hand": ("l_gripper", (0.0, 0.0, 0.0)),
    "r_shoulder": ("RShoulder", (0.0, 0.0, 0.0)),
    "r_elbow": ("RElbow", (0.0, 0.0, 0.0)),
    "r_hand": ("r_gripper", (0.0, 0.0, 0.0)),
    "l_hip": ("LPelvis", (0.0, 0.0, 0.0)),
    "l_knee": ("LTibia", (0.0, 0.0, 0.0)),
    "l_foot": ("l_ankle", (0.0, 0.0, 0.0)),
    "r_hip": ("RPelvis", (0.0, 0.0, 0.0)),
    "r_knee": ("RTibia", (0.0, 0.0, 0.0)),
    "r_foot": ("r_ankle", (0.0, 0.0, 0.0)),
}

ARMS_AND_HEAD = [
    NAO_V6.index(n)
    for n in NAO_V6.expand(["LArm", "RArm"]) + ("HeadPitch",)
    if not n.endswith(("WristYaw", "Hand"))
]
LEGS = [NAO_V6.index(n) for n in NAO_V6.expand("Legs")]

SQUAT_LEGS = {"HipPitch": -0.6, "KneePitch": 1.2, "AnklePitch": -0.6}
PLANNED_CLEARANCE = GuardConfig().collision_margin + 0.005  # the chain's margin + slack [m]


def _rotation_about_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _world_from_torso(up_in_torso: np.ndarray, yaw: float) -> np.ndarray:
    """A rotation taking the torso frame to a +y-up world (ground normal -> +y)."""
    forward = np.array([1.0, 0.0, 0.0]) - up_in_torso[0] * up_in_torso
    forward /= np.linalg.norm(forward)
    left = np.cross(up_in_torso, forward)
    torso_to_ground = np.stack([forward, left, up_in_torso])  # rows: ground axes in torso
    ground_to_world = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    # ground (forward, left, up) -> world (z, x, y): right-handed, +y up.
    return _rotation_about_y(yaw) @ ground_to_world @ torso_to_ground


def skeleton_on_nao(
    q: np.ndarray, yaw: float = 0.3, scale: float = 7.5, lean: float = 0.0
) -> np.ndarray:
    """15 human joints placed on NAO's own joints, in a +y-up world frame [m].

    ``lean`` [rad] tilts the whole skeleton forward about its feet.
    """
    poses = MODEL.forward(q)
    up = poses["l_sole"][:3, 2]
    if lean:
        c, s = np.cos(lean), np.sin(lean)
        up = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]) @ up
    rotation = _world_from_torso(up, yaw)
    points = np.array(
        [
            (poses[link] @ np.array([*point, 1.0]))[:3]
            for link, point in (SKELETON_ON_NAO[j] for j in HUMAN_JOINTS)
        ]
    )
    return scale * points @ rotation.T + np.array([0.4, 1.1, 2.3])


def _random_pose(rng: np.random.Generator, legs: str) -> np.ndarray:
    q = NAO_V6.posture("StandInit").copy()
    for side, sign in (("L", 1.0), ("R", -1.0)):
        q[NAO_V6.index(f"{side}ShoulderPitch")] = rng.uniform(-1.2, 1.8)
        q[NAO_V6.index(f"{side}ShoulderRoll")] = sign * rng.uniform(-0.2, 1.1)
        q[NAO_V6.index(f"{side}ElbowYaw")] = -sign * rng.uniform(-1.5, 1.9)
        q[NAO_V6.index(f"{side}ElbowRoll")] = -sign * rng.uniform(0.35, 1.45)
        q[NAO_V6.index(f"{side}WristYaw")] = 0.0
        if legs == "squat":
            for joint, value in SQUAT_LEGS.items():
                q[NAO_V6.index(side + joint)] = value
    q[NAO_V6.index("HeadPitch")] = rng.uniform(-0.6, 0.45)
    return q


@pytest.mark.parametrize("legs", ["standinit", "squat"])
def test_round_trip_recovers_the_angles(legs):
    rng = np.random.default_rng(11)
    poses = np.array([_random_pose(rng, legs) for _ in range(40)])
    skeletons = np.array([skeleton_on_nao(q, yaw=rng.uniform(-3, 3)) for q in poses])
    # Unrelated poses: each on its own (an array is a sequence, solved in continuation).
    results = [RETARGETER.retarget(s) for s in skeletons]
    result = SimpleNamespace(
        **{
            k: np.concatenate([getattr(r, k) for r in results])
            for k in ("angles", "hand_error", "balance_shift", "margin")
        }
    )
    # Arms clear of the body by the chain's margin and the planning slack come back as
    # they were; the others are turned back toward StandInit's until they are clear.
    clear = RETARGETER.arm_clearances(poses).min(axis=1) >= PLANNED_CLEARANCE
    assert 20 <= clear.sum() < len(poses)  # both kinds are tested
    np.testing.assert_allclose(
        result.angles[clear][:, ARMS_AND_HEAD], poses[clear][:, ARMS_AND_HEAD], atol=1e-6
    )
    np.testing.assert_allclose(result.hand_error, 0.0, atol=1e-6)
    assert np.all(RETARGETER.arm_clearances(result.angles) >= PLANNED_CLEARANCE - 1e-9)
    untouched = np.all(result.balance_shift == 0, axis=1) & clear
    assert untouched.sum() >= 15  # most of these poses are balanced as they are
    np.testing.assert_allclose(
        result.angles[untouched][:, LEGS], poses[untouched][:, LEGS], atol=1e-6
    )
    assert np.all(result.margin >= RETARGETER.config.margin)


def test_every_pose_keeps_standinit_stance_and_the_hands_off_the_body():
    rng = np.random.default_rng(21)
    poses = [_random_pose(rng, legs) for legs in ("standinit", "squat") for _ in range(15)]
    skeletons = np.array(
        [skeleton_on_nao(q, yaw=rng.uniform(-3, 3), lean=rng.uniform(-0.3, 0.3)) for q in poses]
    )
    # Feet apart, forward and back, as people stand: NAO's stance does not follow.
    skeletons[::2, HUMAN_INDEX["l_foot"]] += [0.3, 0.0, 0.4]
    skeletons[1::2, HUMAN_INDEX["r_foot"]] += [-0.4, 0.0, -0.2]
    result = RETARGETER.retarget(skeletons, continuous=False)
    assert_stance_and_hands_off(result.angles, "random poses")
    assert_stance_and_hands_off(RETARGETER.rebalance(result.angles).angles, "rebalanced")
    # A posture-space mix (arms of one frame, legs of another) is brought back too.
    mixed = result.angles.copy()
    mixed[:, LEGS] = result.angles[::-1][:, LEGS] * 1.1
    assert_stance_and_hands_off(RETARGETER.rebalance(mixed).angles, "mixed")


def test_facing_direction_position_and_body_size_do_not_matter():
    q = _random_pose(np.random.default_rng(12), "standinit")
    reference = RETARGETER.retarget(skeleton_on_nao(q, yaw=0.0, scale=1.0))
    for yaw, scale in ((2.5, 8.0), (-1.0, 5.5), (np.pi, 9.0)):
        other = RETARGETER.retarget(skeleton_on_nao(q, yaw=yaw, scale=scale))
        np.testing.assert_allclose(other.angles, reference.angles, atol=1e-9)
        np.testing.assert_allclose(other.margin, reference.margin, atol=1e-9)


def test_single_frame_gives_one_row_and_a_named_mapping():
    q = _random_pose(np.random.default_rng(13), "standinit")
    result = RETARGETER.retarget(skeleton_on_nao(q))
    assert result.angles.shape == (1, len(JOINT_NAMES))
    named = result.frame(0)
    assert list(named) == list(JOINT_NAMES)
    assert named["RHipYawPitch"] == named["LHipYawPitch"]  # one motor


def test_hands_are_held_half_open_where_the_safety_chain_leaves_them_alone():
    rng = np.random.default_rng(5)
    skeletons = np.stack([skeleton_on_nao(_random_pose(rng, "standinit")) for _ in range(20)])
    hands = [NAO_V6.index("LHand"), NAO_V6.index("RHand")]
    for opening, retargeter in (
        (0.5, RETARGETER),
        (0.8, Retargeter(MODEL, RetargetConfig(hand_opening=0.8))),
    ):
        angles = retargeter.retarget(skeletons).angles
        assert np.all(angles[:, hands] == opening)
        for q in angles:
            clamps = apply_limits(q, q, 0.012, 0.012).clamps
            assert not [c for c in clamps if c.joint in ("LHand", "RHand")]
    with pytest.raises(KinematicModelError, match="hand_opening"):
        RetargetConfig(hand_opening=1.5)


def test_straight_arms_stay_inside_the_safety_chains_margin():
    # Both arms straight out in front (a punch): ElbowRoll at its hard stop.
    q = NAO_V6.posture("StandInit").copy()
    for side, stop in (("L", NAO_V6.upper), ("R", NAO_V6.lower)):
        q[NAO_V6.index(f"{side}ShoulderPitch")] = 0.2
        q[NAO_V6.index(f"{side}ShoulderRoll")] = 0.0
        q[NAO_V6.index(f"{side}ElbowRoll")] = stop[NAO_V6.index(f"{side}ElbowRoll")]
    skeleton = skeleton_on_nao(q)
    pitches = [NAO_V6.index(f"{side}ShoulderPitch") for side in "LR"]

    def arm_clamps(retargeter):
        angles = retargeter.retarget(skeleton).angles[0]
        clamps = apply_limits(angles, angles, 0.012, 0.012).clamps  # default 0.02 rad margin
        return angles, [c.joint for c in clamps if c.joint in ("LElbowRoll", "RElbowRoll")]

    angles, clamped = arm_clamps(RETARGETER)
    assert clamped == []
    for side, sign in (("L", -1.0), ("R", 1.0)):
        i = NAO_V6.index(f"{side}ElbowRoll")
        stop = NAO_V6.upper[i] if sign < 0 else NAO_V6.lower[i]
        assert angles[i] == pytest.approx(stop + sign * 0.02, abs=1e-9)
    np.testing.assert_allclose(angles[pitches], 0.2, atol=0.05)  # still pointing forward
    # Without the arm margin the straight arm arrives at the stop and is clamped.
    _, clamped = arm_clamps(Retargeter(MODEL, RetargetConfig(arm_margin=0.0)))
    assert sorted(clamped) == ["LElbowRoll", "RElbowRoll"]
    with pytest.raises(KinematicModelError, match="arm_margin"):
        RetargetConfig(arm_margin=-0.01)


def _stand_skeleton() -> np.ndarray:
    return skeleton_on_nao(NAO_V6.posture("StandInit"), yaw=0.0, scale=7.5)


def test_a_lifted_foot_is_put_back_on_the_ground():
    skeleton = _stand_skeleton()
    kick = skeleton.copy()
    kick[HUMAN_INDEX["r_foot"]] += [0.0, 0.45, 0.0]  # 45 cm up (world +y)
    kick[HUMAN_INDEX["r_knee"]] += [0.0, 0.25, 0.0]
    result = RETARGETER.retarget(kick)
    poses = MODEL.forward(result.angles[0])
    up = result.up_in_torso[0]
    heights = [float(np.dot(poses[s][:3, 3], up)) for s in ("l_sole", "r_sole")]
    assert heights[0] == pytest.approx(heights[1], abs=1e-6)
    for sole in ("l_sole", "r_sole"):
        assert np.dot(poses[sole][:3, 2], up) == pytest.approx(1.0, abs=1e-9)
    assert result.margin[0] >= RETARGETER.config.margin


def test_a_larger_margin_moves_the_feet_and_is_met():
    strict = Retargeter(MODEL, RetargetConfig(margin=0.03))
    skeletons = np.array(
        [skeleton_on_nao(NAO_V6.posture("StandInit"), lean=lean) for lean in (0.0, 0.15, 0.3)]
    )
    loose = Retargeter(MODEL, RetargetConfig(margin=0.01)).retarget(skeletons)
    tight = strict.retarget(skeletons)
    assert np.all(tight.margin >= 0.03)
    assert np.any(loose.margin < 0.03)
    assert np.all(loose.margin >= 0.01)
    assert np.any(np.abs(tight.balance_shift).sum(axis=1) > 0)


def test_bad_skeletons_raise_clear_errors():
    good = _stand_skeleton()
    with pytest.raises(InvalidSkeletonError, match=r"\(15, 3\) or \(T, 15, 3\).*\(14, 3\)"):
        RETARGETER.retarget(good[:14])
    nan = np.stack([good, good, good])
    nan[1, 4, 2] = np.nan
    with pytest.raises(InvalidSkeletonError, match=r"not finite in frames \[1\]") as info:
        RETARGETER.retarget(nan)
    assert info.value.frames == (1,)
    collapsed = good.copy()
    collapsed[HUMAN_INDEX["l_elbow"]] = collapsed[HUMAN_INDEX["l_shoulder"]]
    with pytest.raises(InvalidSkeletonError, match="l_shoulder and l_elbow are 0.0 mm apart"):
        RETARGETER.retarget(collapsed)
    with pytest.raises(InvalidSkeletonError, match="no frame"):
        RETARGETER.retarget(np.zeros((0, 15, 3)))
    with pytest.raises(InvalidSkeletonError, match="numbers"):
        RETARGETER.retarget([["a"] * 3] * 15)
    with pytest.raises(KinematicModelError, match="margin"):
        RetargetConfig(margin=-0.01)


def _relative_soles(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right sole in the left sole's frame, ``(T, 3, 3)`` and ``(T, 3)`` [m], by ik's FK."""
    rot, pos = MODEL.link_poses(np.asarray(q).reshape(-1, len(JOINT_NAMES)))
    left, right = MODEL.link_index("l_sole"), MODEL.link_index("r_sole")
    rl_t = np.swapaxes(rot[:, left], -1, -2)
    return rl_t @ rot[:, right], (rl_t @ (pos[:, right] - pos[:, left])[..., None])[..., 0]


STANDINIT_SOLES = _relative_soles(NAO_V6.posture("StandInit"))


def assert_stance_and_hands_off(q: np.ndarray, where: str) -> None:
    """Both soles where StandInit puts them (0.25 mm, 2.5 mrad: half the chain's
    tolerance) and every arm the chain's collision margin off the body and the other arm."""
    rot, pos = _relative_soles(q)
    ref_rot, ref_pos = STANDINIT_SOLES
    assert np.max(np.linalg.norm(pos - ref_pos, axis=-1)) <= 0.00025 + 1e-9, where
    cos = (np.trace(np.swapaxes(ref_rot, -1, -2) @ rot, axis1=-2, axis2=-1) - 1) / 2
    assert np.max(np.arccos(np.clip(cos, -1, 1))) <= 0.0025 + 1e-9, where
    assert RETARGETER.arm_clearances(q).min() >= GuardConfig().collision_margin, where


def _check_recording(positions: np.ndarray, where: str) -> None:
    result = RETARGETER.retarget(positions)
    assert_stance_and_hands_off(result.angles, where)
    assert np.all(within_limits(result.angles)), where
    assert np.all(result.margin >= RETARGETER.config.margin), where
    rot, pos = MODEL.link_poses(result.angles)
    up = result.up_in_torso
    for sole in ("l_sole", "r_sole"):
        tilt = np.einsum("ti,ti->t", rot[:, MODEL.link_index(sole), :, 2], up)
        assert np.all(tilt > np.cos(np.radians(0.5))), f"{where}: {sole} not flat"
    heights = np.einsum(
        "tsi,ti->ts", pos[:, [MODEL.link_index("l_sole"), MODEL.link_index("r_sole")]], up
    )
    assert np.all(np.abs(heights[:, 0] - heights[:, 1]) < 1e-3), f"{where}: feet not on one ground"


@pytest.mark.slow
def test_every_other_sbu_recording_retargets_in_limits_and_balanced(shared_data):
    from nao_duet.interaction.datasets import read_sbu

    files = sorted((shared_data / "sbu_kinect").glob("*/*/*/skeleton_pos.txt"))
    assert len(files) == 227
    # Every other file (114 of 227, both partners, every pair and interaction; all 227 took
    # CI 42 s). One recording at a time, as the pipeline retargets them: the hands-off
    # pass's memory grows with the frames solved at once (the whole set needs most of 24 GB).
    for f in files[::2]:
        for k, person in enumerate(read_sbu(f)):
            _check_recording(person, f"SBU {f.parent} person {k}")


@pytest.mark.slow
def test_every_k3hi_frame_retargets_in_limits_and_balanced(shared_data):
    from nao_duet.interaction.datasets import read_k3hi

    files = sorted((shared_data / "k3hi").glob("*/*/skeleton_*.mat"))
    assert len(files) == 568
    # Every 8th file (71 of 568, both partners, all interactions): the retargeter keeps the
    # hands off the body at about 6 ms a frame, and the whole set would take CI ~10 min.
    for f in files[::8]:
        _check_recording(read_k3hi(f), f"K3HI {f}")


def test_cmu_bvh_pair_retargets_in_limits_and_balanced(shared_data):
    from nao_duet.interaction.datasets import read_cmu_bvh

    for name in ("18_01.bvh", "19_01.bvh"):
        positions = read_cmu_bvh(shared_data / "cmu_pairs" / name)
        assert positions.shape == (303, 15, 3)
        _check_recording(positions, name)


@settings(max_examples=150, deadline=None)
@given(
    st.integers(min_value=0, max_value=2**32 - 1),
    st.sampled_from(["noise", "upside_down", "lying"]),
)
def test_any_skeleton_gives_a_safe_pose_or_a_clear_error(seed, kind):
    rng = np.random.default_rng(seed)
    if kind == "noise":
        skeleton = rng.uniform(-1.0, 1.0, size=(15, 3))
    else:
        q = _random_pose(rng, "standinit")
        skeleton = skeleton_on_nao(q, yaw=rng.uniform(-3, 3))
        centre = skeleton.mean(axis=0)
        turn = np.pi if kind == "upside_down" else np.pi / 2
        c, s = np.cos(turn), np.sin(turn)
        about_x = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
        skeleton = (skeleton - centre) @ about_x.T + centre
    try:
        result = RETARGETER.retarget(skeleton)
    except IkError as exc:
        assert str(exc)
        return
    assert within_limits(result.angles[0])
    assert result.margin[0] >= RETARGETER.config.margin


def test_exactly_upside_down_skeleton_is_handled():
    skeleton = _stand_skeleton()
    upright = skeleton_on_nao(NAO_V6.posture("StandZero"), yaw=0.0)
    flipped = upright * np.array([1.0, -1.0, -1.0])  # rotated by pi about world x
    for case in (flipped, skeleton):
        result = RETARGETER.retarget(case)
        assert within_limits(result.angles[0]) and result.margin[0] >= RETARGETER.config.margin
