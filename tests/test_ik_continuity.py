"""Retargeting a moving skeleton gives a moving NAO, not one that flips between poses.

A human arm can be copied by NAO arm poses far apart (ShoulderPitch or ElbowYaw turned
the other way round past the back), and a frame solved alone may pick either. These
tests move skeletons smoothly and check that the joints move smoothly too, that a switch
of pose happens once and only for a clearly better hand, and that the feet move a little
when the body leans a little.
"""

from __future__ import annotations

import pathlib

import numpy as np
import pytest
from human_skeletons import STANDING
from nao_duet.ik import InvalidAnglesError, Retargeter
from nao_duet.ik.arm import JUMP_RAD
from nao_duet.interaction.datasets import read_sbu
from nao_duet.interaction.layouts import HUMAN_INDEX
from nao_duet.launch.live import CharacterModeProducer
from nao_duet.robot.joints import NAO_V6

RETARGETER = Retargeter()
ARM_JOINTS = [
    NAO_V6.index(side + joint)
    for side in "LR"
    for joint in ("ShoulderPitch", "ShoulderRoll", "ElbowYaw", "ElbowRoll")
]
LEG_JOINTS = [
    NAO_V6.index(side + joint)
    for side in "LR"
    for joint in ("HipRoll", "HipPitch", "KneePitch", "AnklePitch", "AnkleRoll")
]


def left_arm_along(directions: np.ndarray) -> np.ndarray:
    """STANDING with the left arm straight along each unit direction (world: +x the
    person's left, +y up, +z forward) [m]."""
    shoulder = STANDING[HUMAN_INDEX["l_shoulder"]]
    frames = np.repeat(STANDING[None], len(directions), axis=0)
    frames[:, HUMAN_INDEX["l_elbow"]] = shoulder + 0.28 * directions
    frames[:, HUMAN_INDEX["l_hand"]] = shoulder + 0.54 * directions
    return frames


def raised_behind(behind_deg: float, elevation_deg: np.ndarray) -> np.ndarray:
    """The left arm out to the side, ``behind_deg`` behind the shoulders' plane, at each
    elevation (negative: below the horizontal)."""
    b, e = np.radians(behind_deg), np.radians(elevation_deg)
    return left_arm_along(
        np.stack([np.cos(e) * np.cos(b), np.sin(e), -np.cos(e) * np.sin(b)], axis=-1)
    )


def largest_step(angles: np.ndarray, joints: list[int]) -> float:
    return float(np.abs(np.diff(angles[:, joints], axis=0)).max())


@pytest.mark.parametrize(
    ("behind_deg", "elevation_deg"),
    [(10.0, np.linspace(-20.0, 20.0, 400)), (15.0, np.linspace(-0.5, 0.5, 11))],
)
def test_an_arm_raised_through_the_horizontal_behind_the_body_does_not_flip(
    behind_deg, elevation_deg
):
    # Directly behind the shoulder ShoulderPitch would be +-pi, beyond both its limits:
    # each frame alone jumped between +2.07 and -2.07 as the arm passed the horizontal.
    result = RETARGETER.retarget(raised_behind(behind_deg, elevation_deg))
    assert largest_step(result.angles, ARM_JOINTS) < 0.2
    alone = np.concatenate(
        [RETARGETER.retarget(f).angles for f in raised_behind(behind_deg, elevation_deg)]
    )
    assert largest_step(alone, ARM_JOINTS) > 3.0  # the same frames one at a time do flip


def test_a_switch_of_pose_happens_rarely_and_buys_a_better_hand():
    # A straight arm swept horizontally from 30 deg in front to 30 deg behind: NAO cannot
    # follow it behind its back, so somewhere it must change pose, and then not back.
    a = np.radians(np.linspace(30.0, -30.0, 400))
    skeletons = left_arm_along(np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], axis=-1))
    result = RETARGETER.retarget(skeletons)
    steps = np.abs(np.diff(result.angles[:, ARM_JOINTS], axis=0)).max(axis=1)
    switches = np.nonzero(steps > JUMP_RAD)[0]
    # Out of the front (the arm passes NAO's ShoulderRoll stop) and past the back.
    assert 1 <= len(switches) <= 2
    for t in switches:
        assert result.hand_error[t + 1, 0] < result.hand_error[t, 0]


def test_a_stream_one_frame_at_a_time_gives_the_sequence():
    skeletons = raised_behind(10.0, np.linspace(-20.0, 20.0, 120))
    sequence = RETARGETER.retarget(skeletons).angles
    last = None
    for t, skeleton in enumerate(skeletons):
        angles = RETARGETER.retarget(skeleton, previous=last).angles[0]
        np.testing.assert_array_equal(angles, sequence[t])
        last = angles


def test_the_live_producer_continues_from_its_last_frame_until_reset():
    calls = []

    def retarget_one(skeleton, previous):
        calls.append(None if previous is None else previous.copy())
        return RETARGETER.retarget(skeleton, previous).angles[0]

    class Responder:
        def push(self, positions):
            return type("Response", (), {"skeleton": positions})()

        def reset(self):
            pass

    class Model:
        class reactor_features:  # noqa: N801 - stands in for an encoder object
            @staticmethod
            def decode(features):
                return STANDING[None]

        class reactor_space:  # noqa: N801
            dim = 1

            @staticmethod
            def back_project(z):
                return np.zeros((1, 1))

    class Latency:
        def add(self, name, seconds):
            pass

    producer = CharacterModeProducer(Responder(), retarget_one, Model())
    frames = raised_behind(10.0, np.linspace(-20.0, 20.0, 4))
    outputs = [producer(f, Latency()) for f in frames[:3]]
    producer.reset()
    producer(frames[3], Latency())
    assert calls[0] is None  # the neutral pose
    assert calls[1] is None  # the first frame
    np.testing.assert_array_equal(calls[2], outputs[0])
    np.testing.assert_array_equal(calls[3], outputs[1])
    assert calls[4] is None  # after reset


@pytest.mark.parametrize(
    ("previous", "message"),
    [
        (np.zeros(25), r"got shape \(25,\)"),
        (np.full(26, np.nan), "non-finite values"),
        ("StandInit", "got str"),
    ],
)
def test_previous_must_be_26_finite_angles(previous, message):
    with pytest.raises(InvalidAnglesError, match=message):
        RETARGETER.retarget(STANDING, previous=previous)


def test_leaning_a_little_further_moves_the_legs_a_little():
    # The feet move under the centre of mass from where the margin falls below its aim;
    # they used to start at the required margin and jump 10 mm at once (knee 0.14 rad).
    feet = (STANDING[HUMAN_INDEX["l_foot"]] + STANDING[HUMAN_INDEX["r_foot"]]) / 2
    frames = []
    for a in np.radians(np.arange(0.0, 40.0, 0.05)):
        c, s = np.cos(a), np.sin(a)
        tilt = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
        frames.append((STANDING - feet) @ tilt.T + feet)
    result = RETARGETER.retarget(np.array(frames))
    assert np.any(result.balance_shift[:, 0] > 0.005)  # the feet did have to move
    assert largest_step(result.angles, LEG_JOINTS) < 0.03


def test_refinement_never_returns_a_worse_arm_than_it_started_with():
    rng = np.random.default_rng(3)
    for solver in RETARGETER._arm_solvers:
        g = solver.g
        for _ in range(300):
            q = [float(rng.uniform(lo, hi)) for lo, hi in zip(g.lower, g.upper_limit, strict=True)]
            q[int(rng.integers(4))] = g.upper_limit[int(rng.integers(4))]  # often at a stop
            q = [min(max(v, lo), hi) for v, lo, hi in zip(q, g.lower, g.upper_limit, strict=True)]
            target = tuple(np.asarray(g.shoulder) + rng.normal(0.0, 0.12, 3))
            hand, _ = solver.forward(q)
            _, error = solver.refine(list(q), target, 5)
            assert error <= np.linalg.norm(np.subtract(target, hand)) + 1e-12


def test_real_recordings_flip_far_less_than_frames_solved_alone(shared_data: pathlib.Path):
    jumps_sequence = jumps_alone = 0
    paths = [
        path
        # Two of the pairs with the most flips alone (72 of 108 over four pairs; sequence
        # 11 of 16): CI time, the same ratio.
        for pair in ("s03s04", "s07s03")
        for path in sorted((shared_data / "sbu_kinect" / pair).glob("*/*/skeleton_pos.txt"))
    ]
    assert len(paths) > 20
    for path in paths:
        for person in read_sbu(path):
            sequence = RETARGETER.retarget(person).angles
            alone = np.concatenate([RETARGETER.retarget(frame).angles for frame in person])
            jumps_sequence += int(np.sum(np.abs(np.diff(sequence, axis=0)) > 1.5))
            jumps_alone += int(np.sum(np.abs(np.diff(alone, axis=0)) > 1.5))
    assert jumps_alone > 50  # these recordings do have frames where a pose flips
    assert jumps_sequence <= 0.4 * jumps_alone


def test_frame_by_frame_gives_each_skeleton_its_own_pose():
    skeletons = raised_behind(10.0, np.linspace(-20.0, 20.0, 60))
    alone = np.concatenate([RETARGETER.retarget(f).angles for f in skeletons])
    np.testing.assert_array_equal(RETARGETER.retarget(skeletons, continuous=False).angles, alone)
    with pytest.raises(InvalidAnglesError, match="previous is for continuous=True only"):
        RETARGETER.retarget(skeletons, previous=alone[0], continuous=False)


def test_robot_mode_demonstrations_are_retargeted_frame_by_frame():
    # The reactor's posture space is fitted on these angles: the same skeleton must give
    # the same pose in every demonstration, whatever came before it.
    from nao_duet.launch.robot_mode import retarget_demonstrations

    up_then_down = raised_behind(10.0, np.concatenate([np.linspace(-20, 20, 40), [20, -20]]))
    down = raised_behind(10.0, np.array([20.0, -20.0]))
    targets, _ = retarget_demonstrations([up_then_down, down], RETARGETER)
    np.testing.assert_array_equal(targets[0][-2:], targets[1])
    continued = RETARGETER.retarget(up_then_down).angles
    assert np.abs(continued[-2:] - targets[1]).max() > 1.0  # in continuation they differ
