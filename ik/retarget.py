"""Retargeting a human skeleton (15 joint positions) onto NAO, with static balance.

Input: positions ``(15, 3)`` or ``(T, 15, 3)`` in :data:`nao_duet.interaction.layouts.HUMAN_JOINTS`
order, in metres, in a world frame whose +y axis points up (the Kinect camera frame
after the SBU unit conversion). The person may face any direction.

Per frame (a recording is one call; the geometry of a frame runs on Python floats in
:mod:`nao_duet.ik.arm` and here, whole-body kinematics and limits on numpy arrays):

1. **Body frame.** ``left`` from the right to the left shoulder and hip, ``up`` from the
   hip centre to the neck (made orthogonal to ``left``), ``forward = left x up``. The
   human's body frame plays the role of NAO's torso frame.
2. **Arms, closed form.** ShoulderPitch/Roll put NAO's upper arm (shoulder -> ElbowYaw
   joint, including the 15 mm elbow offset) along the human's shoulder -> elbow direction;
   ElbowYaw/Roll put NAO's forearm (ElbowYaw joint -> ``*_gripper``, WristYaw = 0) along
   the human's elbow -> hand direction. Exact for NAO's own geometry.
3. **Arms, task space.** The target of each ``*_gripper`` is NAO's shoulder plus the
   human's shoulder -> hand vector scaled by the ratio of arm lengths (NAO's over the
   human's, so body height does not matter); a few damped-least-squares steps over the
   four arm joints move the hand there (only where the closed form misses it by more than
   the tolerance; restarts from neutral seeds where the closed form starts in a corner of
   the limits). Out-of-reach targets end at the closest in-limit pose; the remaining
   distance is reported per frame. (The generic :func:`nao_duet.ik.solve.solve_positions` does the
   same on the whole tree; the retargeter's 4-joint version is ~50x cheaper per frame.)
4. **Head.** HeadPitch from the forward tilt of the human's neck -> head line in the body
   frame. A line has no twist, so HeadYaw stays 0 (the 15 Kinect joints carry no face
   direction).
5. **Legs, feet flat.** The world's up direction in the body frame (the human's trunk
   tilt, limited to ``max_tilt``) is the ground normal. **The stance is StandInit's**: of
   the human's hip -> foot vectors (scaled by the leg-length ratio) only the part both
   feet share is kept (the torso's sway and lean over the feet), so each ankle target is
   StandInit's ankle offset plus that shared part; both ankles are put on one ground
   plane (the lower foot's, within NAO's leg reach). An analytic leg IK (HipYawPitch = 0)
   solves HipRoll, HipPitch, KneePitch from the ankle position and AnklePitch/AnkleRoll
   so that each sole's normal is the ground normal; the safety chain's own sole
   projection (:class:`nao_duet.robot.balance_guard.SoleKeeper`, HipYawPitch included)
   then puts the right sole exactly where StandInit puts it relative to the left (the
   chain would otherwise correct it). A lifted human foot (a kick) stays on the ground:
   NAO stays in double support, its soles where they are.
6. **Balance.** Where the centre of mass's ground projection has less than ``margin`` to
   the support polygon's edge, both feet are moved under it (the polygon follows the
   centre of mass; the legs are re-solved) for a few iterations. Frames that still fail,
   or whose legs would need a clipped angle (a sole no longer flat), are retried keeping
   half, then none, of the human's trunk tilt, foot placement and squat (upright, feet
   under the hips). A frame that still cannot be balanced raises
   :class:`~nao_duet.ik.exceptions.BalanceError`; none is ever returned unbalanced.
7. Every pose is finally projected into NAO's joint limits (coupled tables included), and
   the margin reported is that of the returned pose.
8. **Hands off the body.** An arm within the chain's collision margin + 5 mm of the
   torso, head, legs or the other arm (the physics NAO's shapes, :mod:`nao_duet.robot.body`)
   is turned outward by the least ShoulderRoll that clears it, else back toward
   StandInit's arm as little as clears it; those frames' legs are balanced again.

Left/right: the datasets' labels are taken as the person's anatomical left and right in
a right-handed world frame. Checked on ../shared/data: with that reading ``forward``
points toward the partner for 91 % of SBU and 86 % of K3HI person-recordings (the rest are
mostly people turning away, e.g. departing). A mirrored skeleton would make ``forward``
point backwards; swap the labels before retargeting such data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np
from nao_duet.ik.arm import ArmGeometry, ArmSolver
from nao_duet.ik.balance import SupportPolygon, ground_basis
from nao_duet.ik.exceptions import (
    BalanceError,
    InvalidAnglesError,
    InvalidSkeletonError,
    KinematicModelError,
)
from nao_duet.ik.model import N_JOINTS, NaoModel
from nao_duet.ik.solve import clip_to_limits
from nao_duet.ik.vectors import norm, normalize
from nao_duet.interaction.layouts import HUMAN_INDEX, HUMAN_JOINTS
from nao_duet.robot.balance_guard import GuardConfig, SoleKeeper
from nao_duet.robot.body import body_model
from nao_duet.robot.joints import NAO_V6

_H = HUMAN_INDEX
_ARM_JOINTS = (
    ("LShoulderPitch", "LShoulderRoll", "LElbowYaw", "LElbowRoll"),
    ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll"),
)
_LEG_JOINTS = (
    ("LHipRoll", "LHipPitch", "LKneePitch", "LAnklePitch", "LAnkleRoll"),
    ("RHipRoll", "RHipPitch", "RKneePitch", "RAnklePitch", "RAnkleRoll"),
)
_ARM_INDEX = np.array([[NAO_V6.index(n) for n in side] for side in _ARM_JOINTS])
_LEG_INDEX = np.array([[NAO_V6.index(n) for n in side] for side in _LEG_JOINTS])
_HEAD_PITCH = NAO_V6.index("HeadPitch")
_HANDS = [NAO_V6.index("LHand"), NAO_V6.index("RHand")]
_HIP_YAW_PITCH = [NAO_V6.index("LHipYawPitch"), NAO_V6.index("RHipYawPitch")]
_SIDES = (("l_shoulder", "l_elbow", "l_hand"), ("r_shoulder", "r_elbow", "r_hand"))
_LEGS = (("l_hip", "l_knee", "l_foot"), ("r_hip", "r_knee", "r_foot"))
# Bones whose direction the retargeter uses; shorter than _MIN_BONE_M they have none.
# (Kinect glitches make real bones as short as 5 mm for a frame: kept, they are finite.)
_DIRECTION_BONES = (
    ("l_shoulder", "l_elbow"),
    ("l_elbow", "l_hand"),
    ("r_shoulder", "r_elbow"),
    ("r_elbow", "r_hand"),
    ("neck", "head"),
    ("l_hip", "l_knee"),
    ("l_knee", "l_foot"),
    ("r_hip", "r_knee"),
    ("r_knee", "r_foot"),
)
_ARM_POINTS = tuple(tuple(HUMAN_INDEX[n] for n in side) for side in _SIDES)
_LEG_POINTS = tuple(tuple(HUMAN_INDEX[n] for n in leg) for leg in _LEGS)
_BONE_ENDS = np.array([[HUMAN_INDEX[a], HUMAN_INDEX[b]] for a, b in _DIRECTION_BONES])
_MIN_BONE_M = 0.001
# Fraction of the human's trunk tilt, foot placement and squat kept by the successive
# retries of frames that cannot be balanced with flat feet (0: upright, feet under hips).
_RETRY_KEEP = (0.5, 0.0)
_BALANCE_AIM_M = 0.005  # balance aims this far beyond the required margin [m]
_ARM_FIX_INDEX = np.array(
    [
        [
            NAO_V6.index(f"{s}{j}")
            for j in ("ShoulderPitch", "ShoulderRoll", "ElbowYaw", "ElbowRoll")
        ]
        + [NAO_V6.index(f"{s}WristYaw")]
        for s in ("L", "R")
    ]
)
_ARM_SHAPES = (("LUpperArm", "LForeArm", "LHand"), ("RUpperArm", "RForeArm", "RHand"))
_ARM_BISECTIONS = 10  # halvings of the way back to StandInit's arm (1/1024 of it)
_ROLL_STEPS = np.linspace(0.01, 0.3, 30)  # outward ShoulderRoll tried first [rad]
_GUARD = GuardConfig()  # the safety chain's margins: the retargeter plans with them
_PLANNING_SLACK_M = 0.005
_STANCE_TOLERANCE = 0.5  # share of the chain's sole tolerances the retargeter may use
"""The retargeter keeps this much beyond the chain's collision margin [m], so the chain
(which re-solves nothing, it only slows or stops a step) has nothing to correct."""


@dataclass(frozen=True)
class RetargetConfig:
    """Settings of :class:`Retargeter` (validated once).

    Attributes:
        margin: required distance of the centre of mass's ground projection from the
            support polygon's edge [m]; the default is the safety chain's
            (:attr:`nao_duet.robot.balance_guard.GuardConfig.com_margin`).
        max_tilt: largest torso tilt from the vertical copied from the human [rad].
        hand_tolerance: hand position error below which the arms are not refined [m].
        refine_iterations: damped-least-squares steps of the arm refinement.
        damping: damping of those steps [m].
        balance_iterations: foot-shift iterations before the upright retry.
        leg_height_range: allowed hip-joint height above the ankles, along the ground
            normal [m] (NAO's leg is 0.2029 m long when straight).
        foot_forward_range: allowed ankle offset from its hip joint along the ground's
            forward axis [m].
        foot_outward_range: allowed ankle offset from its hip joint sideways, positive
            away from the body [m] (negative: toward the other foot).
        hand_opening: ``LHand``/``RHand`` of every pose (0 closed, 1 open). The skeletons
            carry no hand state; half open keeps the hands off both stops, so the safety
            chain's hand margin never has to move them.
        arm_margin: distance the arm solutions keep from each arm joint's hard stops
            [rad]. The default is the safety chain's default margin
            (:class:`nao_duet.robot.safety.SafetyConfig`), so a straight arm (ElbowRoll at its
            stop) reaches the chain already inside it and is not clamped there.
    """

    margin: float = _GUARD.com_margin
    max_tilt: float = 0.3
    hand_tolerance: float = 0.002
    refine_iterations: int = 5
    damping: float = 0.01
    balance_iterations: int = 6
    leg_height_range: tuple[float, float] = (0.15, 0.198)
    foot_forward_range: tuple[float, float] = (-0.06, 0.08)
    foot_outward_range: tuple[float, float] = (-0.01, 0.06)
    hand_opening: float = 0.5
    arm_margin: float = 0.02

    def __post_init__(self) -> None:
        problems = self._type_problems()
        if problems:
            raise KinematicModelError("invalid RetargetConfig: " + ", ".join(problems))
        checks = {
            "margin": 0.0 <= self.margin < 0.04,
            "max_tilt": 0.0 <= self.max_tilt <= 0.5,
            "hand_tolerance": 0 < self.hand_tolerance < math.inf,
            "refine_iterations": self.refine_iterations >= 0,
            "damping": 0 < self.damping < math.inf,
            "balance_iterations": self.balance_iterations >= 1,
            "leg_height_range": 0.12
            <= self.leg_height_range[0]
            < self.leg_height_range[1]
            < 0.2029,
            "foot_forward_range": self.foot_forward_range[0] < self.foot_forward_range[1],
            "foot_outward_range": self.foot_outward_range[0] < self.foot_outward_range[1],
            "hand_opening": 0.0 <= self.hand_opening <= 1.0,
            "arm_margin": 0.0 <= self.arm_margin <= 0.2,
        }
        bad = [f"{k}={getattr(self, k)!r}" for k, ok in checks.items() if not ok]
        if bad:
            raise KinematicModelError(
                "invalid RetargetConfig: " + ", ".join(bad) + " (margin in [0, 0.04) m,"
                " max_tilt in [0, 0.5] rad, leg_height_range within [0.12, 0.2029) m,"
                " hand_opening in [0, 1], arm_margin in [0, 0.2] rad)"
            )

    def _type_problems(self) -> list[str]:
        """Fields of the wrong kind: counts must be ints, ranges pairs of numbers, the
        rest real numbers (bools are neither)."""

        def real(v: object) -> bool:
            return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)

        problems = []
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.endswith("_iterations"):
                ok = isinstance(value, int) and not isinstance(value, bool)
                kind = "an int"
            elif f.name.endswith("_range"):
                ok = isinstance(value, tuple | list) and len(value) == 2 and all(map(real, value))
                kind = "a pair of finite numbers [m]"
            else:
                ok = real(value)
                kind = "a finite number"
            if not ok:
                problems.append(f"{f.name}={value!r} must be {kind}")
        return problems


@dataclass(frozen=True)
class RetargetResult:
    """Retargeted NAO poses, one row per input frame.

    Attributes:
        angles: ``(T, 26)`` joint angles in JOINT_NAMES order [rad], within all limits.
        margin: ``(T,)`` balance margin of each returned pose [m] (>= the configured one).
        com_in_torso: ``(T, 3)`` centre of mass in the torso frame [m].
        up_in_torso: ``(T, 3)`` ground normal in the torso frame (unit).
        hand_error: ``(T, 2)`` distance of the left/right gripper from its scaled target [m].
        balance_shift: ``(T, 2)`` feet shift applied by balance (forward, left) [m].
        upright_retry: ``(T,)`` True where balance (or flat feet) needed a retry with less
            of the human's trunk tilt, foot placement and squat.
    """

    angles: np.ndarray
    margin: np.ndarray
    com_in_torso: np.ndarray
    up_in_torso: np.ndarray
    hand_error: np.ndarray
    balance_shift: np.ndarray
    upright_retry: np.ndarray = field(repr=False)

    def frame(self, i: int) -> dict[str, float]:
        """Frame ``i`` as NAOqi joint name -> angle [rad]."""
        return NAO_V6.from_array(self.angles[i])

    def with_rows(self, rows: np.ndarray, other: RetargetResult) -> RetargetResult:
        """A copy whose frames ``rows`` are ``other``'s (one row of ``other`` per index)."""
        merged = {}
        for f in fields(self):
            column = getattr(self, f.name).copy()
            column[rows] = getattr(other, f.name)
            merged[f.name] = column
        return RetargetResult(**merged)


def _reach_range(arm: ArmSolver) -> tuple[float, float]:
    """Shortest and longest shoulder -> gripper distance [m] the arm can make."""
    g = arm.g
    bent = g.lower[3] if g.elbow_sign < 0 else g.upper_limit[3]
    straight = g.upper_limit[3] if g.elbow_sign < 0 else g.lower[3]
    shortest, longest = math.inf, 0.0
    for yaw in np.linspace(-math.pi, math.pi, 73).tolist():
        for roll, is_bent in ((bent, True), (straight, False)):
            hand, _ = arm.forward((0.0, 0.0, yaw, roll))
            distance = math.dist(hand, g.shoulder)
            if is_bent:
                shortest = min(shortest, distance)
            else:
                longest = max(longest, distance)
    return shortest, longest


class Retargeter:
    """Human skeleton -> balanced, in-limit NAO joint angles.

    Args:
        model: NAO's kinematic model (default: the package's).
        config: settings.

    Raises:
        KinematicModelError: the model does not have the structure the closed-form parts
            rely on (NAO's arm and leg axes and offsets).
    """

    def __init__(self, model: NaoModel | None = None, config: RetargetConfig | None = None) -> None:
        self.model = model if model is not None else NaoModel()
        self.config = config if config is not None else RetargetConfig()
        self.polygon = SupportPolygon(self.model)
        by_name = {e.name: e for e in self.model.elements}

        def element(name: str, axis: tuple[float, float, float]):
            e = by_name.get(name)
            if e is None or e.axis is None or not np.allclose(e.axis, axis, atol=1e-6):
                raise KinematicModelError(f"retargeting needs joint {name} with axis {axis}")
            if not np.allclose(e.origin_rotation, np.eye(3)):
                raise KinematicModelError(f"retargeting needs joint {name} without origin rotation")
            return e

        # Arms: shoulder position, upper arm (shoulder -> ElbowYaw), forearm + hand
        # (ElbowYaw -> gripper at WristYaw = 0).
        shoulder, upper, fore = [], [], []
        for side in ("L", "R"):
            shoulder.append(element(f"{side}ShoulderPitch", (0, 1, 0)).origin_translation)
            if norm(element(f"{side}ShoulderRoll", (0, 0, 1)).origin_translation) > 0:
                raise KinematicModelError("retargeting needs ShoulderRoll at ShoulderPitch")
            upper.append(element(f"{side}ElbowYaw", (1, 0, 0)).origin_translation)
            if norm(element(f"{side}ElbowRoll", (0, 0, 1)).origin_translation) > 0:
                raise KinematicModelError("retargeting needs ElbowRoll at ElbowYaw")
            f = element(f"{side}WristYaw", (1, 0, 0)).origin_translation
            hand = by_name[f"{side}Hand"].origin_translation
            fore.append(f + hand)
            if abs(fore[-1][1]) > 1e-9:
                raise KinematicModelError(
                    "retargeting needs the gripper in the forearm's x-z plane"
                )
        cfg = self.config
        # The arms' bounds [rad], (2, 4): the hard stops less arm_margin.
        self._arm_lower = NAO_V6.lower[_ARM_INDEX] + cfg.arm_margin
        self._arm_upper = NAO_V6.upper[_ARM_INDEX] - cfg.arm_margin
        standinit = NAO_V6.posture("StandInit")[_ARM_INDEX]
        seeds = (standinit, np.array([[0.3, 0.0, -1.2, -1.3], [0.3, 0.0, 1.2, 1.3]]))
        self._arm_solvers: list[ArmSolver] = []
        for i, sign in enumerate((-1.0, 1.0)):  # LElbowRoll <= 0, RElbowRoll >= 0
            geometry = ArmGeometry(
                shoulder=tuple(shoulder[i].tolist()),
                upper=tuple(upper[i].tolist()),
                fore=tuple(fore[i].tolist()),
                lower=tuple(self._arm_lower[i].tolist()),
                upper_limit=tuple(self._arm_upper[i].tolist()),
                elbow_sign=sign,
                rest_yaw=float(standinit[i, 2]),
                seeds=tuple(tuple(seed[i].tolist()) for seed in seeds),
            )
            probe = ArmSolver(geometry, cfg.damping, cfg.hand_tolerance, cfg.refine_iterations)
            geometry = replace(geometry, reach=_reach_range(probe))
            self._arm_solvers.append(
                ArmSolver(geometry, cfg.damping, cfg.hand_tolerance, cfg.refine_iterations)
            )

        # Legs: hip joint, thigh and tibia lengths.
        hips, thigh, tibia = [], [], []
        for side in ("L", "R"):
            hips.append(by_name[f"{side}HipYawPitch"].origin_translation)
            for name, axis in ((f"{side}HipRoll", (1, 0, 0)), (f"{side}HipPitch", (0, 1, 0))):
                if norm(element(name, axis).origin_translation) > 0:
                    raise KinematicModelError(f"retargeting needs {name} at the hip joint")
            knee = element(f"{side}KneePitch", (0, 1, 0)).origin_translation
            ankle = element(f"{side}AnklePitch", (0, 1, 0)).origin_translation
            element(f"{side}AnkleRoll", (1, 0, 0))
            if abs(knee[0]) + abs(knee[1]) + abs(ankle[0]) + abs(ankle[1]) > 0:
                raise KinematicModelError("retargeting needs knee and ankle straight below the hip")
            thigh.append(-knee[2])
            tibia.append(-ankle[2])
        self._hip = np.array(hips)  # (2, 3) [m]
        self._thigh = np.array(thigh)
        self._tibia = np.array(tibia)
        self._leg_length = self._thigh + self._tibia
        self._outward = np.array([1.0, -1.0])
        self._sole_links = [self.model.link_index(name) for name in ("l_sole", "r_sole")]
        self._ankle_links = [
            self.model.link_index(by_name[f"{side}AnklePitch"].child) for side in ("L", "R")
        ]
        self._leg_numbers = [
            (
                tuple(self._hip[i].tolist()),
                float(self._outward[i]),
                float(self._thigh[i]),
                float(self._tibia[i]),
                0.995 * float(self._leg_length[i]),
            )
            for i in range(2)
        ]  # hip joint [m], outward sign, thigh [m], tibia [m], longest ankle distance [m]
        # The stance: both soles where StandInit puts them (the chain keeps them there).
        standinit = np.array(NAO_V6.posture("StandInit"), dtype=float)
        self._body = body_model()
        self._stance = SoleKeeper(standinit, self._body)
        rot, pos = self.model.link_poses(standinit)
        up = normalize(rot[self._sole_links][:, :, 2].sum(axis=0))
        fwd, lft = ground_basis(up[None])
        d = pos[self._ankle_links] - self._hip
        self._stance_offset = np.stack([d @ fwd[0], (d @ lft[0]) * self._outward], axis=-1)
        self._safe_arms = standinit[_ARM_FIX_INDEX]  # (2, 5) [rad]
        names = self._body.pair_names
        self._arm_pairs = np.array(
            [[a in side or b in side for a, b in names] for side in _ARM_SHAPES]
        )  # (2, P): the pairs each arm takes part in

    # --------------------------------------------------------------------------- inputs

    @staticmethod
    def _validate(positions: np.ndarray) -> np.ndarray:
        try:
            p = np.asarray(positions, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidSkeletonError(
                f"human joint positions must be numbers [m]: {exc}"
            ) from None
        if p.shape[-2:] != (len(HUMAN_JOINTS), 3) or p.ndim not in (2, 3):
            raise InvalidSkeletonError(
                f"human joint positions must have shape (15, 3) or (T, 15, 3) in HUMAN_JOINTS"
                f" order [m], got {p.shape}"
            )
        p = p.reshape(-1, len(HUMAN_JOINTS), 3)
        if len(p) == 0:
            raise InvalidSkeletonError("human joint positions hold no frame (T = 0)")
        if not np.isfinite(p).all():
            frames = np.nonzero(~np.all(np.isfinite(p), axis=(1, 2)))[0]
            raise InvalidSkeletonError(
                f"human joint positions are not finite in frames {frames[:10].tolist()}", frames
            )
        lengths = norm(p[:, _BONE_ENDS[:, 0]] - p[:, _BONE_ENDS[:, 1]])  # (T, bones)
        if lengths.min() >= _MIN_BONE_M:
            return p
        for k, (a, b) in enumerate(_DIRECTION_BONES):
            length = lengths[:, k]
            short = length < _MIN_BONE_M
            if np.any(short):
                frames = np.nonzero(short)[0]
                raise InvalidSkeletonError(
                    f"{a} and {b} are {length[frames[0]] * 1e3:.1f} mm apart in frame {frames[0]}"
                    f" (needs >= {_MIN_BONE_M * 1e3:.0f} mm; frames {frames[:10].tolist()}):"
                    " not a tracked person, or positions not in metres",
                    frames,
                )
        return p

    def _human_in_body(self, p: np.ndarray):
        """Per frame: the human's body frame and everything the retargeter reads from it.

        Python floats, one frame at a time (a few hundred operations per frame, where
        numpy would spend more on call overhead than on arithmetic).

        Returns:
            ``(upper, fore, head_pitch, up, basis, offset, ground)``: per-arm human
            shoulder -> elbow and elbow -> hand vectors in the body frame (nested lists,
            ``(T, 2, 3)``), HeadPitch ``(T,)`` [rad], the ground normal ``(T, 3)`` (the
            world's up in the body frame, tilt limited), the ground's forward/left axes
            ``(T, 2, 3)``, each ankle's (forward, outward) offset from its hip joint
            ``(T, 2, 2)`` [m] and the ground height along the normal ``(T,)`` [m].

        Raises:
            InvalidSkeletonError: frames without a body frame (degenerate shoulders/hips).
        """
        cfg = self.config
        n = len(p)
        upper = [[None, None] for _ in range(n)]
        fore = [[None, None] for _ in range(n)]
        head_pitch = np.empty(n)
        up_out = np.empty((n, 3))
        basis_out = np.empty((n, 2, 3))
        offset = np.empty((n, 2, 2))
        ground = np.empty(n)
        max_tilt = cfg.max_tilt
        sin_tilt, cos_tilt = math.sin(max_tilt), math.cos(max_tilt)
        lo, hi = cfg.leg_height_range
        degenerate, parallel = [], []
        for t, frame in enumerate(p.tolist()):
            lsh, rsh = frame[_H["l_shoulder"]], frame[_H["r_shoulder"]]
            lhip, rhip = frame[_H["l_hip"]], frame[_H["r_hip"]]
            neck = frame[_H["neck"]]
            left = [lsh[i] - rsh[i] + lhip[i] - rhip[i] for i in range(3)]
            trunk = [neck[i] - 0.5 * (lhip[i] + rhip[i]) for i in range(3)]
            width, trunk_length = math.hypot(*left), math.hypot(*trunk)
            if width < _MIN_BONE_M or trunk_length < _MIN_BONE_M:
                degenerate.append(t)
                continue
            left = [v / width for v in left]
            along = trunk[0] * left[0] + trunk[1] * left[1] + trunk[2] * left[2]
            upb = [trunk[i] - along * left[i] for i in range(3)]
            up_length = math.hypot(*upb)
            if up_length < _MIN_BONE_M:
                parallel.append(t)
                continue
            upb = [v / up_length for v in upb]
            fwd = [
                left[1] * upb[2] - left[2] * upb[1],
                left[2] * upb[0] - left[0] * upb[2],
                left[0] * upb[1] - left[1] * upb[0],
            ]

            def body(a, b, fwd=fwd, left=left, upb=upb):  # world b - a in the body frame
                v0, v1, v2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
                return [
                    v0 * fwd[0] + v1 * fwd[1] + v2 * fwd[2],
                    v0 * left[0] + v1 * left[1] + v2 * left[2],
                    v0 * upb[0] + v1 * upb[1] + v2 * upb[2],
                ]

            for side, (i_sh, i_el, i_ha) in enumerate(_ARM_POINTS):
                upper[t][side] = body(frame[i_sh], frame[i_el])
                fore[t][side] = body(frame[i_el], frame[i_ha])
            head = body(neck, frame[_H["head"]])
            head_pitch[t] = math.atan2(head[0], head[2])
            # World up (+y) in the body frame, its tilt from the body's up limited.
            u = [fwd[1], left[1], upb[1]]
            if u[2] < cos_tilt:
                h = math.hypot(u[0], u[1])
                if h < 1e-12:  # exactly upside down: no tilt direction, lean forward
                    u = [sin_tilt, 0.0, cos_tilt]
                else:
                    u = [u[0] / h * sin_tilt, u[1] / h * sin_tilt, cos_tilt]
            # Ground axes: the body's forward projected on the ground, and left.
            gf = [1.0 - u[0] * u[0], -u[0] * u[1], -u[0] * u[2]]
            gn = math.hypot(*gf)
            gf = [v / gn for v in gf]
            gl = [
                u[1] * gf[2] - u[2] * gf[1],
                u[2] * gf[0] - u[0] * gf[2],
                u[0] * gf[1] - u[1] * gf[0],
            ]
            up_out[t] = u
            basis_out[t] = (gf, gl)
            heights, hip_heights = [], []
            for side, (i_hip, i_knee, i_foot) in enumerate(_LEG_POINTS):
                hip_h, knee_h, foot_h = frame[i_hip], frame[i_knee], frame[i_foot]
                human_length = math.dist(hip_h, knee_h) + math.dist(knee_h, foot_h)
                scale = (self._leg_numbers[side][2] + self._leg_numbers[side][3]) / human_length
                d = [v * scale for v in body(hip_h, foot_h)]
                hip = self._leg_numbers[side][0]
                hip_height = hip[0] * u[0] + hip[1] * u[1] + hip[2] * u[2]
                hip_heights.append(hip_height)
                heights.append(hip_height + d[0] * u[0] + d[1] * u[1] + d[2] * u[2])
                offset[t, side] = (
                    d[0] * gf[0] + d[1] * gf[1] + d[2] * gf[2],
                    (d[0] * gl[0] + d[1] * gl[1] + d[2] * gl[2]) * self._leg_numbers[side][1],
                )
            ground[t] = min(max(min(heights), max(hip_heights) - hi), min(hip_heights) - lo)
        if degenerate:
            raise InvalidSkeletonError(
                f"no body frame in frames {degenerate[:10]}: shoulders and hips (left minus"
                " right) or hips -> neck shorter than 1 mm",
                degenerate,
            )
        if parallel:
            raise InvalidSkeletonError(
                f"the trunk (hips -> neck) is parallel to the shoulder line in frames"
                f" {parallel[:10]}: no body frame",
                parallel,
            )
        return upper, fore, head_pitch, up_out, basis_out, offset, ground

    # ----------------------------------------------------------------------------- arms

    def _arms(
        self, upper: list, fore: list, previous: np.ndarray | None, continuous: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """Arm angles ``(T, 2, 4)`` [rad] and gripper errors ``(T, 2)`` [m] of every frame,
        each frame solved in continuation of the one before (see :meth:`ArmSolver.solve`).

        Args:
            upper, fore: per frame and arm, the human's shoulder -> elbow and elbow -> hand
                vectors in the body frame (from :meth:`_human_in_body`).
            previous: ``(2, 4)`` arm angles of the frame before the first [rad], or None.
            continuous: False solves each frame alone.
        """
        q = np.empty((len(upper), 2, 4))
        error = np.empty((len(upper), 2))
        last = [None, None] if previous is None else previous.tolist()
        for t, (upper_t, fore_t) in enumerate(zip(upper, fore, strict=True)):
            for side, solver in enumerate(self._arm_solvers):
                pose, error[t, side] = solver.solve(upper_t[side], fore_t[side], last[side])
                q[t, side] = pose
                if continuous:
                    last[side] = pose
        return q, error

    def _legs(
        self, offset: np.ndarray, ground: np.ndarray, up: np.ndarray, basis: np.ndarray
    ) -> np.ndarray:
        """Feet placement and analytic leg IK (HipYawPitch = 0, soles' normal ``up``).

        Each ankle goes to its hip joint plus its (forward, outward) offset in the ground
        plane, clamped to the configured box and to the leg's reach, at the ground height.
        HipRoll puts the leg's plane through the ankle, KneePitch gives the hip-ankle
        distance, HipPitch points the leg at the ankle, and AnklePitch/AnkleRoll turn the
        sole's normal onto ``up``. Python floats: two 5-joint legs per frame.

        Args:
            offset: ``(T, 2, 2)`` (forward, outward) ankle offset from each hip joint [m].
            ground: ``(T,)`` ground height along ``up`` in the torso frame [m].
            up: ``(T, 3)`` ground normal in the torso frame.
            basis: ``(T, 2, 3)`` the ground's forward and left axes.

        Returns:
            ``(T, 2, 5)`` HipRoll, HipPitch, KneePitch, AnklePitch, AnkleRoll [rad].
        """
        cfg = self.config
        f_lo, f_hi = cfg.foot_forward_range
        o_lo, o_hi = cfg.foot_outward_range
        out = np.empty(offset.shape[:2] + (5,))
        legs = self._leg_numbers
        for t, (off, g, u, (fw, lf)) in enumerate(
            zip(offset.tolist(), ground.tolist(), up.tolist(), basis.tolist(), strict=True)
        ):
            for side, ((fwd, outward), (hip, sign, thigh, tibia, reach_max)) in enumerate(
                zip(off, legs, strict=True)
            ):
                fwd = f_lo if fwd < f_lo else f_hi if fwd > f_hi else fwd
                outward = o_lo if outward < o_lo else o_hi if outward > o_hi else outward
                height = hip[0] * u[0] + hip[1] * u[1] + hip[2] * u[2] - g
                reach = math.sqrt(max(reach_max * reach_max - height * height, 0.0))
                horizontal = math.hypot(fwd, outward)
                if horizontal > reach:
                    fwd, outward = fwd * reach / horizontal, outward * reach / horizontal
                lateral = outward * sign
                v = [fwd * fw[i] + lateral * lf[i] - height * u[i] for i in range(3)]
                hip_roll = math.atan2(v[1], -v[2])
                wz = -math.hypot(v[1], v[2])
                length = math.hypot(v[0], wz)
                cos_inner = (thigh * thigh + tibia * tibia - length * length) / (2 * thigh * tibia)
                knee = math.pi - math.acos(-1.0 if cos_inner < -1 else min(cos_inner, 1.0))
                hip_pitch = math.atan2(v[0], wz) - math.atan2(
                    -tibia * math.sin(knee), -thigh - tibia * math.cos(knee)
                )
                hip_pitch = (hip_pitch + math.pi) % (2 * math.pi) - math.pi
                # The ground normal in the tibia frame: Ry(pitch + knee)^T Rx(roll)^T up.
                cr, sr = math.cos(hip_roll), math.sin(hip_roll)
                w0, w1, w2 = u[0], cr * u[1] + sr * u[2], -sr * u[1] + cr * u[2]
                theta = hip_pitch + knee
                ct, st = math.cos(theta), math.sin(theta)
                ut0, ut2 = ct * w0 - st * w2, st * w0 + ct * w2
                ankle_roll = math.asin(-1.0 if -w1 < -1 else min(-w1, 1.0))
                ankle_pitch = math.atan2(ut0, ut2)
                out[t, side] = (hip_roll, hip_pitch, knee, ankle_pitch, ankle_roll)
        return out

    def _keep_stance(self, offset: np.ndarray) -> np.ndarray:
        """Ankle offsets ``(T, 2, 2)`` with StandInit's stance: only the part both feet share
        (the torso over the feet: sway, lean) is kept from ``offset``."""
        lateral = offset[..., 1] * self._outward  # to the left [m]
        stance_lateral = self._stance_offset[:, 1] * self._outward
        common_f = np.mean(offset[..., 0] - self._stance_offset[:, 0], axis=1)
        common_l = np.mean(lateral - stance_lateral, axis=1)
        out = np.empty_like(offset)
        out[..., 0] = self._stance_offset[:, 0] + common_f[:, None]
        out[..., 1] = (stance_lateral + common_l[:, None]) * self._outward
        return out

    def arm_clearances(self, q: np.ndarray) -> np.ndarray:
        """``(T, P)`` surface distances [m] of the chain's collision pairs for poses
        ``(T, 26)`` [rad] (the pairs of :attr:`nao_duet.robot.body.BodyModel.pair_names`)."""
        t = self._body.transforms(np.asarray(q, dtype=float).reshape(-1, N_JOINTS))
        return self._body.clearances(t, self._body.capsule_segments(t))

    def _arms_off_body(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arms turned back toward StandInit's, each as little as keeps it the chain's
        collision margin plus :data:`_PLANNING_SLACK_M` from the body and the other arm.

        Returns:
            ``(q, moved)``: the poses and the frames whose arms were moved.
        """
        need_clear = _GUARD.collision_margin + _PLANNING_SLACK_M
        clear = self.arm_clearances(q)
        need = np.stack(
            [np.any(clear[:, m] < need_clear, axis=1) for m in self._arm_pairs], axis=1
        )  # (T, 2)
        moved = need.any(axis=1)
        if not moved.any():
            return q, moved
        q = q.copy()
        # First the least outward ShoulderRoll that clears (it takes an arm away from the
        # torso, the legs, the head and the other arm alike), then, for what that does not
        # clear, the way back toward StandInit's arm.
        idx = np.flatnonzero(moved)
        rolls = _ROLL_STEPS[:, None] * self._outward  # (S, 2): outward is + left, - right
        trial = np.repeat(q[idx][:, None], len(rolls), axis=1)  # (n, S, 26)
        for side in range(2):
            j = _ARM_FIX_INDEX[side, 1]
            lo, hi = self._arm_lower[side, 1], self._arm_upper[side, 1]
            trial[..., j] = np.clip(trial[..., j] + need[idx, side, None] * rolls[:, side], lo, hi)
        c = self.arm_clearances(trial.reshape(-1, N_JOINTS)).reshape(len(idx), len(rolls), -1)
        ok = np.stack([np.all(c[..., m] >= need_clear, axis=-1) for m in self._arm_pairs], -1)
        both = ok.all(axis=-1)  # (n, S): both arms clear at this roll step
        first = np.argmax(both, axis=1)
        solved = both[np.arange(len(idx)), first]
        q[idx[solved]] = trial[solved, first[solved]]
        need[idx[solved]] = False
        idx = idx[~solved]
        if len(idx) == 0:
            return q, moved
        wanted = q[idx][:, _ARM_FIX_INDEX]  # (n, 2, 5)
        low = np.zeros((len(idx), 2))
        high = np.ones((len(idx), 2))
        share = np.where(need[idx], 0.0, 1.0)
        for _ in range(_ARM_BISECTIONS):
            mid = np.where(need[idx], (low + high) / 2, 1.0)
            trial = q[idx].copy()
            trial[:, _ARM_FIX_INDEX] = self._safe_arms + mid[..., None] * (wanted - self._safe_arms)
            c = self.arm_clearances(trial)
            ok = np.stack([np.all(c[:, m] >= need_clear, axis=1) for m in self._arm_pairs], 1)
            low = np.where(ok, mid, low)
            high = np.where(ok, high, mid)
            share = np.where(need[idx], low, 1.0)
        out = q.copy()
        fixed = q[idx].copy()
        fixed[:, _ARM_FIX_INDEX] = self._safe_arms + share[..., None] * (wanted - self._safe_arms)
        out[idx] = fixed
        return out, moved

    def _solve_body(self, q, offset, ground, up, hand_error) -> RetargetResult:
        """Legs balanced in the kept stance, then the arms off the body (and the frames
        whose arms moved balanced again)."""
        saved = (offset.copy(), ground.copy(), up.copy())
        result = self._balanced(q, offset, ground, up, hand_error)
        angles, moved = self._arms_off_body(result.angles)
        if not moved.any():
            return result
        idx = np.flatnonzero(moved)
        again = self._balanced(
            angles[idx], saved[0][idx], saved[1][idx], saved[2][idx], hand_error[idx]
        )
        return result.with_rows(idx, again)

    # ---------------------------------------------------------------------------- public

    def retarget(
        self,
        positions: np.ndarray,
        previous: np.ndarray | None = None,
        *,
        continuous: bool = True,
    ) -> RetargetResult:
        """Retarget human joint positions to balanced, in-limit NAO poses.

        ``(T, 15, 3)`` is a sequence, solved frame by frame, each in continuation of the
        one before: a human arm can be copied by NAO arm poses far apart (the shoulder or
        elbow turned the other way round), and the arms keep to the one they have unless
        another copies the arm clearly better (:meth:`nao_duet.ik.arm.ArmSolver.solve`).

        Args:
            positions: ``(15, 3)`` or ``(T, 15, 3)`` in HUMAN_JOINTS order [m], world
                frame with +y up.
            previous: ``(26,)`` NAO angles [rad] of the frame before ``positions``' first,
                to continue from (a live stream retargeted one frame at a time passes the
                last result's ``angles[-1]``).
            continuous: False solves every frame on its own, so the same skeleton always
                gives the same pose (unrelated skeletons; training targets, where a
                posture space needs the pose to be a function of the skeleton), at the
                price of a switch wherever a frame is nearer the other pose.

        Returns:
            The poses and per-frame margins (rows for each frame; a single frame gives
            ``T = 1``).

        Raises:
            InvalidSkeletonError: wrong shape, non-finite values, degenerate bones.
            InvalidAnglesError: ``previous`` is not 26 finite angles.
            BalanceError: a frame that no in-limit leg adjustment balances.
        """
        p = self._validate(positions)
        if previous is not None and not continuous:
            raise InvalidAnglesError("retarget: previous is for continuous=True only")
        last_arms = None if previous is None else self._previous_arms(previous)
        n = len(p)
        upper, fore, head_pitch, up, _, offset, ground = self._human_in_body(p)
        q = np.zeros((n, N_JOINTS))
        q[:, _ARM_INDEX], hand_error = self._arms(upper, fore, last_arms, continuous)
        q[:, _HEAD_PITCH] = head_pitch
        q[:, _HANDS] = self.config.hand_opening
        return self._solve_body(q, offset, ground, up, hand_error)

    @staticmethod
    def _previous_arms(previous: np.ndarray) -> np.ndarray:
        """The ``(2, 4)`` arm angles [rad] of ``previous`` (26 NAO angles), checked."""
        try:
            q = np.asarray(previous, dtype=float)
        except (TypeError, ValueError):
            raise InvalidAnglesError(
                f"retarget: previous must be 26 NAO angles [rad], got {type(previous).__name__}"
            ) from None
        if q.shape != (N_JOINTS,) or not np.isfinite(q).all():
            problem = "non-finite values" if q.shape == (N_JOINTS,) else f"shape {q.shape}"
            raise InvalidAnglesError(
                f"retarget: previous must be {N_JOINTS} finite NAO angles [rad] in"
                f" JOINT_NAMES order, got {problem}"
            )
        return q[_ARM_INDEX]

    def rebalance(self, angles: np.ndarray) -> RetargetResult:
        """Re-solve the legs of NAO postures so that both feet are flat and it balances.

        For postures that did not come from a skeleton: a posture-space model's output is
        a combination of retargeted postures, and a combination of balanced postures need
        not balance, nor keep both soles flat on one plane. Arms, head and hands are kept
        (clipped into the limits, the arms into ``arm_margin``); the legs are read back as
        the retargeter's own inputs (the soles' mean normal as the ground normal, tilt
        limited to ``max_tilt``; each ankle's offset from its hip; the lower ankle's
        height) and solved again exactly as :meth:`retarget` solves them: analytic legs,
        feet moved under the centre of mass, then less tilt, offset and squat where that
        is not enough. The stance is StandInit's (HipYawPitch what keeps it, near 0), and
        the arms are kept off the body as :meth:`retarget` keeps them. A posture that is
        already in limits, balanced, in that stance and off the body is returned as it is.

        Args:
            angles: ``(26,)`` or ``(T, 26)`` NAO angles in JOINT_NAMES order [rad].

        Returns:
            The balanced postures (``hand_error`` is 0: there is no hand target).

        Raises:
            InvalidAnglesError: not numbers, wrong shape or non-finite angles.
            BalanceError: a posture that no in-limit leg adjustment balances.
        """
        try:
            q = np.array(angles, dtype=float)
        except (TypeError, ValueError):
            raise InvalidAnglesError(
                "rebalance takes NAO angles (26,) or (T, 26) [rad], got"
                f" {type(angles).__name__} that is not an array of numbers"
            ) from None
        if q.shape[-1:] != (N_JOINTS,) or q.ndim not in (1, 2) or q.size == 0:
            raise InvalidAnglesError(f"rebalance takes NAO angles (26,) or (T, 26), got {q.shape}")
        if not np.isfinite(q).all():
            raise InvalidAnglesError("rebalance: non-finite NAO angles")
        q = q.reshape(-1, N_JOINTS)
        kept, as_is = self._already_safe(q)
        if kept.all():
            return as_is
        if kept.any():
            redo = np.flatnonzero(~kept)
            return as_is.with_rows(redo, self._rebalance(q[redo]))
        return self._rebalance(q)

    def _already_safe(self, q: np.ndarray) -> tuple[np.ndarray, RetargetResult]:
        """Which postures ``(T, 26)`` rebalance would keep as they are (in limits, the arms
        in ``arm_margin`` and off the body, the soles where StandInit puts them, balanced),
        and those postures as a result."""
        cfg = self.config
        in_limits = np.all(np.abs(clip_to_limits(q) - q) < 1e-12, axis=1)
        arms = q[:, _ARM_INDEX]
        in_limits &= np.all(
            (arms >= self._arm_lower - 1e-12) & (arms <= self._arm_upper + 1e-12), axis=(1, 2)
        )
        position, rotation = SoleKeeper.sizes(self._stance.error(q))
        stance = (position <= _STANCE_TOLERANCE * _GUARD.sole_tolerance) & (
            rotation <= _STANCE_TOLERANCE * _GUARD.sole_rotation_tolerance
        )
        # The chain's own margin (not the planning slack): what the retargeter returned,
        # legs balanced again after its arms moved, comes back as it was.
        clear = np.all(self.arm_clearances(q) >= _GUARD.collision_margin, axis=1)
        rot, pos = self.model.link_poses(q)
        up = normalize(rot[:, self._sole_links][..., 2].sum(axis=1))
        basis = np.stack(ground_basis(up), axis=-2)
        com = self.model.com_from_poses(rot, pos)
        margin = self.polygon.margin(
            self.polygon.points_in_basis(rot, pos, basis), np.einsum("ti,tci->tc", com, basis)
        )
        kept = in_limits & stance & clear & (margin >= cfg.margin)
        n = len(q)
        result = RetargetResult(
            angles=q.copy(),
            margin=margin,
            com_in_torso=com,
            up_in_torso=up,
            hand_error=np.zeros((n, 2)),
            balance_shift=np.zeros((n, 2)),
            upright_retry=np.zeros(n, dtype=bool),
        )
        return kept, result

    def _rebalance(self, q: np.ndarray) -> RetargetResult:
        """:meth:`rebalance` of checked postures ``(T, 26)`` [rad] that need solving."""
        q = clip_to_limits(q)
        # Arms inside arm_margin, as retarget() solves them (no arm limit is coupled).
        q[:, _ARM_INDEX] = np.clip(q[:, _ARM_INDEX], self._arm_lower, self._arm_upper)
        q[:, _HIP_YAW_PITCH] = 0.0
        rot, pos = self.model.link_poses(q)
        normals = rot[:, self._sole_links][..., 2]  # (T, 2, 3): each sole's z axis
        up = normalize(normals.sum(axis=1))
        cos_tilt = math.cos(self.config.max_tilt)
        tilted = up[:, 2] < cos_tilt
        if np.any(tilted):  # limit the tilt as retarget() limits the human's
            h = np.maximum(np.hypot(up[tilted, 0], up[tilted, 1]), 1e-12)
            sin_tilt = math.sin(self.config.max_tilt)
            up[tilted, 0] *= sin_tilt / h
            up[tilted, 1] *= sin_tilt / h
            up[tilted, 2] = cos_tilt
        forward, left = ground_basis(up)
        d = pos[:, self._ankle_links, :] - self._hip  # (T, 2, 3) hip joint -> ankle
        offset = np.stack(
            [np.einsum("tsi,ti->ts", d, forward), np.einsum("tsi,ti->ts", d, left) * self._outward],
            axis=-1,
        )
        hip_height = self._hip @ up.T  # (2, T)
        ankle_height = np.einsum("tsi,ti->ts", pos[:, self._ankle_links, :], up)
        lo, hi = self.config.leg_height_range
        ground = np.minimum(
            np.maximum(ankle_height.min(axis=1), hip_height.max(axis=0) - hi),
            hip_height.min(axis=0) - lo,
        )
        return self._solve_body(q, offset, ground, up, np.zeros((len(q), 2)))

    def _balanced(self, q, offset, ground, up, hand_error) -> RetargetResult:
        """Legs solved and balanced (retried with less tilt, offset and squat), or raise.

        Args:
            q: ``(T, 26)`` poses with arms and head set [rad] (legs are overwritten).
            offset, ground, up: as :meth:`_balance` takes them (changed by the retries).
            hand_error: ``(T, 2)`` for the result [m].

        Raises:
            BalanceError: frames that no in-limit leg adjustment balances.
        """
        cfg = self.config
        n = len(q)
        shift = np.zeros((n, 2))
        offset[:] = self._keep_stance(offset)
        q, margin, com, flat, sole_up = self._balance(q, offset, ground, up, shift)
        retry = (margin < cfg.margin) | ~flat
        vertical = np.array([0.0, 0.0, 1.0])
        middle = float(np.mean(cfg.leg_height_range))
        for keep in _RETRY_KEEP:
            # Keep only part of the human's trunk tilt, foot placement and squat.
            idx = np.nonzero((margin < cfg.margin) | ~flat)[0]
            if len(idx) == 0:
                break
            up[idx] = normalize(keep * up[idx] + (1.0 - keep) * vertical)
            offset[idx] = self._stance_offset + keep * (offset[idx] - self._stance_offset)
            hip_height = np.max(np.sum(self._hip * up[idx, None, :], axis=-1), axis=1)
            squat = hip_height - ground[idx]
            ground[idx] = hip_height - (keep * squat + (1.0 - keep) * middle)
            shift_retry = np.zeros((len(idx), 2))
            q[idx], margin[idx], com[idx], flat[idx], sole_up[idx] = self._balance(
                q[idx], offset[idx], ground[idx], up[idx], shift_retry
            )
            shift[idx] = shift_retry
        failed = (margin < cfg.margin) | ~flat
        if np.any(failed):
            frames = np.nonzero(failed)[0]
            raise BalanceError(
                f"{len(frames)} frame(s) cannot be balanced with flat feet and a"
                f" {cfg.margin * 1e3:.1f} mm margin within NAO's limits (first: frame"
                f" {frames[0]}, margin {margin[frames[0]] * 1e3:.1f} mm)",
                frames,
                margin[frames],
            )
        return RetargetResult(
            angles=q,
            margin=margin,
            com_in_torso=com,
            up_in_torso=sole_up,
            hand_error=hand_error,
            balance_shift=shift,
            upright_retry=retry,
        )

    def _balance(self, q, offset, ground, up, shift):
        """Solve the legs, then move the feet under the centre of mass where needed.

        Args:
            q: ``(T, 26)`` poses with arms and head set [rad] (legs are overwritten).
            offset: ``(T, 2, 2)`` (forward, outward) ankle offsets from the hips [m].
            ground: ``(T,)`` ground height along ``up`` [m].
            up: ``(T, 3)`` ground normal in the torso frame.
            shift: ``(T, 2)`` (forward, left) feet shift [m], updated in place.

        Returns:
            ``(q, margin, com, flat, up)`` for every frame (``flat``: the soles are where
            StandInit puts them, flat on one ground, no leg angle clipped; ``up``: that
            ground's normal, the margin's ground).
        """
        cfg = self.config
        model, polygon = self.model, self.polygon
        # The legs carry part of the mass along when the feet move, so the centre of mass
        # moves with them; overshooting by this factor (measured on SBU + K3HI: 90 % of
        # frames need no shift, 99 % at most one) converges in fewer passes.
        gain = 2.0
        basis = np.stack(ground_basis(up), axis=-2)  # (T, 2, 3): forward, left
        margin = np.empty(len(q))
        com = np.empty((len(q), 3))
        flat = np.empty(len(q), dtype=bool)
        actual_up = up.copy()
        todo = slice(None)  # every frame on the first pass, then those still short
        for iteration in range(cfg.balance_iterations + 1):
            feet_offset = offset[todo].copy()
            feet_offset[..., 0] += shift[todo, None, 0]
            feet_offset[..., 1] += shift[todo, None, 1] * self._outward
            qt = q[todo]
            legs = self._legs(feet_offset, ground[todo], up[todo], basis[todo])
            qt[:, _LEG_INDEX] = legs
            # The analytic legs keep HipYawPitch at 0, which leaves each sole's turn about
            # the ground normal to the leg: the last second-order offset from StandInit's
            # relative sole placement is taken out with the chain's own projection. A leg
            # the limits then had to change no longer keeps the soles flat where StandInit
            # puts them (the frame is retried with less tilt).
            qt = clip_to_limits(self._stance.project(clip_to_limits(qt), 6, 1e-9))
            position, rotation = SoleKeeper.sizes(self._stance.error(qt))
            flat_t = (position <= _STANCE_TOLERANCE * _GUARD.sole_tolerance) & (
                rotation <= _STANCE_TOLERANCE * _GUARD.sole_rotation_tolerance
            )
            q[todo] = qt
            rot, pos = model.link_poses(qt)
            # The ground is the soles' plane as projected (it moved by the projection's
            # second-order amount): the margin is measured there.
            up_t = normalize(rot[:, self._sole_links][..., 2].sum(axis=1))
            actual_up[todo] = up_t
            basis_t = np.stack(ground_basis(up_t), axis=-2)
            com_t = model.com_from_poses(rot, pos)
            pts = polygon.points_in_basis(rot, pos, basis_t)
            com_2d = np.einsum("ti,tci->tc", com_t, basis_t)
            margin_t = polygon.margin(pts, com_2d)
            margin[todo], com[todo], flat[todo] = margin_t, com_t, flat_t
            # The first shift starts at the aim, not at the required margin: the shift
            # needed is then zero where shifting starts, so a pose leaning a little
            # further moves the feet a little (from the required margin it jumped ~10 mm).
            # Later passes only for what still lacks the required margin.
            wanted = cfg.margin + (_BALANCE_AIM_M if iteration == 0 else 0.0)
            short = (margin_t < wanted) & flat_t
            if iteration == cfg.balance_iterations or not short.any():
                break
            need = polygon.required_shift(pts[short], com_2d[short], cfg.margin + _BALANCE_AIM_M)
            todo = np.arange(len(q))[todo][short]
            shift[todo] += gain * need
        return q, margin, com, flat, actual_up
