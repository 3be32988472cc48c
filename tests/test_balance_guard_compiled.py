"""The balance and self-collision stage's compiled kernels (robot/guard_kernels.py) against
its Python methods, the reference: on the same streams of requests (random targets,
NaN joints, leg motion that would move a sole, arms swung into the body, too-fast moves),
both give the same commands, reasons and margins, tick by tick.

The two paths share only MuJoCo's C functions and the model: the reference measures a
posture's clearances with ``mj_collision``, the kernels with ``mj_geomDistance`` per pair
(same narrow phase, rounding apart), and all the orchestration is written twice.
"""

from __future__ import annotations

import numpy as np
import pytest
from nao_duet.robot.balance_guard import BodyGuard, GuardConfig
from nao_duet.robot.joints import NAO_V6
from nao_duet.robot.safety import SafetyConfig, SafetyFilter, limits_for

PERIOD = NAO_V6.cycle_time
STAND = np.array(NAO_V6.posture("StandInit"), dtype=float)
LIMITS = limits_for(SafetyConfig())
N = len(STAND)
ARMS = [NAO_V6.index(n) for n in NAO_V6.expand(["LArm", "RArm"])]


def _pair(config: GuardConfig = GuardConfig()) -> tuple[SafetyFilter, SafetyFilter]:  # noqa: B008
    """Two chains on the same start, one with the compiled stage, one with the reference."""
    fast = SafetyFilter(STAND, PERIOD, guard=config)
    slow = SafetyFilter(STAND, PERIOD, guard=config)
    slow.guard = BodyGuard(
        slow.last_command,
        PERIOD,
        LIMITS.max_velocity * SafetyConfig().velocity_scale,
        LIMITS.lower,
        LIMITS.upper,
        config,
        compiled=False,
    )
    assert fast.guard.compiled and not slow.guard.compiled
    return fast, slow


def _requests(kind: str, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out, target = [], STAND
    for k in range(n):
        if kind == "random":
            if k % 7 == 0:
                target = rng.uniform(NAO_V6.lower, NAO_V6.upper)
                target[rng.random(N) < 0.1] = np.nan
            out.append(target.copy())
        elif kind == "legs":
            out.append(STAND + 0.25 * np.sin(k * 0.05 + rng.uniform(0, 6, N)))
        elif kind == "near":  # a hand into the thigh, a lean toward the heels and back
            swing = 0.5 + 0.5 * np.sin(k * rng.uniform(0.01, 0.08))
            r = STAND.copy()
            r[NAO_V6.index("LShoulderPitch")] = 1.4 + 0.35 * swing
            r[NAO_V6.index("LShoulderRoll")] = 0.3 - 0.55 * swing
            r[NAO_V6.index("LElbowRoll")] = -1.0 + 0.95 * swing
            for side in "LR":
                r[NAO_V6.index(f"{side}AnklePitch")] += 0.4 * swing
                r[NAO_V6.index(f"{side}HipPitch")] += 0.3 * swing
            out.append(r)
        else:  # arms: random arm targets near and into the body, legs still
            if k % 5 == 0:
                target = STAND.copy()
                target[ARMS] = rng.uniform(NAO_V6.lower[ARMS], NAO_V6.upper[ARMS])
            out.append(target.copy())
    return out


# Other margins too: without the ZMP's, the static and self-collision cuts decide.
LOOSE = GuardConfig(zmp_margin=0.0, com_margin=0.03, fractions=5, zmp_baseline=2)
CASES = [
    ("random", 0, GuardConfig()),
    ("random", 1, GuardConfig()),
    ("legs", 2, GuardConfig()),
    ("arms", 3, GuardConfig()),
    ("near", 4, GuardConfig()),
    ("near", 5, LOOSE),
    ("random", 6, LOOSE),
]


@pytest.mark.parametrize(("kind", "seed", "config"), CASES)
def test_compiled_stage_decides_as_the_reference(kind: str, seed: int, config) -> None:
    fast, slow = _pair(config)
    reasons: dict[str | None, int] = {}
    for request in _requests(kind, 1500, seed):
        a, b = fast(request, PERIOD), slow(request, PERIOD)
        va, vb = fast.guard.last_verdict, slow.guard.last_verdict
        assert va.reason == vb.reason
        np.testing.assert_allclose(a.command, b.command, rtol=0, atol=1e-9)
        assert [(c.joint, c.reason) for c in a.clamps] == [(c.joint, c.reason) for c in b.clamps]
        assert va.fraction == vb.fraction
        for name in ("com_margin", "zmp_margin", "clearance"):
            assert abs(getattr(va, name) - getattr(vb, name)) < 1e-9, name
        reasons[va.reason] = reasons.get(va.reason, 0) + 1
    # The streams reach the stage's branches (not all one verdict).
    assert len(reasons) >= 2, reasons
    assert (fast.clamp_counts == slow.clamp_counts).all()


def test_compiled_stage_undoes_and_holds_as_the_reference() -> None:
    """``unsend`` and a held (non-finite) leg joint on both paths."""
    fast, slow = _pair()
    rng = np.random.default_rng(5)
    for k in range(400):
        request = STAND + rng.normal(0, 0.3, N)
        if k % 3 == 0:
            request[NAO_V6.index("LKneePitch")] = np.nan
        a, b = fast(request, PERIOD), slow(request, PERIOD)
        np.testing.assert_allclose(a.command, b.command, rtol=0, atol=1e-9)
        if k % 4 == 0:
            fast.unsend()
            slow.unsend()
            np.testing.assert_allclose(fast.last_command, slow.last_command, rtol=0, atol=1e-12)


def test_the_kernels_are_ready_when_the_guard_is_built() -> None:
    """Building a guard compiles (or loads) both kernels for the types the commands bring,
    so no command compiles one: read-only commands, NaN joints, leg motion, arms into the
    body and an unsent command leave each kernel with the one signature it had."""
    from nao_duet.robot import guard_kernels

    chain = SafetyFilter(STAND, PERIOD, guard=GuardConfig())
    kernels = (guard_kernels.prepare, guard_kernels.finish)
    before = [list(k.signatures) for k in kernels]
    assert all(len(s) == 1 for s in before), before
    for kind in ("random", "legs", "near"):
        for request in _requests(kind, 60, 7):
            request.setflags(write=False)
            chain(request, PERIOD)
        chain.unsend()
    assert [list(k.signatures) for k in kernels] == before


def test_a_broken_compiler_leaves_the_python_stage_in_charge(monkeypatch, caplog):
    # numba missing, its cache unreadable, LLVM failing: the chain must still guard.
    import sys

    import nao_duet.robot

    monkeypatch.setitem(sys.modules, "nao_duet.robot.guard_kernels", None)  # import fails
    monkeypatch.delattr(nao_duet.robot, "guard_kernels", raising=False)
    chain = SafetyFilter(STAND, PERIOD, guard=GuardConfig())
    assert chain.guard.active and not chain.guard.compiled
    assert "running the Python stage" in caplog.text
    request = STAND.copy()
    request[NAO_V6.index("LShoulderPitch")] = -1.2  # a fast arm raise: the stage slows it
    reasons = set()
    for _ in range(60):
        chain(request, PERIOD)
        reasons.add(chain.guard.last_verdict.reason)
    assert "balance_dynamic" in reasons, reasons
