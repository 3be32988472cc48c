"""One NAO arm: closed-form angles from human limb directions, then a damped-least-squares
refinement that moves the gripper onto a task-space target, within the joint limits.

The arm is ShoulderPitch (y), ShoulderRoll (z), ElbowYaw (x), ElbowRoll (z), with the
upper arm ``upper`` (shoulder -> ElbowYaw joint, m) and the forearm ``fore`` (ElbowYaw
joint -> gripper at WristYaw = 0, m, in the forearm's x-z plane). Everything here works
on Python floats: an arm is 4 joints, and per-frame numpy calls on 3-vectors would cost
more in call overhead than the arithmetic itself.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

Vector = tuple[float, float, float]

STRAIGHT_ELBOW_SIN = 0.25  # below this |sin(ElbowRoll)| ElbowYaw is ill-defined
RESEED_ERROR_M = 0.02  # gripper further than this from its aim: try the seeds
RESEED_ITERATIONS = 6
# Continuity across a sequence (``solve(previous=...)``): a closed form that moves a joint
# further than this from the last frame's pose is a jump to another branch of the
# solutions (a wrap of the angles at the back of the shoulder or elbow), and the pose
# continued from the last frame is tried too [rad] (0.5 rad in one 30 Hz frame is 15 rad/s,
# about twice NAO's fastest joint).
JUMP_RAD = 0.5
# The poses tried are scored by the gripper's distance from its aim, plus ELBOW_WEIGHT
# times the elbow's from the human's, plus JUMP_COST for every radian a joint would move
# beyond JUMP_RAD from the last frame: a jump to another branch must buy a hand that much
# nearer its aim (a full-range 4.1 rad turn: 73 mm). Measured on every SBU and K3HI
# skeleton (34,768 frame pairs): pairs with a joint jump over 1.5 rad fall from 743 to
# 169, the gripper's mean error from 3.9 to 3.7 mm, while the elbow's grows from 12.1
# to 13.8 mm (a continued pose keeps the hand, not always the elbow's swivel).
ELBOW_WEIGHT = 0.25
JUMP_COST_M_PER_RAD = 0.02


def _cross(a: Sequence[float], b: Sequence[float]) -> Vector:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def unit(v: Sequence[float]) -> Vector:
    """``v`` scaled to length 1."""
    n = math.hypot(*v)
    return (v[0] / n, v[1] / n, v[2] / n)


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _in_range(angle: float, lo: float, hi: float, previous: float | None) -> float:
    """``angle`` (any turn) as the angle in ``[lo, hi]`` that points the same way, if
    there is one (the range is narrower than a turn); otherwise the limit nearer
    ``previous`` (``None``: the nearer way round), so a sequence whose angle passes
    through the unreachable gap stays on the side it came from."""
    a = lo + (angle - lo) % (2 * math.pi)
    if a <= hi:
        return a
    if previous is None:  # nearer way round: past hi by a - hi, or short of lo
        return hi if a - hi <= lo + 2 * math.pi - a else lo
    return hi if abs(previous - hi) <= abs(previous - lo) else lo


def _furthest(a: Sequence[float], b: Sequence[float]) -> float:
    return max(abs(x - y) for x, y in zip(a, b, strict=True))


@dataclass(frozen=True)
class ArmGeometry:
    """Numbers of one arm (from the kinematic model) and its limits.

    Attributes:
        shoulder: ShoulderPitch joint in the torso frame [m].
        upper: shoulder -> ElbowYaw joint in the shoulder frame [m] (z = 0).
        fore: ElbowYaw joint -> gripper in the elbow frame [m] (y = 0).
        lower, upper_limit: joint limits [rad] of the 4 joints.
        elbow_sign: sign of ElbowRoll when bent (-1 left, +1 right).
        rest_yaw: ElbowYaw used when the elbow is straight [rad].
        seeds: restart poses [rad] for targets the closed form cannot start near.
        reach: shortest and longest shoulder -> gripper distance [m].
    """

    shoulder: Vector
    upper: Vector
    fore: Vector
    lower: tuple[float, float, float, float]
    upper_limit: tuple[float, float, float, float]
    elbow_sign: float
    rest_yaw: float
    seeds: tuple[tuple[float, float, float, float], ...]
    reach: tuple[float, float] = (0.0, math.inf)


class ArmSolver:
    """Closed form plus DLS for one arm.

    Args:
        geometry: the arm's numbers.
        damping: DLS damping [m].
        tolerance: gripper error below which no refinement step is taken [m].
        iterations: refinement steps from the closed form.
    """

    def __init__(self, geometry: ArmGeometry, damping: float, tolerance: float, iterations: int):
        self.g = geometry
        self.damping2 = damping * damping
        self.tolerance = tolerance
        self.iterations = iterations
        ux, uy, _ = geometry.upper
        fx, _, fz = geometry.fore
        self._upper_offset = math.atan2(uy, ux)
        fore_length = math.hypot(fx, fz)
        self._fore_dir = (fx / fore_length, fz / fore_length)
        self.length = math.hypot(ux, uy) + fore_length  # [m]

    def forward(self, q: Sequence[float]) -> tuple[Vector, list[Vector]]:
        """Gripper position in the torso frame [m] and its Jacobian columns [m/rad]."""
        g = self.g
        cp, sp = math.cos(q[0]), math.sin(q[0])
        cr, sr = math.cos(q[1]), math.sin(q[1])
        cy, sy = math.cos(q[2]), math.sin(q[2])
        ce, se = math.cos(q[3]), math.sin(q[3])
        ux, uy, _ = g.upper
        wx, _, wz = g.fore
        # Forearm in the upper-arm frame: Rx(yaw) Rz(roll) fore.
        vx, vy, vz = ce * wx, cy * se * wx - sy * wz, sy * se * wx + cy * wz
        # R1 = Ry(pitch) Rz(roll): columns x1, y1, z1.
        x1 = (cp * cr, sr, -sp * cr)
        y1 = (-cp * sr, cr, sp * sr)
        z1 = (sp, 0.0, cp)
        lx, ly, lz = ux + vx, uy + vy, vz
        arm = (
            x1[0] * lx + y1[0] * ly + z1[0] * lz,
            x1[1] * lx + y1[1] * ly,
            x1[2] * lx + y1[2] * ly + z1[2] * lz,
        )
        forearm = (
            x1[0] * vx + y1[0] * vy + z1[0] * vz,
            x1[1] * vx + y1[1] * vy,
            x1[2] * vx + y1[2] * vy + z1[2] * vz,
        )
        hand = (g.shoulder[0] + arm[0], g.shoulder[1] + arm[1], g.shoulder[2] + arm[2])
        roll_axis = z1  # Ry(pitch) z
        yaw_axis = x1  # R1 x; the elbow axis is R1 Rx(yaw) z
        elbow_axis = (-sy * y1[0] + cy * z1[0], -sy * y1[1], -sy * y1[2] + cy * z1[2])
        columns = [
            (arm[2], 0.0, -arm[0]),  # y x arm
            _cross(roll_axis, arm),
            _cross(yaw_axis, forearm),
            _cross(elbow_axis, forearm),
        ]
        return hand, columns

    def elbow_error(self, q: Sequence[float], upper_dir: Vector) -> float:
        """Distance [m] of NAO's elbow (the ElbowYaw joint) for the angles ``q`` [rad] from
        where the human's upper arm (unit direction ``upper_dir``) would put it."""
        cp, sp = math.cos(q[0]), math.sin(q[0])
        cr, sr = math.cos(q[1]), math.sin(q[1])
        ux, uy, _ = self.g.upper
        n = math.hypot(ux, uy)
        elbow = (cp * cr * ux - cp * sr * uy, sr * ux + cr * uy, -sp * cr * ux + sp * sr * uy)
        return math.dist(elbow, (upper_dir[0] * n, upper_dir[1] * n, upper_dir[2] * n))

    def closed_form(
        self, upper_dir: Vector, fore_dir: Vector, previous: Sequence[float] | None = None
    ) -> list[float]:
        """Angles [rad] putting NAO's upper arm and forearm along the unit directions.

        ``previous`` (the last frame's angles [rad]) decides the side where a direction
        NAO cannot reach leaves ShoulderPitch or ElbowYaw at a limit: both limits are
        equally far from it, and the nearer one to the last frame keeps the arm still.
        """
        g = self.g
        d, f = upper_dir, fore_dir
        pitch = _in_range(
            math.atan2(-d[2], d[0]),
            g.lower[0],
            g.upper_limit[0],
            None if previous is None else previous[0],
        )
        roll = math.asin(_clip(d[1], -1.0, 1.0)) - self._upper_offset
        roll = _clip(roll, g.lower[1], g.upper_limit[1])
        cp, sp, cr, sr = math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
        # Forearm direction in the upper-arm frame: R1^T f.
        fx = cp * cr * f[0] + sr * f[1] - sp * cr * f[2]
        fy = -cp * sr * f[0] + cr * f[1] + sp * sr * f[2]
        fz = sp * f[0] + cp * f[2]
        a, c = self._fore_dir
        elbow_roll = g.elbow_sign * math.acos(_clip(fx / a, -1.0, 1.0))
        elbow_yaw = _in_range(
            math.atan2(fz, fy) - math.atan2(c, a * math.sin(elbow_roll)),
            g.lower[2],
            g.upper_limit[2],
            None if previous is None else previous[2],
        )
        # Near a straight elbow the yaw is ill-defined: fade it to the rest value.
        weight = min(abs(math.sin(elbow_roll)) / STRAIGHT_ELBOW_SIN, 1.0)
        elbow_yaw = g.rest_yaw + weight * (elbow_yaw - g.rest_yaw)
        q = [pitch, roll, elbow_yaw, elbow_roll]
        return [_clip(q[i], g.lower[i], g.upper_limit[i]) for i in range(4)]

    def refine(self, q: list[float], target: Vector, iterations: int) -> tuple[list[float], float]:
        """DLS steps moving the gripper to ``target`` [m]; returns the best pose they
        reached and its error (a step that meets a joint limit can make things worse)."""
        g = self.g
        hand, cols = self.forward(q)
        e = (target[0] - hand[0], target[1] - hand[1], target[2] - hand[2])
        error = math.hypot(*e)
        best = (q, error)
        for _ in range(iterations):
            if error <= self.tolerance:
                break
            dq = self._step(cols, e, (True, True, True, True))
            free = tuple(
                not (
                    (q[i] <= g.lower[i] + 1e-9 and dq[i] < 0)
                    or (q[i] >= g.upper_limit[i] - 1e-9 and dq[i] > 0)
                )
                for i in range(4)
            )
            if not all(free):
                dq = self._step(cols, e, free)
            q = [_clip(q[i] + dq[i], g.lower[i], g.upper_limit[i]) for i in range(4)]
            hand, cols = self.forward(q)
            e = (target[0] - hand[0], target[1] - hand[1], target[2] - hand[2])
            error = math.hypot(*e)
            if error < best[1]:
                best = (q, error)
        return best

    def _step(self, cols: list[Vector], e: Vector, free: Sequence[bool]) -> list[float]:
        """``J^T (J J^T + lambda^2 I)^-1 e`` over the free columns."""
        zero = (0.0, 0.0, 0.0)
        a, b, c, d = (col if on else zero for col, on in zip(cols, free, strict=True))
        # Symmetric J J^T + lambda^2 I, written out (4 columns, 3 rows).
        m00 = a[0] * a[0] + b[0] * b[0] + c[0] * c[0] + d[0] * d[0] + self.damping2
        m11 = a[1] * a[1] + b[1] * b[1] + c[1] * c[1] + d[1] * d[1] + self.damping2
        m22 = a[2] * a[2] + b[2] * b[2] + c[2] * c[2] + d[2] * d[2] + self.damping2
        m01 = a[0] * a[1] + b[0] * b[1] + c[0] * c[1] + d[0] * d[1]
        m02 = a[0] * a[2] + b[0] * b[2] + c[0] * c[2] + d[0] * d[2]
        m12 = a[1] * a[2] + b[1] * b[2] + c[1] * c[2] + d[1] * d[2]
        # Adjugate of the symmetric matrix; it is positive definite, so det > 0.
        i00 = m11 * m22 - m12 * m12
        i01 = m02 * m12 - m01 * m22
        i02 = m01 * m12 - m02 * m11
        i11 = m00 * m22 - m02 * m02
        i12 = m01 * m02 - m00 * m12
        i22 = m00 * m11 - m01 * m01
        det = m00 * i00 + m01 * i01 + m02 * i02
        x0 = (i00 * e[0] + i01 * e[1] + i02 * e[2]) / det
        x1 = (i01 * e[0] + i11 * e[1] + i12 * e[2]) / det
        x2 = (i02 * e[0] + i12 * e[1] + i22 * e[2]) / det
        return [col[0] * x0 + col[1] * x1 + col[2] * x2 for col in (a, b, c, d)]

    def solve(
        self,
        upper_human: Vector,
        fore_human: Vector,
        previous: Sequence[float] | None = None,
    ) -> tuple[list[float], float]:
        """Arm angles for one human arm.

        Args:
            upper_human: human shoulder -> elbow in NAO's torso frame (any scale).
            fore_human: human elbow -> hand in the same frame and scale.
            previous: this arm's angles [rad] in the frame before, for a sequence. A
                human arm can be copied by poses far apart (the shoulder or elbow turned
                the other way round), and a solve of each frame alone can switch between
                them from one frame to the next while the hand barely moves. With
                ``previous`` the closed form stays on its side, a pose continued from
                ``previous`` is tried where the closed form still jumps (``JUMP_RAD``),
                and the pose kept is the one with the least gripper error, elbow error
                (``ELBOW_WEIGHT``) and jump (``JUMP_COST_M_PER_RAD``) together.

        Returns:
            ``(angles, error)``: the 4 angles [rad] within the limits and the gripper's
            distance [m] from the target (NAO's shoulder plus the human's shoulder -> hand
            vector scaled by the ratio of arm lengths).
        """
        g = self.g
        upper_dir, fore_dir = unit(upper_human), unit(fore_human)
        q = self.closed_form(upper_dir, fore_dir, previous)
        human_length = math.hypot(*upper_human) + math.hypot(*fore_human)
        scale = self.length / human_length
        reach = [(upper_human[i] + fore_human[i]) * scale for i in range(3)]
        target = (g.shoulder[0] + reach[0], g.shoulder[1] + reach[1], g.shoulder[2] + reach[2])
        # Aim within the distances NAO's arm can make (a human hand next to its own
        # shoulder is nearer than NAO's elbow bends); the error is measured to ``target``.
        distance = math.hypot(*reach)
        stretch = _clip(distance, g.reach[0], g.reach[1]) / distance
        aim = tuple(g.shoulder[i] + reach[i] * stretch for i in range(3))
        tried = [self.refine(q, aim, self.iterations)]
        if previous is not None and _furthest(tried[0][0], previous) > JUMP_RAD:
            start = [_clip(previous[i], g.lower[i], g.upper_limit[i]) for i in range(4)]
            tried.append(self.refine(start, aim, self.iterations))
        # A closed form that starts in a corner of the limits (a human arm NAO cannot copy,
        # e.g. the elbow far behind the back) gets restarts from neutral seeds.
        for seed in g.seeds:
            if min(error for _, error in tried) <= RESEED_ERROR_M:
                break
            tried.append(self.refine(list(seed), aim, RESEED_ITERATIONS))
        if previous is None:
            q = min(tried, key=lambda pose: pose[1])[0]  # the first of equals: closed form
        else:
            q = min(
                tried,
                key=lambda pose: (
                    pose[1]
                    + ELBOW_WEIGHT * self.elbow_error(pose[0], upper_dir)
                    + JUMP_COST_M_PER_RAD * max(_furthest(pose[0], previous) - JUMP_RAD, 0.0)
                ),
            )[0]
        hand, _ = self.forward(q)
        return q, math.dist(hand, target)
