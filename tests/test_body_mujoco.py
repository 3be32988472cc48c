"""The balance stage's MuJoCo geometry (robot/body_mujoco.py) against the numpy reference
(robot/body.py) and against brute force, on seeded random postures."""

from __future__ import annotations

import numpy as np
import pytest
from nao_duet.robot.balance_guard import BodyGuard, GuardConfig, SoleKeeper
from nao_duet.robot.body import body_model, segment_distance
from nao_duet.robot.body_mujoco import MjBody
from nao_duet.robot.joints import NAO_V6
from nao_duet.robot.safety import SafetyConfig, limits_for

BODY = body_model()
REPORT = 0.06
STAND = np.array(NAO_V6.posture("StandInit"), dtype=float)
SLAVE, MASTER = NAO_V6.index(NAO_V6.hip_slave), NAO_V6.index(NAO_V6.hip_master)


def random_postures(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).uniform(NAO_V6.lower, NAO_V6.upper, (n, len(NAO_V6.names)))
    q[:, SLAVE] = q[:, MASTER]
    return q


@pytest.fixture(scope="module")
def geometry() -> MjBody:
    return MjBody(BODY, 12, REPORT)


def test_pose_matches_the_numpy_model(geometry):
    """Centre of mass, sole frames and every pair distance within the reporting distance
    agree with the numpy model to < 0.1 mm (in fact ~1e-15 m) on 300 random postures;
    pairs reported as far are far, overlaps overlap."""
    checked = 0
    for q in random_postures(300, 0):
        t = BODY.transforms(q[None])
        ref = BODY.clearances(t, BODY.capsule_segments(t))[0]
        geometry.pose(q)
        np.testing.assert_allclose(geometry.com(), BODY.com(t)[0], atol=1e-9)
        rl, pl, rr, pr = geometry.soles()
        for (rot, pos), link in zip(((rl, pl), (rr, pr)), BODY.sole_index, strict=True):
            np.testing.assert_allclose(rot, t[0, link, :3, :3], atol=1e-9)
            np.testing.assert_allclose(pos, t[0, link, :3, 3], atol=1e-9)
        got = geometry.clearances()
        near = (ref < REPORT - 1e-6) & (ref > 0)
        assert np.all(np.abs(got[near] - ref[near]) < 1e-4), BODY.pair_names[
            int(np.argmax(np.abs(got - ref) * near))
        ]
        # Overlaps overlap in both (the depth differs: numpy gives a capsule through a
        # box minus its radius, MuJoCo the penetration depth).
        assert np.all(got[ref <= 0] <= 1e-6)
        assert np.all(got[ref >= REPORT - 1e-6] >= REPORT - 1e-6)
        checked += int(np.sum(near))
    assert checked > 1000  # the comparison saw many near, non-overlapping pairs


def test_batch_matches_single_postures(geometry):
    q = random_postures(12, 1)
    com, rot, pos = geometry.batch(q)
    for k in range(12):
        geometry.pose(q[k])
        rl, pl, _, _ = geometry.soles()
        np.testing.assert_allclose(com[k], geometry.com(), atol=1e-12)
        np.testing.assert_allclose(rot[k], rl, atol=1e-12)
        np.testing.assert_allclose(pos[k], pl, atol=1e-12)
        clear = geometry.clearances()
        for p in range(len(BODY.pair_names)):
            assert geometry.batch_distance(k, p) == pytest.approx(min(clear[p], REPORT), abs=1e-9)


def test_pair_motion_bounds_the_change_of_clearance(geometry):
    """A pair's distance changes at most by how far its shapes' points moved (the bound
    that lets the stage skip samples along a step)."""
    for q0, q1 in zip(random_postures(200, 2), random_postures(200, 3), strict=True):
        q1 = q0 + 0.05 * (q1 - q0)  # a step's size
        geometry.pose(q0)
        c0, p0 = geometry.clearances(), geometry.points()
        geometry.pose(q1)
        c1, p1 = geometry.clearances(), geometry.points()
        both = (c0 < REPORT - 1e-6) & (c1 < REPORT - 1e-6) & (c0 > 0) & (c1 > 0)
        moved = geometry.pair_motion(p1, p0)
        assert np.all(np.abs(c1 - c0)[both] <= moved[both] + 1e-9)


def test_segment_distance_to_a_point_listed_second():
    """A zero-length second segment (a sphere) is measured from the first segment's
    closest point, not its start (this measured the arms against the head too far)."""
    rng = np.random.default_rng(4)
    p1, q1, c = rng.normal(size=(3, 500, 3))
    dense = p1[:, None] + np.linspace(0, 1, 2001)[None, :, None] * (q1 - p1)[:, None]
    brute = np.sqrt(((dense - c[:, None]) ** 2).sum(-1)).min(axis=1)
    np.testing.assert_allclose(segment_distance(p1, q1, c, c), brute, atol=1e-3)
    np.testing.assert_allclose(segment_distance(c, c, p1, q1), brute, atol=1e-3)


def test_analytic_sole_jacobian_matches_finite_differences():
    """The stage's relative-sole Jacobian (MuJoCo's site Jacobians) against central
    differences of the numpy keeper's error, on leg postures around StandInit."""
    limits = limits_for(SafetyConfig())
    guard = BodyGuard(STAND, 0.012, limits.max_velocity, limits.lower, limits.upper, GuardConfig())
    keeper = SoleKeeper(STAND, BODY)
    legs = guard._legs
    rng = np.random.default_rng(5)
    h = 1e-6
    for _ in range(20):
        q = STAND.copy()
        q[legs] += rng.uniform(-0.3, 0.3, len(legs))
        q[SLAVE] = q[MASTER]
        guard.geometry.pose(q)
        np.testing.assert_allclose(guard._sole_error(), keeper.error(q[None])[0], atol=1e-12)
        analytic = guard._sole_jacobian()
        probes = np.repeat(q[None], 2 * len(legs), axis=0)
        for i, j in enumerate(legs):
            probes[2 * i, j] += h
            probes[2 * i + 1, j] -= h
        probes[:, SLAVE] = probes[:, MASTER]
        err = keeper.error(probes).reshape(len(legs), 2, 6)
        numeric = ((err[:, 0] - err[:, 1]) / (2 * h)).T
        np.testing.assert_allclose(analytic, numeric, atol=1e-6)


def test_projection_keeps_the_soles():
    """Legs moved off the stance are brought back within a tenth of the tolerance."""
    limits = limits_for(SafetyConfig())
    config = GuardConfig()
    guard = BodyGuard(STAND, 0.012, limits.max_velocity, limits.lower, limits.upper, config)
    keeper = SoleKeeper(STAND, BODY)
    rng = np.random.default_rng(6)
    for _ in range(30):
        q = STAND.copy()
        q[guard._legs] += rng.uniform(-0.1, 0.1, len(guard._legs))
        q[SLAVE] = q[MASTER]
        out = guard._project_legs(q, 6)
        p, r = SoleKeeper.sizes(keeper.error(out[None])[0])
        assert p < 0.1 * config.sole_tolerance and r < config.sole_rotation_tolerance
        others = np.setdiff1d(np.arange(len(q)), [*guard._legs, SLAVE])
        np.testing.assert_array_equal(out[others], q[others])
        assert out[SLAVE] == out[MASTER]
