"""The balance and self-collision stage: the chain's last gate for a standing NAO.

:class:`BodyGuard` runs inside :class:`nao_duet.robot.safety.SafetyFilter`, around
:func:`~nao_duet.robot.safety.apply_limits` (so everything the limits guarantee still
holds: it only ever moves a command back toward the last one, or holds the legs):

1. **Feet** (before the limits): while standing, the soles must stay where they are, so a
   request whose legs would move one sole relative to the other is corrected: its 11 leg
   angles (``LHipYawPitch`` drives both hips: one motor) are projected onto the postures
   that keep the start's left-to-right sole transform (damped Newton steps on the
   relative transform's error on its analytic Jacobian, minimum change in joint space),
   then the leg step is scaled as a whole into the velocity window so the limits do not
   bend it off that set joint by joint (:attr:`~nao_duet.robot.safety.ClampReason.FEET`).
   After the limits, a command whose soles still moved beyond ``sole_tolerance`` keeps
   the last command's legs.
2. **Along the way** (after the limits): the step from the last command to the command is
   sampled (shares 0, 1/64, 1/32, 1/16, 1/8, ..., 1), their kinematics in one batched
   call, and cut before the first sample where
   - the **centre of mass** has less than ``com_margin`` to the support polygon's edge
     (:attr:`~nao_duet.robot.safety.ClampReason.BALANCE_STATIC`), or
   - a shape pair (an arm against torso, head, legs, feet or the other arm; leg against
     leg) comes closer than ``collision_margin``
     (:attr:`~nao_duet.robot.safety.ClampReason.SELF_COLLISION`);
   a start posture already inside a margin may move only where that does not get worse.
   When the end of the step keeps its margins with room for the way there (a margin
   changes at most as fast as the points move), the step is not sampled; when it is, a
   pair is measured at a sample only where that bound does not keep its margin.
3. **Zero-moment point** (cart-table model): among the remaining samples the largest whose
   ZMP, ``p = c - (c_z / g) * c''`` from the centre of mass ``c`` of this command and of
   the commands sent ``zmp_baseline`` and ``2 * zmp_baseline`` ticks before (all in the
   left sole's frame, which does not move while standing), stays ``zmp_margin`` inside the
   polygon, this tick and the ticks after it if the robot then held the command (a stop
   must stay inside too: a motion is slowed before it is too fast to stop); where none
   does, the one with the most room, never less than half the step. A fast move is so
   spread over more ticks (:attr:`~nao_duet.robot.safety.ClampReason.BALANCE_DYNAMIC`).

The geometry (kinematics, centre of mass, sole frames and Jacobians, pair distances) runs
in MuJoCo (:mod:`nao_duet.robot.body_mujoco`) on the same shapes as the numpy
:class:`~nao_duet.robot.body.BodyModel`, whose :class:`SoleKeeper` the retargeter uses.
By default the steps above run compiled (:mod:`nao_duet.robot.guard_kernels`: numba
calling MuJoCo's C functions, the same steps and numbers as the Python methods here,
which stay the reference: about 0.1 ms per command instead of 0.2 to 0.7).

The support polygon is the convex hull of both soles' FSR points (the package's foot
outline), which lie 10 to 25 mm inside NAO's sole edges: a margin here is a larger margin
to the sole's outline. Units: m, rad, s.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import mujoco
import numpy as np
from nao_duet.robot.body import BodyModel, body_model
from nao_duet.robot.body_mujoco import MjBody
from nao_duet.robot.exceptions import RobotError
from nao_duet.robot.joints import NAO_V6, JointTable

GRAVITY = 9.81
"""[m/s^2]."""

_LEG_JOINTS = (
    "LHipYawPitch",
    "LHipRoll",
    "LHipPitch",
    "LKneePitch",
    "LAnklePitch",
    "LAnkleRoll",
    "RHipRoll",
    "RHipPitch",
    "RKneePitch",
    "RAnklePitch",
    "RAnkleRoll",
)
_ROTATION_LENGTH = 0.05  # [m]: a sole's half length, weighs its rotation against position
_NEWTON_STEPS = 3
_DAMPING = 1e-4  # [m]: damped least squares, keeps the step finite at a stretched knee
_JACOBIAN_STEP = 1e-5  # [rad]: finite-difference step of the relative-sole Jacobian
_PATH_FACTOR = 1.25  # a point's path over one step against its chord (joint steps < 0.1 rad)
_REPORT_EXTRA = 0.05  # [m]: pair distances are measured up to collision_margin + this
_BOUND_SLACK = 0.0005  # [m]: a sample is measured unless its bound keeps the margin by this
_EYE3, _EYE6 = np.eye(3), np.eye(6)
_LOG = logging.getLogger(__name__)
_NONE_CACHED = np.zeros(0)  # the compiled finish's "prepare left no posture"


class GuardConfigError(RobotError, ValueError):
    """A balance or self-collision setting out of its valid range."""


@dataclass(frozen=True)
class GuardConfig:
    """The stage's margins, validated once. The retargeter plans with the same ones.

    Attributes:
        com_margin: distance kept by the centre of mass's ground projection from the
            support polygon's edge [m].
        zmp_margin: the same for the zero-moment point estimate [m].
        zmp_baseline: ticks between the three centre-of-mass samples of the acceleration
            estimate (the servos smooth a one-tick acceleration away; 3 ticks = 36 ms).
        collision_margin: surface distance kept between checked capsule pairs [m].
        sole_tolerance: how far one sole may move relative to the other [m].
        sole_rotation_tolerance: how far it may turn relative to the other [rad].
        fractions: samples of each step checked along the way.
        enabled: False passes every command through (a robot that is not standing).
    """

    com_margin: float = 0.025
    zmp_margin: float = 0.035
    zmp_baseline: int = 3
    collision_margin: float = 0.010
    sole_tolerance: float = 0.0005
    sole_rotation_tolerance: float = 0.005
    fractions: int = 8
    enabled: bool = True

    def __post_init__(self) -> None:
        for name in (
            "com_margin",
            "zmp_margin",
            "collision_margin",
            "sole_tolerance",
            "sole_rotation_tolerance",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 <= value < 0.1):
                raise GuardConfigError(f"{name} must be a number in [0, 0.1), got {value!r}")
        for name, low in (("zmp_baseline", 1), ("fractions", 1)):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and low <= value <= 64):
                raise GuardConfigError(f"{name} must be an int in [{low}, 64], got {value!r}")


def _hull(points: np.ndarray) -> np.ndarray:
    """Convex hull (counter-clockwise) of ``(n, 2)`` points, Andrew's monotone chain."""
    pts = sorted({(float(x), float(y)) for x, y in points})

    def turn(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    chain: list[tuple[float, float]] = []
    for seq in (pts, pts[::-1]):
        part: list[tuple[float, float]] = []
        for p in seq:
            while len(part) >= 2 and turn(part[-2], part[-1], p) <= 0:
                part.pop()
            part.append(p)
        chain += part[:-1]
    return np.array(chain)


@dataclass(frozen=True)
class SupportPolygon:
    """A convex polygon as inward edge normals: ``margin(p) = min(normals @ p - offsets)``.

    Attributes:
        vertices: ``(n, 2)`` counter-clockwise [m].
        normals: ``(n, 2)`` inward unit normals.
        offsets: ``(n,)`` [m].
    """

    vertices: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray

    @classmethod
    def of(cls, points: np.ndarray) -> SupportPolygon:
        """The hull of ``points`` ``(n, 2)`` [m]."""
        v = _hull(points)
        edge = np.roll(v, -1, axis=0) - v
        normals = (
            np.column_stack([-edge[:, 1], edge[:, 0]]) / np.hypot(edge[:, 0], edge[:, 1])[:, None]
        )
        return cls(v, normals, np.sum(normals * v, axis=1))

    def margin(self, points: np.ndarray) -> np.ndarray:
        """Signed distance [m] of ``(..., 2)`` points inside the polygon (negative: out)."""
        return (points @ self.normals.T - self.offsets).min(axis=-1)

    def margin_of(self, x: float, y: float) -> float:
        """:meth:`margin` of one point ``(x, y)`` [m], in plain floats (the per-tick path:
        a handful of edges costs less in Python than a numpy call)."""
        return min([nx * x + ny * y - c for nx, ny, c in self.edges])

    @property
    def edges(self) -> list[tuple[float, float, float]]:
        """``(nx, ny, offset)`` per edge, as floats (made once)."""
        edges = self.__dict__.get("_edge_list")
        if edges is None:
            edges = [
                (float(a), float(b), float(c))
                for (a, b), c in zip(self.normals, self.offsets, strict=True)
            ]
            object.__setattr__(self, "_edge_list", edges)
        return edges


@dataclass(frozen=True)
class GuardVerdict:
    """What the stage did to one command.

    Attributes:
        command: the command after the stage [rad].
        reason: ``"feet"``, ``"balance_static"``, ``"balance_dynamic"``,
            ``"self_collision"`` or ``None`` (unchanged).
        fraction: the share of the step from the last command that was kept.
        com_margin: of the command [m]; ``zmp_margin``: its ZMP's [m];
        clearance: the smallest capsule-pair surface distance [m] (at most
            ``collision_margin`` + 0.05 m: pairs farther apart read as that).
    """

    command: np.ndarray
    reason: str | None
    fraction: float
    com_margin: float
    zmp_margin: float
    clearance: float


def _relative_error(t: np.ndarray, soles: np.ndarray, ref_rot, ref_pos):
    """``(K, 6)`` error of the right sole relative to the left against the reference:
    position [m] and rotation [rad] scaled by :data:`_ROTATION_LENGTH` (so both in m),
    from link transforms ``t`` ``(K, L, 4, 4)``."""
    left, right = t[:, soles[0]], t[:, soles[1]]
    rl_t = np.swapaxes(left[:, :3, :3], -1, -2)
    p_rel = (rl_t @ (right[:, :3, 3] - left[:, :3, 3])[..., None])[..., 0]
    m = ref_rot.T @ (rl_t @ right[:, :3, :3])  # reference-to-actual relative rotation
    w = 0.5 * np.stack(
        [m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], -1
    )
    return np.concatenate([p_rel - ref_pos, _ROTATION_LENGTH * w], axis=-1)


class SoleKeeper:
    """Keeps the right sole where a reference posture puts it relative to the left one.

    Args:
        reference: the posture ``(26,)`` [rad] whose sole placement is kept.
        body: the body model; ``table``: the joint table.

    Attributes:
        ref_rot, ref_pos: the right sole's rotation and position [m] in the left sole's
            frame in the reference posture.
    """

    def __init__(self, reference: np.ndarray, body: BodyModel, table: JointTable = NAO_V6) -> None:
        self.body = body
        self.legs = np.array([table.index(n) for n in _LEG_JOINTS])
        self.master, self.slave = table.index(table.hip_master), table.index(table.hip_slave)
        self.soles = body.sole_index
        t = body.transforms(np.asarray(reference, dtype=float)[None])
        rl, pl = t[0, self.soles[0], :3, :3], t[0, self.soles[0], :3, 3]
        self.ref_rot = rl.T @ t[0, self.soles[1], :3, :3]
        self.ref_pos = rl.T @ (t[0, self.soles[1], :3, 3] - pl)

    def error_of(self, t: np.ndarray) -> np.ndarray:
        """``(K, 6)`` error [m] (rotation x 0.05 m) from link transforms ``(K, L, 4, 4)``."""
        return _relative_error(t, self.soles, self.ref_rot, self.ref_pos)

    def error(self, q: np.ndarray) -> np.ndarray:
        """``(K, 6)`` error of postures ``(K, 26)`` [rad]."""
        return self.error_of(self.body.transforms(q))

    @staticmethod
    def sizes(error: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] and rotation [rad] parts of errors ``(..., 6)``."""
        p = np.sqrt(np.sum(error[..., :3] ** 2, axis=-1))
        return p, np.sqrt(np.sum(error[..., 3:] ** 2, axis=-1)) / _ROTATION_LENGTH

    def project(self, q: np.ndarray, steps: int = _NEWTON_STEPS, stop: float = 5e-5) -> np.ndarray:
        """Postures ``(N, 26)`` with the 11 leg angles moved (damped Newton steps, least
        change in joint space) until the soles' error is below ``stop`` [m]."""
        q = np.array(q, dtype=float)
        legs, n = self.legs, len(self.legs)
        h = _JACOBIAN_STEP
        rows = np.arange(1, n + 1)
        for _ in range(steps):
            probe = np.repeat(q[:, None], n + 1, axis=1)  # (N, 12, 26)
            probe[:, rows, legs] += h
            probe[..., self.slave] = probe[..., self.master]
            err = self.error(probe.reshape(-1, q.shape[-1])).reshape(len(q), n + 1, 6)
            e0 = err[:, 0]
            todo = np.max(np.abs(e0), axis=-1) >= stop
            if not todo.any():
                break
            jac = np.swapaxes(err[:, 1:] - e0[:, None], -1, -2) / h  # (N, 6, 11)
            gram = jac @ np.swapaxes(jac, -1, -2) + _DAMPING**2 * np.eye(6)
            step = (np.swapaxes(jac, -1, -2) @ np.linalg.solve(gram, -e0[..., None]))[..., 0]
            q[np.ix_(np.flatnonzero(todo), legs)] += step[todo]
            q[:, self.slave] = q[:, self.master]
        return q


class BodyGuard:
    """The stage with its state: the reference sole placement, recent centres of mass.

    The geometry runs in MuJoCo (:class:`~nao_duet.robot.body_mujoco.MjBody`, the same
    shapes as ``body``); ``body`` supplies the foot outlines, the checked pairs and the
    retargeter's :class:`SoleKeeper` (:attr:`keeper`).

    Args:
        start: the posture the filter starts from [rad] (the standing robot's measured one).
        period: the tick period [s].
        max_step_rate: per joint, the velocity the limits allow [rad/s] (``max_velocity *
            velocity_scale``), for the leg step's scaling.
        lower, upper: the limits' command range per joint [rad] (margins applied).
        config: margins.
        table: the joint table.
        body: the body model (default: the package's).
        compiled: run the stage in the compiled kernels
            (:mod:`nao_duet.robot.guard_kernels`, loaded here: the first guard of a
            process waits about 1 s for numba and its cache, 30 s for a cold compile);
            False: in the Python methods below (the reference the kernels are tested
            against).

    Attributes:
        active: whether the start posture is standing (both soles flat, side by side, the
            centre of mass over them); an inactive guard passes commands through.
    """

    def __init__(
        self,
        start: np.ndarray,
        period: float,
        max_step_rate: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        config: GuardConfig = GuardConfig(),  # noqa: B008 (frozen)
        table: JointTable = NAO_V6,
        body: BodyModel | None = None,
        compiled: bool = True,
    ) -> None:
        self.config = config
        self.body = body if body is not None else body_model()
        self.period = float(period)
        self._rate = np.asarray(max_step_rate, dtype=float)
        self._lower, self._upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        self._legs = np.array([table.index(n) for n in _LEG_JOINTS])
        self._leg_lower, self._leg_upper = self._lower[self._legs], self._upper[self._legs]
        self._leg_rate = self._rate[self._legs]
        self._hands = np.array([table.index(n) for n in ("LHand", "RHand")])
        self._master, self._slave = table.index(table.hip_master), table.index(table.hip_slave)
        # Samples of a step: evenly spaced (the checks along the way), and a few small
        # ones, so a motion from rest can start as slowly as its ZMP needs.
        even = np.linspace(0.0, 1.0, config.fractions + 1)
        self._fractions = np.union1d(even, [1 / 64, 1 / 32, 1 / 16])
        self.geometry = MjBody(
            self.body, len(self._fractions), config.collision_margin + _REPORT_EXTRA, table
        )
        g = self.geometry
        self._select = g.leg_selection(_LEG_JOINTS, table.hip_slave, table.hip_master)
        self._newton = (
            np.zeros((6, 12)),  # the error's map of the four site Jacobians
            np.zeros((3, 3)),  # [d]x
            np.zeros((3, 3)),  # 0.5 L (tr(M) I - M)
            np.zeros((6, 6)),  # damped Gram matrix, then its Cholesky factor
            np.zeros(6),
            np.zeros(len(_LEG_JOINTS)),
        )
        self._m, self._rel = np.zeros((3, 3)), np.zeros((3, 3))
        start = np.array(start, dtype=float)
        self.keeper = SoleKeeper(start, self.body, table)
        g.pose(start)
        rl, pl, rr, pr = g.soles()
        self._ref_rot = rl.T @ rr
        self._ref_pos = rl.T @ (pr - pl)
        self._ref_rot_t = self._ref_rot.T.copy()
        self._half_ref_rot_t = 0.5 * _ROTATION_LENGTH * self._ref_rot_t
        self._ref_pos_list = self._ref_pos.tolist()
        # The polygon in the left sole's frame: both outlines, the right one placed by the
        # reference transform (the feet keep it, so the polygon is fixed).
        left = self.body.foot_outline["l_sole"]
        right = self.body.foot_outline["r_sole"]
        right_in_left = (self._ref_rot[:2, :2] @ right.T).T + self._ref_pos[:2]
        self.polygon = SupportPolygon.of(np.vstack([left, right_in_left]))
        com = rl.T @ (g.com() - pl)
        tilt = math.acos(min(1.0, float(self._ref_rot[2, 2])))
        self.active = bool(
            config.enabled
            and tilt < 0.05
            and abs(float(self._ref_pos[2])) < 0.005
            and float(self.polygon.margin(com[:2])) > 0
        )
        n_hist = 2 * config.zmp_baseline
        self._history = np.repeat(com[None], n_hist, axis=0)  # oldest first
        self._zmp_gain = 1.0 / (GRAVITY * (config.zmp_baseline * self.period) ** 2)
        self._zmp_of: np.ndarray | None = None  # the history the constants were made for
        self._zmp_list: list[tuple[float, float, float]] = []
        self.last_verdict: GuardVerdict | None = None
        # The last command's state: centre of mass (sole frame), static margin, clearances.
        self._last = (com, float(self.polygon.margin(com[:2])), g.clearances())
        self._last_points = g.points()
        self._undo: tuple | None = None
        self._cached: np.ndarray | None = None  # the posture the geometry holds, its soles kept
        self._shape = start.shape
        self.compiled = bool(compiled) and self.active
        self._kernels = None
        if self.compiled:
            try:
                self._compile(start)
            except Exception as exc:  # noqa: BLE001 (any failure of numba or its cache)
                # The Python methods make the same decisions, at about five times the
                # cost: a broken compiler must not keep a robot from its safety chain.
                _LOG.warning(
                    "balance stage: the compiled kernels are unavailable (%s: %s);"
                    " running the Python stage (same decisions, slower)",
                    type(exc).__name__,
                    str(exc).splitlines()[0] if str(exc) else "",
                )
                self.compiled, self._kernels = False, None
                self.geometry.pose(start)

    def _compile(self, start: np.ndarray) -> None:
        """Load the compiled kernels (:mod:`nao_duet.robot.guard_kernels`: numba compiles
        them on first use, then loads them from its cache) and run both once on the start
        posture, so that no command waits for a compile."""
        from nao_duet.robot import guard_kernels as k  # numba loads only with a guard

        g, cfg = self.geometry, self.config
        m, d, bm, bd = g.model, g.data, g.batch_model, g.batch_data
        cf = np.zeros(11)
        cf[k.CF_SOLE_TOL] = cfg.sole_tolerance
        cf[k.CF_SOLE_ROT_TOL] = cfg.sole_rotation_tolerance
        cf[k.CF_COM_MARGIN] = cfg.com_margin
        cf[k.CF_ZMP_MARGIN] = cfg.zmp_margin
        cf[k.CF_COLLISION_MARGIN] = cfg.collision_margin
        cf[k.CF_ZMP_GAIN] = self._zmp_gain
        cf[k.CF_REPORT] = g.report
        cf[k.CF_ROTATION_LENGTH] = _ROTATION_LENGTH
        cf[k.CF_DAMPING] = _DAMPING
        cf[k.CF_PATH_FACTOR] = _PATH_FACTOR
        cf[k.CF_BOUND_SLACK] = _BOUND_SLACK
        ci = np.zeros(7, dtype=np.int64)
        ci[k.CI_LEFT], ci[k.CI_RIGHT] = g._sites
        ci[k.CI_MASTER], ci[k.CI_SLAVE] = self._master, self._slave
        ci[k.CI_BASELINE] = cfg.zmp_baseline
        ci[k.CI_NSITE], ci[k.CI_NGEOM] = m.nsite, m.ngeom
        ptr = np.array([m._address, d._address, bm._address, bd._address], dtype=np.uint64)
        views = (d.qpos, d.xipos, d.site_xmat, d.site_xpos, d.geom_xmat, d.geom_xpos)
        bviews = (bd.qpos, bd.xipos, bd.site_xmat, bd.site_xpos, bd.geom_xpos)
        consts = (self._ref_rot, self._ref_pos, self._half_ref_rot_t, self._select, g._jac)
        polygon = np.column_stack([self.polygon.normals, self.polygon.offsets])
        geo = (g._weight, polygon, self._fractions, g._local_points, g._pair_geoms, m.geom_rbound)
        qidx, legs, hands = g._qidx, self._legs, self._hands
        limits = (self._leg_lower, self._leg_upper, self._leg_rate)
        prepare = (ptr, views, ci, cf, qidx, legs, consts, limits)
        finish = (ptr, views, bviews, ci, cf, qidx, legs, hands, consts, geo)
        k.prepare(*prepare, start.copy(), start.copy(), 0.0)
        com0, static0, clear0 = self._last
        state = (self._history, com0, clear0, self._last_points)
        k.finish(*finish, state, static0, start.copy(), start.copy(), _NONE_CACHED)
        g.pose(start)
        self._kernels = (k, (prepare, finish))

    # ------------------------------------------------------------------------ geometry

    def _sole_error(self) -> list[float]:
        """The posed model's relative-sole error ``[x, y, z, rx, ry, rz]`` (m; rotation x
        0.05 m, as :func:`_relative_error`); its frames stay in ``self._frames``."""
        rl, pl, rr, pr = self.geometry.soles()
        m, rel = self._m, self._rel
        mujoco.mju_mulMatTMat(rel, rl, rr)
        mujoco.mju_mulMatTMat(m, self._ref_rot, rel)  # reference-to-actual rotation
        d = pr - pl
        p = (rl.T @ d).tolist()
        mm = m.ravel().tolist()
        h = 0.5 * _ROTATION_LENGTH
        ref = self._ref_pos_list
        self._frames = (rl, d, mm)
        return [
            p[0] - ref[0],
            p[1] - ref[1],
            p[2] - ref[2],
            h * (mm[7] - mm[5]),
            h * (mm[2] - mm[6]),
            h * (mm[3] - mm[1]),
        ]

    def _feet_ok_one(self, e: np.ndarray) -> bool:
        cfg = self.config
        p = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        r = math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5]) / _ROTATION_LENGTH
        return p <= cfg.sole_tolerance and r <= cfg.sole_rotation_tolerance

    def sole_error(self, q: np.ndarray) -> np.ndarray:
        """``(K, 6)`` relative-sole error of postures ``(K, 26)`` (m; rotation x 0.05 m)."""
        return self.keeper.error(q)

    def _sole_jacobian(self) -> np.ndarray:
        """``(6, 11)`` Jacobian of :meth:`_sole_error` over the leg angles at the posture
        it was last called on (analytic, from MuJoCo's site Jacobians)."""
        g = self.geometry
        mix, skew, tmp = self._newton[:3]
        rl, d, mm = self._frames
        rl_t = rl.T
        # d/dq of R_l^T (p_r - p_l): R_l^T (J_pr - J_pl + [d]x J_rl); of the rotation
        # error 0.5 vee(M - M^T), M = A^T R_l^T R_r: 0.5 (tr(M) I - M) A^T R_l^T
        # (J_rr - J_rl). Both as one (6, 12) map of the four stacked site Jacobians.
        dx, dy, dz = d.tolist()
        skew[0, 1], skew[0, 2], skew[1, 2] = -dz, dy, -dx
        skew[1, 0], skew[2, 0], skew[2, 1] = dz, -dy, dx
        np.negative(rl_t, out=mix[:3, 0:3])
        np.matmul(rl_t, skew, out=mix[:3, 3:6])
        mix[:3, 6:9] = rl_t
        np.subtract(_EYE3 * (mm[0] + mm[4] + mm[8]), self._m, out=tmp)
        np.matmul(tmp, self._half_ref_rot_t @ rl_t, out=mix[3:, 9:12])
        np.negative(mix[3:, 9:12], out=mix[3:, 3:6])
        jac = mix @ (g.sole_jacobians() @ self._select)  # (6, 11)
        return jac

    def _project_legs(
        self, q: np.ndarray, steps: int, error: list[float] | None = None
    ) -> np.ndarray:
        """``q`` with its 11 leg angles moved onto the reference sole placement: damped
        Newton steps (least change in joint space) on MuJoCo's analytic sole Jacobians,
        until the error is below a tenth of ``sole_tolerance`` [m]. ``error``: the
        :meth:`_sole_error` of ``q``, the geometry posed at ``q`` (saves a pose)."""
        q = np.array(q, dtype=float)
        g = self.geometry
        legs, stop = self._legs, 0.1 * self.config.sole_tolerance
        gram, sol, step = self._newton[3:]
        for k in range(steps):
            if k or error is None:
                g.pose(q)
                e = self._sole_error()
            else:
                e = error
            if max(map(abs, e)) < stop:
                break
            jac = self._sole_jacobian()
            np.matmul(jac, jac.T, out=gram)
            gram.flat[::7] += _DAMPING**2
            mujoco.mju_cholFactor(gram, 0.0)
            mujoco.mju_cholSolve(sol, gram, np.array(e))
            mujoco.mju_mulMatTVec(step, jac, sol)
            q[legs] -= step
            q[self._slave] = q[self._master]
        return q

    # --------------------------------------------------------------------------- stage

    def prepare(self, request: np.ndarray, last: np.ndarray, elapsed: float) -> np.ndarray:
        """The request with legs that keep the soles in place and step within the velocity
        window as a whole (stage 1). Non-finite values stay (the limits hold them)."""
        if not self.active:
            return request
        x = np.array(request, dtype=float)
        if self._kernels is not None and x.shape == last.shape == self._shape:
            return self._prepare_compiled(x, last, elapsed)
        legs = self._legs
        finite_all = np.isfinite(x)
        finite = finite_all[legs]
        if not finite.all():  # a held leg joint: the whole legs hold
            x[legs[finite]] = last[legs[finite]]
            return x
        x[self._slave] = x[self._master]
        x[legs] = np.minimum(np.maximum(x[legs], self._leg_lower), self._leg_upper)
        held = ~finite_all  # arms or head held: the limits hold them, FK needs numbers
        any_held = not finite_all.all()
        if any_held:
            x[held] = last[held]
        self._cached = None
        x_legs, last_legs = x[legs], last[legs]
        if x_legs.tolist() == last_legs.tolist():
            # The last command's legs: they keep the soles (checked when it was sent) and
            # take no step.
            if any_held:
                x[held] = np.asarray(request, dtype=float)[held]
            return x
        self.geometry.pose(x)
        posed = True
        error = self._sole_error()
        if not self._feet_ok_one(error):
            x = self._project_legs(x, _NEWTON_STEPS, error)
            posed = False
        try:
            dt = float(elapsed)
        except (TypeError, ValueError):
            dt = 0.0  # apply_limits names the problem
        dt = min(dt, self.period) if math.isfinite(dt) and dt > 0 else 0.0
        window = self._leg_rate * dt
        delta = x[legs] - last_legs
        over = np.abs(delta) > window
        if over.any():
            share = float(np.min(window[over] / np.abs(delta[over])))
            x[legs] = last_legs + share * delta
            x[self._slave] = x[self._master]
            x = self._project_legs(x, 1)
            # The re-projection moves the legs by second-order amounts: keep them inside.
            x[legs] = np.minimum(np.maximum(x[legs], last_legs - window), last_legs + window)
            posed = False
        x[self._slave] = x[self._master]
        if posed:
            self._cached = x.copy()
        if any_held:
            x[held] = np.asarray(request, dtype=float)[held]
        return x

    def _prepare_compiled(self, request: np.ndarray, last: np.ndarray, elapsed) -> np.ndarray:
        """:meth:`prepare` in the compiled kernel (``request``, ``last``: ``(26,)``)."""
        try:
            dt = float(elapsed)
        except (TypeError, ValueError):
            dt = 0.0  # apply_limits names the problem
        dt = min(dt, self.period) if math.isfinite(dt) and dt > 0 else 0.0
        kernels, args = self._kernels
        x, cached = kernels.prepare(*args[0], request, np.array(last, dtype=float), dt)
        self._cached = cached if len(cached) else None
        return x

    def finish(self, command: np.ndarray, last: np.ndarray) -> GuardVerdict:
        """Stages 1 (the check), 2 and 3 on a command already within the limits."""
        if not self.active:
            v = GuardVerdict(command, None, 1.0, math.nan, math.nan, math.nan)
            self.last_verdict = v
            return v
        cached, self._cached = self._cached, None
        if self._kernels is not None and command.shape == last.shape == self._shape:
            kernels, args = self._kernels
            com0, static0, clear0 = self._last
            out, code, fraction, com, static, zmp, clear, points, history, least = kernels.finish(
                *args[1],
                (self._history, com0, clear0, self._last_points),
                static0,
                np.array(command, dtype=float),
                np.array(last, dtype=float),
                _NONE_CACHED if cached is None else cached,
            )
            self._undo = (self._history, self._last, self._last_points)
            self._history, self._last, self._last_points = history, (com, static, clear), points
            v = GuardVerdict(out, kernels.REASONS[code], fraction, static, zmp, least)
            self.last_verdict = v
            return v
        g = self.geometry
        legs = self._legs
        if cached is not None and cached.tolist() == command.tolist():
            feet_ok = True  # prepare posed these legs and found they keep the soles
        else:
            g.pose(command)
            # Legs the last command had keep the soles (it was checked when it was sent).
            feet_ok = command[legs].tolist() == last[legs].tolist() or self._feet_ok_one(
                self._sole_error()
            )
        reason = None
        x = command
        if not feet_ok:
            x = np.array(command)
            x[self._legs] = last[self._legs]
            x[self._slave] = last[self._slave]
            g.pose(x)
            reason = "feet"
        # The common case in one posture: when the end of the step keeps its margins with
        # room for the way there (a margin changes at most as fast as the points move, so
        # along the way it stays above (start + end - path length) / 2), no sampling.
        com0, static0, clear0 = self._last
        rl, pl, _, _ = g.soles()
        com1 = rl.T @ (g.com() - pl)
        c1 = com1.tolist()
        static1 = self.polygon.margin_of(c1[0], c1[1])
        cfg = self.config
        zmp1 = self._zmp_margin_of(c1)
        moved_com = _PATH_FACTOR * math.hypot(c1[0] - com0[0], c1[1] - com0[1])
        points = g.points()
        moved = _PATH_FACTOR * g.pair_motion(points, self._last_points)
        if static0 + static1 - moved_com < 2 * cfg.com_margin or zmp1 < cfg.zmp_margin:
            return self._sampled(x, last, reason, None, points, moved)  # its distances later
        clear1 = g.clearances()
        if (clear0 + clear1 - moved).min() >= 2 * cfg.collision_margin:
            return self._commit(x, reason, 1.0, com1, static1, zmp1, clear1, points)
        return self._sampled(x, last, reason, clear1, points, moved)

    def _zmp_margin(self, com: np.ndarray) -> np.ndarray:
        """Cart-table ZMP margins [m] of commands with centres of mass ``com`` ``(K, 3)``:
        the least over this tick and the ``2 * zmp_baseline - 1`` ticks after it if the
        robot then held this command (an arrival, a stale target, an e-stop: a stop must
        stay inside too, so a motion is slowed before it is too fast to stop)."""
        self._zmp_terms()
        terms = self._zmp_array  # (2b, 3): sign, kx, ky
        scale = com[:, None, 2:3] * self._zmp_gain  # c_z / (g (b T)^2)
        c_xy = com[:, None, :2]
        zmp = c_xy - scale * (terms[:, :1] * c_xy + terms[:, 1:])
        return self.polygon.margin(zmp).min(axis=-1)

    def _zmp_margin_of(self, com: list[float]) -> float:
        """:meth:`_zmp_margin` of one centre of mass ``[x, y, z]`` [m], in plain floats."""
        cx, cy, cz = com
        scale = cz * self._zmp_gain
        zmp = [
            (cx - scale * (sign * cx + kx), cy - scale * (sign * cy + ky))
            for sign, kx, ky in self._zmp_terms()
        ]
        return min([nx * x + ny * y - c for x, y in zmp for nx, ny, c in self.polygon.edges])

    def _zmp_terms(self) -> list[tuple[float, float, float]]:
        """The ZMP's history terms ``(sign, kx, ky)`` per tick j ahead, made once per
        history: with c this command's centre of mass and h the history (oldest first),
        the acceleration at tick k + j is (c - 2 h[b + j] + h[j]) / (b T)^2 for j < b,
        then (c - 2 c + h[j]) / (b T)^2: a sign on c and a constant."""
        hist = self._history
        if self._zmp_of is not hist:
            b = self.config.zmp_baseline
            h = hist.tolist()
            self._zmp_list = [
                (1.0, h[j][0] - 2.0 * h[b + j][0], h[j][1] - 2.0 * h[b + j][1])
                if j < b
                else (-1.0, h[j][0], h[j][1])
                for j in range(2 * b)
            ]
            self._zmp_array = np.array(self._zmp_list)
            self._zmp_of = hist
        return self._zmp_list

    def _sampled(self, x, last, reason, clear1, points1, moved) -> GuardVerdict:
        """Stages 2 and 3 on the step's samples: their kinematics in one batched call,
        the centre of mass and ZMP at every sample; pair distances only at the samples
        that can decide (up to one past the largest share whose ZMP keeps its margin, up
        to the first that fails), and there only where the bound from the step's ends
        (``clear0 - s * moved``, and ``clear1 - (1 - s) * moved`` when the end was
        measured: ``clear1`` None if not yet) does not already keep the margin."""
        cfg = self.config
        g = self.geometry
        s = self._fractions
        n = len(s)
        candidates = last + s[:, None] * (x - last)
        com_t, rl, pl = g.batch(candidates)
        com = (np.swapaxes(rl, -1, -2) @ (com_t - pl)[..., None])[..., 0]  # (K, 3) sole frame
        static = self.polygon.margin(com[:, :2])
        zmp = self._zmp_margin(com)
        good = np.flatnonzero(zmp >= cfg.zmp_margin).tolist()
        # With a largest good share G, the step is G unless a sample up to G fails, and
        # sample G + 1 only tells whether the cut was the ZMP's: later ones cannot matter.
        limit = n if not good or good[-1] >= n - 2 else good[-1] + 2
        tol = 1e-9
        ok_static = static >= min(cfg.com_margin, float(static[0])) - tol
        bad_static = np.flatnonzero(~ok_static[:limit])
        first_bad = int(bad_static[0]) if len(bad_static) else n
        clear0 = self._last[2]
        floor = np.minimum(cfg.collision_margin, clear0) - tol
        bad_clear = n
        if limit == n:
            if clear1 is None:
                clear1 = g.clearances()  # the geometry still holds the command
            if not np.all(clear1 >= floor):
                bad_clear = n - 1
        # Along the step a pair stays above max(clear0 - s m, clear1 - (1 - s) m), at
        # least (clear0 + clear1 - m) / 2 (or clear0 - m, the end not measured): only
        # pairs below the floor by that bound are bounded per sample, and measured where
        # the bound does not keep the floor.
        slack_floor = floor + _BOUND_SLACK
        if clear1 is None:
            near = np.flatnonzero(clear0 - moved < slack_floor)
        else:
            near = np.flatnonzero(clear0 + clear1 - moved < 2.0 * slack_floor)
        if len(near):
            m_near = moved[near]
            lower = clear0[near] - s[:, None] * m_near
            if clear1 is not None:
                lower = np.maximum(lower, clear1[near] - (1.0 - s[:, None]) * m_near)
            unsure = (lower < slack_floor[near]).tolist()
            f_list, near_list = floor[near].tolist(), near.tolist()
            for i in range(1, min(first_bad, bad_clear, n - 1, limit)):
                row = unsure[i]
                if any(
                    row[j] and g.batch_distance(i, p) < f_list[j] for j, p in enumerate(near_list)
                ):
                    bad_clear = i
                    break
        first_bad = min(first_bad, bad_clear)
        if first_bad >= limit:
            top = n - 1 if limit == n else limit - 1  # limit < n: the true top is at least this
        else:
            top = max(first_bad - 1, 0)
        if top < n - 1:
            reason = "balance_static" if not ok_static[top + 1] else "self_collision"
        good = [k for k in good if k <= top]
        if good:
            chosen = good[-1]
        else:
            # No share of the step keeps it: the step is at most halved (stopping outright
            # is the hardest deceleration of all), where the ZMP has the most room.
            floor_share = min(top, int(np.searchsorted(s, 0.5)))
            chosen = floor_share + int(np.argmax(zmp[floor_share : top + 1]))
        if chosen < top:
            reason = "balance_dynamic"
        if chosen == n - 1:
            out, clear, points = np.array(x), clear1, points1
        else:
            out = np.array(candidates[chosen])
            g.pose(out)
            clear, points = g.clearances(), g.points()
        # The hands carry no shape and no mass of their own: never slowed (a start posture
        # with a hand on its stop still enters the hand margin in one step).
        out[self._hands] = x[self._hands]
        return self._commit(
            out, reason, float(s[chosen]), com[chosen], static[chosen], zmp[chosen], clear, points
        )

    def _commit(self, x, reason, fraction, com, static, zmp, clear, points) -> GuardVerdict:
        out = np.array(x)
        out[self._slave] = out[self._master]
        self._undo = (self._history, self._last, self._last_points)
        self._history = np.concatenate((self._history[1:], com[None]))
        self._last = (com, float(static), clear)
        self._last_points = points
        v = GuardVerdict(out, reason, fraction, float(static), float(zmp), float(clear.min()))
        self.last_verdict = v
        return v

    def unsend(self) -> None:
        """Forget the last command (it was not sent): its centre of mass leaves the history."""
        if self._undo is not None:
            self._history, self._last, self._last_points = self._undo
            self._undo = None
