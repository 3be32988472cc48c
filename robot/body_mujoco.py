"""NAO's body for the safety chain, computed by MuJoCo: kinematics, centre of mass, soles,
sole Jacobians and self-distances of one posture, or kinematics of several at once.

The balance and self-collision stage (:mod:`nao_duet.robot.balance_guard`) runs on every
tick, so its geometry runs in MuJoCo's C code rather than in many small numpy calls: a
kinematic-only model (:func:`~nao_duet.robot.mock.physics_model.build_kinematic_mjcf`:
the physics NAO's links, masses, sole sites and collision shapes, one source, with the
torso fixed and no floor) per posture gives ``mj_kinematics`` (link, site and shape
frames), the mass-weighted link centres (the centre of mass), ``mj_jacSite`` (analytic
sole Jacobians) and ``mj_collision`` over the checked shape pairs, which reports each
pair closer than a reporting distance with its surface distance (``contact.dist``).
A second model holds several copies of the robot, so the samples of a step take one
``mj_kinematics`` call; single pairs of one copy are measured by ``mj_geomDistance``.

The stage's compiled kernels (:mod:`nao_duet.robot.guard_kernels`) call the same MuJoCo
functions on this class's models, data and index arrays.

The numpy :class:`~nao_duet.robot.body.BodyModel` stays the reference (and the
retargeter's batched model); the tests check both agree. Lengths in m, angles in rad, the
torso frame as the URDF's; ``RHipYawPitch`` follows ``LHipYawPitch`` (one motor).
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np
from nao_duet.robot.body import KINEMATICS_FILE, SOLES, BodyModel, BodyModelError
from nao_duet.robot.joints import NAO_V6, JointTable
from nao_duet.robot.mock.physics_model import build_kinematic_mjcf

_PAD = 8  # points per shape in the motion bound (a box's corners; capsule ends repeated)


@functools.lru_cache(maxsize=8)
def _model(pairs: tuple[tuple[str, str], ...], report: float, copies: int) -> mujoco.MjModel:
    """The compiled kinematic model (read-only, shared by every guard)."""
    return mujoco.MjModel.from_xml_string(
        build_kinematic_mjcf(pairs, report, copies, NAO_V6, KINEMATICS_FILE)
    )


class MjBody:
    """One posture's geometry (:meth:`pose` then the queries) and a batch's kinematics.

    Args:
        body: the numpy body model whose pairs (:attr:`BodyModel.pair_names`, in that
            order) are checked.
        copies: how many postures :meth:`batch` takes at once.
        report: pairs farther apart than this read as this distance [m].
        table: the joint table whose order the joint vectors use.

    Raises:
        BodyModelError: the model does not match the table or has no sole sites.
    """

    def __init__(
        self, body: BodyModel, copies: int, report: float, table: JointTable = NAO_V6
    ) -> None:
        if table is not NAO_V6:
            raise BodyModelError("the MuJoCo body is built for the NAO V6 joint table only")
        self.report = float(report)
        self.copies = int(copies)
        self.model = _model(tuple(body.pair_names), self.report, 1)
        self.data = mujoco.MjData(self.model)
        self.batch_model = _model(tuple(body.pair_names), self.report, self.copies)
        self.batch_data = mujoco.MjData(self.batch_model)
        m = self.model
        if m.nq != m.nv or m.njnt != m.nq:
            raise BodyModelError("the kinematic model must have hinges only")
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)]
        self._qidx = np.array(
            [table.index(table.hip_master if n == table.hip_slave else n) for n in names]
        )
        self.nq = m.nq
        self._weight = m.body_mass / m.body_mass.sum()  # world body 0 has no mass
        self._nbody = m.nbody - 1  # per copy, the world body left out
        self._sites = [m.site(s).id for s in SOLES]
        self._qpos = self.data.qpos
        xm, xp = self.data.site_xmat, self.data.site_xpos
        left, right = self._sites
        self._sole_views = (xm[left].reshape(3, 3), xp[left], xm[right].reshape(3, 3), xp[right])
        bd = self.batch_data
        self._batch_xmat = bd.site_xmat.reshape(self.copies, m.nsite, 9)[:, left].reshape(-1, 3, 3)
        self._batch_xpos = bd.site_xpos.reshape(self.copies, m.nsite, 3)[:, left]
        self._batch_qpos = bd.qpos
        gid = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g): g for g in range(m.ngeom)}
        self._pair_geoms = np.array([(gid[a], gid[b]) for a, b in body.pair_names])
        self._pair_of = np.full((m.ngeom, m.ngeom), len(body.pair_names))  # last: none
        for p, (a, b) in enumerate(self._pair_geoms):
            self._pair_of[a, b] = self._pair_of[b, a] = p
        self._n_pairs = len(body.pair_names)
        self._incidence = np.zeros((self._n_pairs, m.ngeom))  # pair -> its two shapes
        self._incidence[np.arange(self._n_pairs), self._pair_geoms[:, 0]] = 1.0
        self._incidence[np.arange(self._n_pairs), self._pair_geoms[:, 1]] += 1.0
        # Points bounding each shape's motion, in its geom frame (G, 3, 8): capsule ends
        # on the geom's z axis, box corners, a sphere's centre.
        local = np.zeros((m.ngeom, 3, _PAD))
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        for g in range(m.ngeom):
            size = m.geom_size[g]
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                local[g] = (signs * size).T
            elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
                local[g, 2] = np.where(np.arange(_PAD) % 2 == 0, -size[1], size[1])
        self._local_points = local
        # Jacobian columns: the 11 leg angles (RHipYawPitch's column adds to its master's).
        self._dof_of = {n: int(m.jnt_dofadr[j]) for j, n in enumerate(names)}
        self._jac = np.zeros((4, 3, m.nv))  # left p, left r, right p, right r

    # ------------------------------------------------------------------ one posture

    def pose(self, q: np.ndarray) -> None:
        """Place the model at finite joint vector ``q`` ``(26,)`` [rad] (table order)."""
        np.take(q, self._qidx, out=self._qpos)
        mujoco.mj_kinematics(self.model, self.data)

    def com(self) -> np.ndarray:
        """Whole-body centre of mass ``(3,)`` [m] in the torso frame."""
        return self._weight @ self.data.xipos

    def soles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Left sole rotation ``(3, 3)`` and position [m], then the right one's (views of
        the posed model: the next :meth:`pose` changes them)."""
        return self._sole_views

    def clearances(self) -> np.ndarray:
        """Surface distance [m] of every checked pair ``(P,)`` (negative: penetration
        depth); pairs farther apart than :attr:`report` read as it."""
        mujoco.mj_collision(self.model, self.data)
        clear = [self.report] * (self._n_pairs + 1)
        if self.data.ncon:
            contact = self.data.contact
            g = contact.geom
            for p, dist in zip(
                self._pair_of[g[:, 0], g[:, 1]].tolist(), contact.dist.tolist(), strict=True
            ):
                if dist < clear[p]:
                    clear[p] = dist
        return np.array(clear[:-1])

    def points(self) -> np.ndarray:
        """Points ``(G, 3, 8)`` [m] in the torso frame whose motion bounds each shape's."""
        out = np.matmul(self.data.geom_xmat.reshape(-1, 3, 3), self._local_points)
        out += self.data.geom_xpos[:, :, None]
        return out

    def pair_motion(self, points: np.ndarray, last: np.ndarray) -> np.ndarray:
        """Per pair, how far its two shapes' points moved from ``last`` [m]."""
        d = points - last
        d *= d
        return self._incidence @ np.sqrt(d.sum(axis=1).max(axis=1))

    def leg_selection(self, legs: tuple[str, ...], slave: str, master: str) -> np.ndarray:
        """``(nv, len(legs))`` matrix taking Jacobian columns to the leg angles."""
        sel = np.zeros((self.model.nv, len(legs)))
        for i, name in enumerate(legs):
            sel[self._dof_of[name], i] = 1.0
        sel[self._dof_of[slave], legs.index(master)] = 1.0
        return sel

    def sole_jacobians(self) -> np.ndarray:
        """World-frame Jacobians ``(12, nv)`` of the posed soles: rows 0-2 the left
        sole's position [m/rad], 3-5 its rotation [rad/rad], 6-11 the right one's (a
        buffer, overwritten by the next call)."""
        m, d = self.model, self.data
        mujoco.mj_comPos(m, d)
        jac = self._jac
        mujoco.mj_jacSite(m, d, jac[0], jac[1], self._sites[0])
        mujoco.mj_jacSite(m, d, jac[2], jac[3], self._sites[1])
        return jac.reshape(12, -1)

    # ----------------------------------------------------------------------- batch

    def batch(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centres of mass ``(K, 3)`` [m], left sole rotations ``(K, 3, 3)`` and positions
        ``(K, 3)`` [m] of ``K <= copies`` finite postures ``(K, 26)`` [rad]; copy ``k``
        stays posed at ``q[k]`` for :meth:`batch_distance`."""
        k = len(q)
        d = self.batch_data
        self._batch_qpos[: k * self.nq] = q[:, self._qidx].ravel()
        mujoco.mj_kinematics(self.batch_model, d)
        xipos = d.xipos[1 : 1 + k * self._nbody].reshape(k, self._nbody, 3)
        com = self._weight[1:] @ xipos
        return com, self._batch_xmat[:k], self._batch_xpos[:k]

    def batch_distance(self, copy: int, pair: int) -> float:
        """Surface distance [m] of ``pair`` in batch copy ``copy`` (capped at :attr:`report`)."""
        g1, g2 = self._pair_geoms[pair] + copy * self.model.ngeom
        return mujoco.mj_geomDistance(
            self.batch_model, self.batch_data, int(g1), int(g2), self.report, None
        )
