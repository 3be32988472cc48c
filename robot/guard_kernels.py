"""The balance and self-collision stage's per-command work, compiled: the same steps as
:class:`~nao_duet.robot.balance_guard.BodyGuard`'s Python methods (which stay the
reference), in numba's nopython mode calling MuJoCo's own C functions.

Per command the stage poses the robot several times and does a few hundred small
operations between MuJoCo calls (the Newton projection of the legs, the step's samples,
the ZMP, the clearance bounds); in Python that orchestration, not MuJoCo, was the cost.
Here it runs compiled on the same numbers: the kernels call ``mj_kinematics``,
``mj_comPos``, ``mj_jacSite``, ``mj_geomDistance`` and ``mju_chol*`` from the ``mujoco``
wheel's own ``libmujoco`` (by symbol, so numba can cache them), on the addresses of the
guard's ``MjModel``/``MjData`` and numpy views of their arrays. One difference from the
reference: a posture's clearances are 65 ``mj_geomDistance`` calls rather than one
``mj_collision`` (numba cannot read ``mjData.contact``); both run the same narrow-phase
functions and agree to 1e-16 m.

Importing this module imports numba (about 0.3 s), so only a guard imports it, when it is
built. The kernels' first call compiles them (about 25 s) into numba's cache beside this
file (``__pycache__``). Later processes load them from there: about 1 s for the first
guard, with numba's own setup. A guard calls both once on its start posture, so no
command waits for them. Lengths in m, angles in rad.
"""

from __future__ import annotations

import glob
import math
import os

import llvmlite.binding as llvm
import mujoco
import numba
import numpy as np
from numba import types

_LIBS = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
if not _LIBS:
    raise ImportError("the mujoco package has no libmujoco.so to compile the guard against")
llvm.load_library_permanently(_LIBS[0])

_P = types.uintp  # an mjModel*, mjData* or mjtNum* (as its address)
_kinematics = types.ExternalFunction("mj_kinematics", types.void(_P, _P))
_com_pos = types.ExternalFunction("mj_comPos", types.void(_P, _P))
_jac_site = types.ExternalFunction("mj_jacSite", types.void(_P, _P, _P, _P, types.intc))
_geom_distance = types.ExternalFunction(
    "mj_geomDistance", types.float64(_P, _P, types.intc, types.intc, types.float64, _P)
)
_chol_factor = types.ExternalFunction("mju_cholFactor", types.intc(_P, types.intc, types.float64))
_chol_solve = types.ExternalFunction("mju_cholSolve", types.void(_P, _P, _P, types.intc))
_mul_mat_t_vec = types.ExternalFunction(
    "mju_mulMatTVec", types.void(_P, _P, _P, types.intc, types.intc)
)

# Reasons, as BodyGuard names them (index 0: unchanged).
REASONS = (None, "feet", "balance_static", "balance_dynamic", "self_collision")
_FEET, _STATIC, _DYNAMIC, _COLLISION = 1, 2, 3, 4

# The arguments, as BodyGuard._compile packs them: ``ptr`` the four model and data
# addresses; ``views`` the single data's qpos, xipos, site_xmat, site_xpos, geom_xmat,
# geom_xpos; ``bviews`` the batch data's qpos, xipos, site_xmat, site_xpos, geom_xpos;
# ``consts`` the reference sole rotation and position, 0.5 L R_ref^T, the leg selection
# (nv, 11) and a (4, 3, nv) Jacobian buffer; ``geo`` the body weights, the polygon's
# edges (nx, ny, offset), the step's fractions, the shapes' bounding points, the pairs'
# shapes and the shapes' bounding radii; ``state`` the centre-of-mass history, the last
# command's centre of mass, clearances and shape points.
# Indices into the float constants ``cf``.
(
    CF_SOLE_TOL,
    CF_SOLE_ROT_TOL,
    CF_COM_MARGIN,
    CF_ZMP_MARGIN,
    CF_COLLISION_MARGIN,
    CF_ZMP_GAIN,
    CF_REPORT,
    CF_ROTATION_LENGTH,
    CF_DAMPING,
    CF_PATH_FACTOR,
    CF_BOUND_SLACK,
) = range(11)
# Indices into the int constants ``ci``.
CI_LEFT, CI_RIGHT, CI_MASTER, CI_SLAVE, CI_BASELINE, CI_NSITE, CI_NGEOM = range(7)
# Model addresses ``ptr``: the single model and data, then the batch's.
PTR_M, PTR_D, PTR_BM, PTR_BD = range(4)

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@numba.njit(**_JIT)
def _mul3(a, b, out, a_transposed, b_transposed):
    """``out = A @ B`` for 3 x 3 ``a`` and ``b``, each transposed first where asked
    (``out`` may be a block of a larger array; loops, not BLAS, at this size)."""
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                x = a[k, i] if a_transposed else a[i, k]
                y = b[j, k] if b_transposed else b[k, j]
                acc += x * y
            out[i, j] = acc


@numba.njit(**_JIT)
def _pose(ptr, qpos, qidx, q):
    for i in range(qidx.size):
        qpos[i] = q[qidx[i]]
    _kinematics(ptr[PTR_M], ptr[PTR_D])


@numba.njit(**_JIT)
def _sole_error(site_xmat, site_xpos, ci, cf, ref_rot, ref_pos, e, m, rl, d):
    """The posed model's relative-sole error into ``e`` (6,) (rotation x 0.05 m); leaves
    the left sole's rotation ``rl``, ``d = p_r - p_l`` and ``m`` (reference-to-actual
    relative rotation) for the Jacobian. As BodyGuard._sole_error."""
    left, right = ci[CI_LEFT], ci[CI_RIGHT]
    rr = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            rl[i, j] = site_xmat[left, 3 * i + j]
            rr[i, j] = site_xmat[right, 3 * i + j]
        d[i] = site_xpos[right, i] - site_xpos[left, i]
    rel = np.zeros((3, 3))
    _mul3(rl, rr, rel, True, False)
    _mul3(ref_rot, rel, m, True, False)
    for i in range(3):
        e[i] = rl[0, i] * d[0] + rl[1, i] * d[1] + rl[2, i] * d[2] - ref_pos[i]
    h = 0.5 * cf[CF_ROTATION_LENGTH]
    e[3] = h * (m[2, 1] - m[1, 2])
    e[4] = h * (m[0, 2] - m[2, 0])
    e[5] = h * (m[1, 0] - m[0, 1])


@numba.njit(**_JIT)
def _feet_ok(e, cf):
    p = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    r = math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5]) / cf[CF_ROTATION_LENGTH]
    return p <= cf[CF_SOLE_TOL] and r <= cf[CF_SOLE_ROT_TOL]


@numba.njit(**_JIT)
def _sole_jacobian(ptr, ci, jac4, select, half_ref_rot_t, m, rl, d, out):
    """``out`` (6, 11): the sole error's Jacobian over the leg angles at the posture the
    error was last computed on (as BodyGuard._sole_jacobian)."""
    _com_pos(ptr[PTR_M], ptr[PTR_D])
    _jac_site(ptr[PTR_M], ptr[PTR_D], jac4[0].ctypes.data, jac4[1].ctypes.data, ci[CI_LEFT])
    _jac_site(ptr[PTR_M], ptr[PTR_D], jac4[2].ctypes.data, jac4[3].ctypes.data, ci[CI_RIGHT])
    nv = jac4.shape[2]
    jac = jac4.reshape(12, nv)
    mix = np.zeros((6, 12))
    skew = np.zeros((3, 3))
    skew[0, 1], skew[0, 2], skew[1, 2] = -d[2], d[1], -d[0]
    skew[1, 0], skew[2, 0], skew[2, 1] = d[2], -d[1], d[0]
    for i in range(3):
        for j in range(3):
            mix[i, j] = -rl[j, i]
            mix[i, 6 + j] = rl[j, i]
    _mul3(rl, skew, mix[0:3, 3:6], True, False)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    tmp = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            tmp[i, j] = (tr if i == j else 0.0) - m[i, j]
    hr = np.zeros((3, 3))
    _mul3(half_ref_rot_t, rl, hr, False, True)
    _mul3(tmp, hr, mix[3:6, 9:12], False, False)
    mix[3:6, 3:6] = -mix[3:6, 9:12]
    js = np.dot(jac, select)  # (12, 11)
    out[:, :] = np.dot(mix, js)


@numba.njit(**_JIT)
def _project(ptr, views, ci, cf, qidx, legs, consts, q, steps, have_error, e, m, rl, d):
    """``q`` (in place) with its leg angles moved onto the reference sole placement:
    damped Newton steps (as BodyGuard._project_legs). ``have_error``: ``e`` (and the
    frames) are the error of ``q``, the model posed there."""
    qpos, site_xmat, site_xpos = views[0], views[2], views[3]
    ref_rot, ref_pos, half_ref_rot_t, select, jac4 = consts
    stop = 0.1 * cf[CF_SOLE_TOL]
    master, slave = ci[CI_MASTER], ci[CI_SLAVE]
    n = legs.size
    jac = np.zeros((6, n))
    gram = np.zeros((6, 6))
    sol = np.zeros(6)
    step = np.zeros(n)
    damp = cf[CF_DAMPING] ** 2
    for k in range(steps):
        if k or not have_error:
            _pose(ptr, qpos, qidx, q)
            _sole_error(site_xmat, site_xpos, ci, cf, ref_rot, ref_pos, e, m, rl, d)
        big = 0.0
        for i in range(6):
            big = max(big, abs(e[i]))
        if big < stop:
            break
        _sole_jacobian(ptr, ci, jac4, select, half_ref_rot_t, m, rl, d, jac)
        gram[:, :] = np.dot(jac, jac.T)
        for i in range(6):
            gram[i, i] += damp
        _chol_factor(gram.ctypes.data, 6, 0.0)
        ec = e.copy()
        _chol_solve(sol.ctypes.data, gram.ctypes.data, ec.ctypes.data, 6)
        _mul_mat_t_vec(step.ctypes.data, jac.ctypes.data, sol.ctypes.data, 6, n)
        for i in range(n):
            q[legs[i]] -= step[i]
        q[slave] = q[master]


@numba.njit(**_JIT)
def _prepare_legs(ptr, views, ci, cf, qidx, legs, consts, x, last, window):
    """Stage 1 from the first pose on (BodyGuard.prepare after its input handling): ``x``
    in place; returns whether the model is left posed at ``x`` with its soles kept."""
    qpos, site_xmat, site_xpos = views[0], views[2], views[3]
    ref_rot, ref_pos = consts[0], consts[1]
    e, m, rl, d = np.zeros(6), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3)
    master, slave = ci[CI_MASTER], ci[CI_SLAVE]
    _pose(ptr, qpos, qidx, x)
    posed = True
    _sole_error(site_xmat, site_xpos, ci, cf, ref_rot, ref_pos, e, m, rl, d)
    if not _feet_ok(e, cf):
        _project(ptr, views, ci, cf, qidx, legs, consts, x, 3, True, e, m, rl, d)
        posed = False
    n = legs.size
    share = np.inf
    delta = np.zeros(n)
    for i in range(n):
        delta[i] = x[legs[i]] - last[legs[i]]
        if abs(delta[i]) > window[i]:
            share = min(share, window[i] / abs(delta[i]))
    if share < np.inf:
        for i in range(n):
            x[legs[i]] = last[legs[i]] + share * delta[i]
        x[slave] = x[master]
        _project(ptr, views, ci, cf, qidx, legs, consts, x, 1, False, e, m, rl, d)
        for i in range(n):
            j = legs[i]
            x[j] = min(max(x[j], last[j] - window[i]), last[j] + window[i])
        posed = False
    x[slave] = x[master]
    return posed


@numba.njit(**_JIT)
def prepare(ptr, views, ci, cf, qidx, legs, consts, limits, request, last, dt):
    """Stage 1 (BodyGuard.prepare) on a finite-shaped request ``(26,)`` [rad], ``dt`` the
    tick's time [s] (0: no step). Returns the prepared request and the posture the model
    is left at with its soles kept (empty if none)."""
    leg_lower, leg_upper, leg_rate = limits
    master, slave = ci[CI_MASTER], ci[CI_SLAVE]
    x = request.copy()
    none = np.zeros(0)
    n = legs.size
    for i in range(n):
        if not np.isfinite(x[legs[i]]):  # a held leg joint: the whole legs hold
            for k in range(n):
                if np.isfinite(x[legs[k]]):
                    x[legs[k]] = last[legs[k]]
            return x, none
    held = ~np.isfinite(x)  # arms or head held: the limits hold them, FK needs numbers
    x[slave] = x[master]
    for i in range(n):
        j = legs[i]
        x[j] = min(max(x[j], leg_lower[i]), leg_upper[i])
    for i in range(x.size):
        if held[i]:
            x[i] = last[i]
    same = True
    for i in range(n):
        if x[legs[i]] != last[legs[i]]:
            same = False
            break
    cached = none
    if not same:
        window = leg_rate * dt
        if _prepare_legs(ptr, views, ci, cf, qidx, legs, consts, x, last, window):
            cached = x.copy()
    for i in range(x.size):
        if held[i]:
            x[i] = request[i]
    return x, cached


@numba.njit(**_JIT)
def _com_in_sole(xipos, weight, site_xmat, site_xpos, left, first, nbody, out):
    """The weighted link centres ``xipos[first:first + nbody]`` in the frame of the left
    sole (site row ``left``) into ``out`` (3,)."""
    c = np.zeros(3)
    for b in range(nbody):
        w = weight[b]
        for i in range(3):
            c[i] += w * xipos[first + b, i]
    for i in range(3):
        c[i] -= site_xpos[left, i]
    for i in range(3):
        r0, r1, r2 = site_xmat[left, i], site_xmat[left, 3 + i], site_xmat[left, 6 + i]
        out[i] = r0 * c[0] + r1 * c[1] + r2 * c[2]


@numba.njit(**_JIT)
def _margin(polygon, x, y):
    best = np.inf
    for k in range(polygon.shape[0]):
        best = min(best, polygon[k, 0] * x + polygon[k, 1] * y - polygon[k, 2])
    return best


@numba.njit(**_JIT)
def _zmp_margin(polygon, terms, gain, c):
    """The cart-table ZMP margin of centre of mass ``c`` over the history's ``terms``
    ``(2b, 3)`` (sign, kx, ky), as BodyGuard._zmp_margin_of."""
    scale = c[2] * gain
    best = np.inf
    for j in range(terms.shape[0]):
        sign, kx, ky = terms[j, 0], terms[j, 1], terms[j, 2]
        best = min(
            best,
            _margin(polygon, c[0] - scale * (sign * c[0] + kx), c[1] - scale * (sign * c[1] + ky)),
        )
    return best


@numba.njit(**_JIT)
def _points(geom_xmat, geom_xpos, local, out):
    for g in range(local.shape[0]):
        for i in range(3):
            for p in range(local.shape[2]):
                out[g, i, p] = (
                    geom_xmat[g, 3 * i] * local[g, 0, p]
                    + geom_xmat[g, 3 * i + 1] * local[g, 1, p]
                    + geom_xmat[g, 3 * i + 2] * local[g, 2, p]
                    + geom_xpos[g, i]
                )


@numba.njit(**_JIT)
def _distance(mp, dp, geom_xpos, rbound, pair, offset, report):
    """``mj_geomDistance`` of shapes ``pair`` (2,) of the copy whose shapes start at
    ``offset``, capped at ``report`` [m]; skipped (as ``mj_collision`` skips the pair)
    where their bounding spheres are farther apart than that."""
    a, b = pair[0], pair[1]
    g1, g2 = a + offset, b + offset
    dx = geom_xpos[g1, 0] - geom_xpos[g2, 0]
    dy = geom_xpos[g1, 1] - geom_xpos[g2, 1]
    dz = geom_xpos[g1, 2] - geom_xpos[g2, 2]
    if math.sqrt(dx * dx + dy * dy + dz * dz) - rbound[a] - rbound[b] > report + 1e-9:
        return report
    return _geom_distance(mp, dp, g1, g2, report, 0)


@numba.njit(**_JIT)
def _clearances(mp, dp, geom_xpos, rbound, pairs, offset, report, out):
    for p in range(pairs.shape[0]):
        out[p] = _distance(mp, dp, geom_xpos, rbound, pairs[p], offset, report)


@numba.njit(**_JIT)
def _shifted(history, com):
    """The centre-of-mass history with its oldest row dropped and ``com`` appended."""
    out = np.empty_like(history)
    out[:-1] = history[1:]
    out[-1] = com
    return out


@numba.njit(**_JIT)
def finish(
    ptr,
    views,
    bviews,
    ci,
    cf,
    qidx,
    legs,
    hands,
    consts,
    geo,
    state,
    static0,
    command,
    last,
    cached,
):
    """Stages 1 (the check), 2 and 3 (BodyGuard.finish and _sampled). ``cached``: the
    posture prepare left the model at with its soles kept (empty if none). Returns the
    command, reason code, kept share, centre of mass, static and ZMP margins,
    clearances and shape points of the result, the history with its centre of mass, the
    least clearance."""
    qpos, xipos, site_xmat, site_xpos, geom_xmat, geom_xpos = views
    ref_rot, ref_pos = consts[0], consts[1]
    weight, polygon, fractions, local, pairs, rbound = geo
    history, com0, clear0, last_points = state
    master, slave = ci[CI_MASTER], ci[CI_SLAVE]
    report = cf[CF_REPORT]
    n_legs = legs.size
    nq = qidx.size
    feet_ok = cached.size == command.size
    if feet_ok:
        for i in range(command.size):
            if cached[i] != command[i]:
                feet_ok = False
                break
    if not feet_ok:
        _pose(ptr, qpos, qidx, command)
        feet_ok = True
        for i in range(n_legs):
            if command[legs[i]] != last[legs[i]]:
                feet_ok = False
                break
        if not feet_ok:
            e, m, rl, d = np.zeros(6), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3)
            _sole_error(site_xmat, site_xpos, ci, cf, ref_rot, ref_pos, e, m, rl, d)
            feet_ok = _feet_ok(e, cf)
    reason = 0
    x = command.copy()
    if not feet_ok:
        for i in range(n_legs):
            x[legs[i]] = last[legs[i]]
        x[slave] = last[slave]
        _pose(ptr, qpos, qidx, x)
        reason = _FEET
    # ZMP history terms (BodyGuard._zmp_terms).
    b = ci[CI_BASELINE]
    terms = np.zeros((2 * b, 3))
    for j in range(2 * b):
        if j < b:
            terms[j, 0] = 1.0
            terms[j, 1] = history[j, 0] - 2.0 * history[b + j, 0]
            terms[j, 2] = history[j, 1] - 2.0 * history[b + j, 1]
        else:
            terms[j, 0] = -1.0
            terms[j, 1] = history[j, 0]
            terms[j, 2] = history[j, 1]
    gain = cf[CF_ZMP_GAIN]
    com1 = np.zeros(3)
    _com_in_sole(xipos, weight, site_xmat, site_xpos, ci[CI_LEFT], 0, weight.size, com1)
    static1 = _margin(polygon, com1[0], com1[1])
    zmp1 = _zmp_margin(polygon, terms, gain, com1)
    path = cf[CF_PATH_FACTOR]
    moved_com = path * math.hypot(com1[0] - com0[0], com1[1] - com0[1])
    n_geom = local.shape[0]
    points1 = np.empty_like(last_points)
    _points(geom_xmat, geom_xpos, local, points1)
    shape_moved = np.zeros(n_geom)
    for g in range(n_geom):
        best = 0.0
        for p in range(local.shape[2]):
            acc = 0.0
            for i in range(3):
                dd = points1[g, i, p] - last_points[g, i, p]
                acc += dd * dd
            best = max(best, acc)
        shape_moved[g] = math.sqrt(best)
    n_pairs = pairs.shape[0]
    moved = np.zeros(n_pairs)
    for p in range(n_pairs):
        moved[p] = path * (shape_moved[pairs[p, 0]] + shape_moved[pairs[p, 1]])
    clear1 = np.zeros(n_pairs)
    have_clear1 = False
    com_margin, zmp_margin = cf[CF_COM_MARGIN], cf[CF_ZMP_MARGIN]
    collision_margin = cf[CF_COLLISION_MARGIN]
    if not (static0 + static1 - moved_com < 2 * com_margin or zmp1 < zmp_margin):
        _clearances(ptr[PTR_M], ptr[PTR_D], geom_xpos, rbound, pairs, 0, report, clear1)
        have_clear1 = True
        low = np.inf
        for p in range(n_pairs):
            low = min(low, clear0[p] + clear1[p] - moved[p])
        if low >= 2 * collision_margin:
            x[slave] = x[master]
            hist = _shifted(history, com1)
            return x, reason, 1.0, com1, static1, zmp1, clear1, points1, hist, clear1.min()
    # ---- the step's samples (BodyGuard._sampled)
    s = fractions
    n = s.size
    bqpos, bxipos, bsite_xmat, bsite_xpos, bgeom_xpos = bviews
    nsite, ngeom = ci[CI_NSITE], ci[CI_NGEOM]
    nbody = weight.size - 1
    candidates = np.empty((n, command.size))
    for k in range(n):
        for i in range(command.size):
            candidates[k, i] = last[i] + s[k] * (x[i] - last[i])
        for i in range(nq):
            bqpos[k * nq + i] = candidates[k, qidx[i]]
    _kinematics(ptr[PTR_BM], ptr[PTR_BD])
    com = np.zeros((n, 3))
    static = np.zeros(n)
    zmp = np.zeros(n)
    w1 = weight[1:]
    last_good = -1
    for k in range(n):
        site, first = k * nsite + ci[CI_LEFT], 1 + k * nbody
        _com_in_sole(bxipos, w1, bsite_xmat, bsite_xpos, site, first, nbody, com[k])
        static[k] = _margin(polygon, com[k, 0], com[k, 1])
        zmp[k] = _zmp_margin(polygon, terms, gain, com[k])
        if zmp[k] >= zmp_margin:
            last_good = k
    limit = n if last_good < 0 or last_good >= n - 2 else last_good + 2
    tol = 1e-9
    static_floor = min(com_margin, static[0]) - tol
    first_bad = n
    for k in range(limit):
        if not static[k] >= static_floor:
            first_bad = k
            break
    floor = np.zeros(n_pairs)
    for p in range(n_pairs):
        floor[p] = min(collision_margin, clear0[p]) - tol
    bad_clear = n
    if limit == n:
        if not have_clear1:
            _clearances(ptr[PTR_M], ptr[PTR_D], geom_xpos, rbound, pairs, 0, report, clear1)
            have_clear1 = True
        for p in range(n_pairs):
            if not clear1[p] >= floor[p]:
                bad_clear = n - 1
                break
    slack = cf[CF_BOUND_SLACK]
    near = np.zeros(n_pairs, dtype=np.int64)
    n_near = 0
    for p in range(n_pairs):
        sf = floor[p] + slack
        if have_clear1:
            is_near = clear0[p] + clear1[p] - moved[p] < 2.0 * sf
        else:
            is_near = clear0[p] - moved[p] < sf
        if is_near:
            near[n_near] = p
            n_near += 1
    if n_near:
        stop = min(first_bad, bad_clear, n - 1, limit)
        done = False
        for k in range(1, stop):
            for j in range(n_near):
                p = near[j]
                sf = floor[p] + slack
                lower = clear0[p] - s[k] * moved[p]
                if have_clear1:
                    lower = max(lower, clear1[p] - (1.0 - s[k]) * moved[p])
                if lower < sf:
                    bm, bd = ptr[PTR_BM], ptr[PTR_BD]
                    dist = _distance(bm, bd, bgeom_xpos, rbound, pairs[p], k * ngeom, report)
                    if dist < floor[p]:
                        bad_clear = k
                        done = True
                        break
            if done:
                break
    first_bad = min(first_bad, bad_clear)
    if first_bad >= limit:
        top = n - 1 if limit == n else limit - 1
    else:
        top = max(first_bad - 1, 0)
    if top < n - 1:
        reason = _STATIC if not static[top + 1] >= static_floor else _COLLISION
    chosen = -1
    for k in range(top + 1):
        if zmp[k] >= zmp_margin:
            chosen = k
    if chosen < 0:
        floor_share = n
        for k in range(n):
            if s[k] >= 0.5:
                floor_share = k
                break
        floor_share = min(top, floor_share)
        chosen = floor_share
        for k in range(floor_share + 1, top + 1):
            if zmp[k] > zmp[chosen]:
                chosen = k
    if chosen < top:
        reason = _DYNAMIC
    if chosen == n - 1:
        out, clear, points = x, clear1, points1
    else:
        out = candidates[chosen].copy()
        _pose(ptr, qpos, qidx, out)
        clear = np.zeros(n_pairs)
        _clearances(ptr[PTR_M], ptr[PTR_D], geom_xpos, rbound, pairs, 0, report, clear)
        points = np.empty_like(last_points)
        _points(geom_xmat, geom_xpos, local, points)
    for h in hands:
        out[h] = x[h]
    out[slave] = out[master]
    c = com[chosen].copy()
    hist = _shifted(history, c)
    return out, reason, s[chosen], c, static[chosen], zmp[chosen], clear, points, hist, clear.min()
