"""The safety chain: the last gate every joint command passes before the wire.

:func:`apply_limits` is a pure function; :class:`SafetyFilter` wraps it with the little
state it needs (the last command sent, counters). Arrays are in :data:`JOINT_NAMES` order;
positions in rad (hands: opening fraction), velocities in rad/s (hands: 1/s), times in s.

The chain, in order (each change is reported as a :class:`Clamp`):

1. **Non-finite** (NaN, inf: also how a caller says "not commanded") -> hold the last
   command and count it (:attr:`ClampReason.NON_FINITE`).
2. **Hip coupling**: ``RHipYawPitch`` is the same motor as ``LHipYawPitch``; the left one
   wins. A finite right value that differs is a conflict (:attr:`ClampReason.HIP_COUPLING`).
3. **Position limits** with a margin from the hard stops (``margin`` rad, ``hand_margin``
   for the hands).
4. **Velocity**: the step from the last command is at most
   ``max_velocity * velocity_scale * min(elapsed, period)`` (real elapsed time, capped at
   one period, so a stall never lets a jump through); and, Northern Bites style, the
   command stays within ``measured_window`` such steps of the measured angle when that
   window can be reached (when it cannot, the command moves toward it by one step).
5. **Coupled limits** (HeadYaw->HeadPitch, AnklePitch->AnkleRoll): the independent joint
   is kept where the dependent can still reach its coupled range within its own step,
   then the dependent is clamped to the coupled range at the *final* independent value.
   The coupled range is narrowed by ``coupled_margin`` (at most a quarter of its width).
6. **Coupled motion**: the joints of a pair reach a new command each at its own speed, in
   any order, so the whole box spanned by the last and the new values of the pair must
   lie in the coupled range narrowed by half of ``coupled_margin``; else the
   independent's step is shortened (:attr:`ClampReason.COUPLED_MOTION`).

Steps 4 to 6 only ever narrow windows that contain a valid value, so the output is
always finite, inside the hard stops and within one velocity step of the last command,
and, once the last command was valid, inside the margins and the coupled ranges. A last
command outside them (the robot's start posture, which the filter starts from) is moved
toward them by one velocity step per tick: never a jump.
"""

from __future__ import annotations

import bisect
import enum
import math
from dataclasses import dataclass, field

import numpy as np
from nao_duet.robot.balance_guard import BodyGuard, GuardConfig
from nao_duet.robot.exceptions import RobotError
from nao_duet.robot.joints import NAO_V6, CoupledLimit, JointTable

# Candidates per coupled search: the step is small (< 0.1 rad), so 64 gives < 2 mrad.
_SEARCH_FRACTIONS = np.linspace(0.0, 1.0, 64)


class SafetyConfigError(RobotError, ValueError):
    """A safety setting out of its valid range."""


class SafetyInputError(RobotError, ValueError):
    """A request, measurement or time that the chain cannot interpret (wrong shape, type)."""


class ClampReason(enum.Enum):
    """Why the chain changed a requested value."""

    NON_FINITE = "non_finite"
    """The request was NaN or infinite: the last command was held."""
    HIP_COUPLING = "hip_coupling"
    """RHipYawPitch differed from LHipYawPitch (one motor; the left wins)."""
    POSITION_LIMIT = "position_limit"
    """Outside the joint's range minus the margin."""
    VELOCITY_COMMAND = "velocity_command"
    """A step larger than max velocity x elapsed time from the last command."""
    VELOCITY_MEASURED = "velocity_measured"
    """Too far from the measured angle."""
    COUPLED_LIMIT = "coupled_limit"
    """Outside the anti-collision range set by the other joint of a coupled pair."""
    COUPLED_MOTION = "coupled_motion"
    """A step whose motion (each joint at its own speed, in any order) would leave a
    coupled range between the last command and this one: the step was shortened."""
    FEET = "feet"
    """Legs that would move one sole relative to the other (standing): corrected or held
    (:mod:`nao_duet.robot.balance_guard`, as the four below)."""
    BALANCE_STATIC = "balance_static"
    """A step taking the centre of mass within the margin of the support polygon's edge."""
    BALANCE_DYNAMIC = "balance_dynamic"
    """A step whose zero-moment point estimate leaves the margin: slowed."""
    SELF_COLLISION = "self_collision"
    """A step bringing an arm within the margin of the body or the other arm."""


REASONS: tuple[ClampReason, ...] = tuple(ClampReason)
"""The reasons in a fixed order (columns of :attr:`SafetyFilter.clamp_counts`)."""


@dataclass(frozen=True)
class Clamp:
    """One change the chain made to one joint at one stage.

    Attributes:
        joint: NAOqi joint name.
        requested: the value before this stage [rad] (NaN/inf for non-finite requests).
        sent: the value after this stage [rad].
        reason: why it changed.
    """

    joint: str
    requested: float
    sent: float
    reason: ClampReason

    @property
    def amount(self) -> float:
        """``sent - requested`` [rad]; NaN when the request was not finite."""
        if not math.isfinite(self.requested):
            return math.nan
        return self.sent - self.requested


@dataclass(frozen=True)
class SafetyConfig:
    """Settings of the chain, validated once.

    Attributes:
        margin: distance kept from each hard stop [rad].
        hand_margin: the same for ``LHand``/``RHand`` [opening fraction].
        coupled_margin: distance kept from the coupled ranges' edges [rad] (at most a
            quarter of the range's width where it is narrow).
        velocity_scale: fraction of each joint's max velocity a command may use, in (0, 1].
        measured_window: half-width of the window around the measured angle, in velocity
            steps of one period (Northern Bites use 6: sensors lag by a few cycles).
    """

    margin: float = 0.02
    hand_margin: float = 0.01
    coupled_margin: float = 0.01
    velocity_scale: float = 0.9
    measured_window: float = 6.0

    def __post_init__(self) -> None:
        for name in ("margin", "hand_margin", "coupled_margin"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 <= value):
                raise SafetyConfigError(f"{name} must be a finite number >= 0, got {value!r}")
        if not (math.isfinite(self.velocity_scale) and 0 < self.velocity_scale <= 1):
            raise SafetyConfigError(f"velocity_scale must be in (0, 1], got {self.velocity_scale}")
        if not (math.isfinite(self.measured_window) and self.measured_window >= 1):
            raise SafetyConfigError(
                f"measured_window must be >= 1 velocity step, got {self.measured_window}"
            )


@dataclass(frozen=True)
class Limits:
    """A table's limits with a config's margins applied, computed once.

    Attributes:
        lower: lowest allowed command per joint [rad].
        upper: highest allowed command per joint [rad].
        max_velocity: per joint [rad/s].
    """

    table: JointTable
    config: SafetyConfig
    lower: np.ndarray = field(init=False)
    upper: np.ndarray = field(init=False)
    max_velocity: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        hands = np.array([j.name.endswith("Hand") for j in self.table.joints])
        margin = np.where(hands, self.config.hand_margin, self.config.margin)
        width = self.table.upper - self.table.lower
        if np.any(2 * margin >= width):
            bad = [n for n, m, w in zip(self.table.names, margin, width, strict=True) if 2 * m >= w]
            raise SafetyConfigError(f"margin leaves no range for {', '.join(bad)}")
        lower = self.table.lower + margin
        upper = self.table.upper - margin
        for arr in (lower, upper):
            arr.setflags(write=False)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        object.__setattr__(self, "max_velocity", self.table.max_velocity)

    def coupled_bounds(self, coupled: CoupledLimit, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Allowed range of ``coupled.dependent`` at independent angles ``x`` [rad]."""
        lo, hi = coupled.bounds(x)
        shrink = np.minimum(self.config.coupled_margin, (hi - lo) / 4)
        dep = self.table.index(coupled.dependent)
        lo = np.maximum(lo + shrink, self.lower[dep])
        hi = np.minimum(hi - shrink, self.upper[dep])
        return lo, hi


_LIMITS_CACHE: dict[tuple[int, SafetyConfig], Limits] = {}


def limits_for(config: SafetyConfig, table: JointTable = NAO_V6) -> Limits:
    """The :class:`Limits` of ``table`` under ``config`` (cached: both are frozen)."""
    key = (id(table), config)
    if key not in _LIMITS_CACHE:
        _LIMITS_CACHE[key] = Limits(table, config)
    return _LIMITS_CACHE[key]


@dataclass(frozen=True)
class SafetyResult:
    """The output of the chain.

    Attributes:
        command: the safe command in :data:`JOINT_NAMES` order [rad], read-only.
        clamps: every change, in chain order.
    """

    command: np.ndarray
    clamps: tuple[Clamp, ...]


def _as_vector(values: object, what: str, n: int) -> np.ndarray:
    try:
        arr = np.array(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SafetyInputError(f"{what}: expected {n} numbers, got {values!r:.80}") from exc
    if arr.shape != (n,):
        raise SafetyInputError(f"{what}: expected {n} values in JOINT_NAMES order, got {arr.shape}")
    return arr


def _report(
    clamps: list[Clamp],
    names: tuple[str, ...],
    before: np.ndarray,
    after: np.ndarray,
    reason: ClampReason,
) -> None:
    changed = np.flatnonzero(~(before == after))
    for i in changed:
        clamps.append(Clamp(names[i], float(before[i]), float(after[i]), reason))


def _coupled_feasible(
    limits: Limits,
    coupled: CoupledLimit,
    ind_window: tuple[float, float],
    dep_window: tuple[float, float],
    target: float,
    keep: float,
) -> float | None:
    """Independent angle in ``ind_window`` nearest ``target`` whose coupled range meets
    ``dep_window``; ``None`` if there is none among the candidates."""
    a, b = ind_window
    # Fast path (the usual case): the wanted value itself leaves the dependent a range.
    t = min(max(target, a), b)
    lo_t, hi_t = limits.coupled_bounds(coupled, np.array(t))
    if max(float(lo_t), dep_window[0]) <= min(float(hi_t), dep_window[1]) and lo_t <= hi_t:
        return t
    candidates = np.concatenate(
        (
            [target, keep],
            a + (b - a) * _SEARCH_FRACTIONS,
            coupled.breakpoints[(coupled.breakpoints > a) & (coupled.breakpoints < b)],
        )
    )
    candidates = np.clip(candidates, a, b)
    lo, hi = limits.coupled_bounds(coupled, candidates)
    ok = (np.maximum(lo, dep_window[0]) <= np.minimum(hi, dep_window[1])) & (lo <= hi)
    if not ok.any():
        return None
    feasible = candidates[ok]
    return float(feasible[np.argmin(np.abs(feasible - target))])


def apply_limits(
    request: np.ndarray,
    last_command: np.ndarray,
    elapsed: float,
    period: float,
    measured: np.ndarray | None = None,
    config: SafetyConfig = SafetyConfig(),  # noqa: B008 (frozen, so a shared default is safe)
    table: JointTable = NAO_V6,
    before_last: np.ndarray | None = None,
) -> SafetyResult:
    """Turn any request into a command that is safe to send one step after ``last_command``.

    Args:
        request: wanted angles in ``JOINT_NAMES`` order [rad]; NaN/inf = hold.
        last_command: the command sent last [rad] (valid by construction in the filter).
        elapsed: real time since ``last_command`` was sent [s]; capped at ``period``;
            NaN, inf or <= 0 allow no motion.
        period: the streamer's tick period [s].
        measured: measured angles [rad], NaN where unknown; ``None``: no measurement.
        config: margins and scales.
        table: the joint table.
        before_last: the command sent before ``last_command`` [rad], or None: step 6
            keeps the coupled pairs' motion from it in range too (a late message).

    Returns:
        The safe command and every clamp.

    Raises:
        SafetyInputError: arrays of the wrong shape or type, or a bad ``period``.
    """
    n = len(table.names)
    names = table.names
    limits = limits_for(config, table)
    request = _as_vector(request, "request", n)
    last = _as_vector(last_command, "last_command", n)
    if not np.all(np.isfinite(last)):
        raise SafetyInputError("last_command must be finite")
    if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
        raise SafetyInputError(f"period must be a finite time > 0 s, got {period!r}")
    master, slave = table.index(table.hip_master), table.index(table.hip_slave)
    clamps: list[Clamp] = []

    # The robot's hard stops bound even a start posture (a sensor may read past a stop).
    last = np.clip(last, table.lower, table.upper)
    last[slave] = last[master]

    # 1. non-finite -> hold
    finite = np.isfinite(request)
    x = np.where(finite, request, last)
    for i in np.flatnonzero(~finite):
        clamps.append(Clamp(names[i], float(request[i]), float(x[i]), ClampReason.NON_FINITE))

    # 2. hip coupling: one motor, the left command wins
    if x[slave] != x[master]:
        if finite[slave]:
            clamps.append(
                Clamp(names[slave], float(x[slave]), float(x[master]), ClampReason.HIP_COUPLING)
            )
        x[slave] = x[master]

    # 3. position limits with margin
    before = x
    x = np.clip(x, limits.lower, limits.upper)
    _report(clamps, names, before, x, ClampReason.POSITION_LIMIT)

    # 4. velocity: hard window around the last command, soft window around the measurement
    try:
        dt = float(elapsed)
    except (TypeError, ValueError) as exc:
        raise SafetyInputError(f"elapsed must be a time in s, got {elapsed!r}") from exc
    dt = min(dt, period) if math.isfinite(dt) and dt > 0 else 0.0
    step = limits.max_velocity * config.velocity_scale * dt
    reach_lo, reach_hi = last - step, last + step
    hard_lo = np.maximum(limits.lower, reach_lo)
    hard_hi = np.minimum(limits.upper, reach_hi)
    # A last command more than one step outside the margins (a start posture near a stop):
    # move toward the margins by one step, never jump.
    toward = np.clip(np.clip(last, limits.lower, limits.upper), reach_lo, reach_hi)
    outside = hard_lo > hard_hi
    hard_lo = np.where(outside, toward, hard_lo)
    hard_hi = np.where(outside, toward, hard_hi)
    soft_lo, soft_hi = hard_lo, hard_hi
    if measured is not None:
        m = _as_vector(measured, "measured", n)
        reach = limits.max_velocity * config.velocity_scale * period * config.measured_window
        known = np.isfinite(m)
        m_lo = np.where(known, m - reach, -np.inf)
        m_hi = np.where(known, m + reach, np.inf)
        lo, hi = np.maximum(hard_lo, m_lo), np.minimum(hard_hi, m_hi)
        # Out of reach: the point of the hard window nearest the measurement.
        nearest = np.clip(np.where(known, m, last), hard_lo, hard_hi)
        empty = lo > hi
        soft_lo = np.where(empty, nearest, lo)
        soft_hi = np.where(empty, nearest, hi)
    before = x
    x = np.clip(x, hard_lo, hard_hi)
    _report(clamps, names, before, x, ClampReason.VELOCITY_COMMAND)
    before = x
    x = np.clip(x, soft_lo, soft_hi)
    _report(clamps, names, before, x, ClampReason.VELOCITY_MEASURED)

    # 5. coupled limits, using the final independent value
    before = x.copy()
    for coupled in table.coupled:
        i, d = table.index(coupled.independent), table.index(coupled.dependent)
        ind, dep_window = None, None
        for lo_arr, hi_arr in ((soft_lo, soft_hi), (hard_lo, hard_hi)):
            dep_window = (float(lo_arr[d]), float(hi_arr[d]))
            ind = _coupled_feasible(
                limits, coupled, (float(lo_arr[i]), float(hi_arr[i])), dep_window, x[i], last[i]
            )
            if ind is not None:
                break
        if ind is None:
            # Only when the last command was outside the coupled range (a start posture):
            # the dependent moves toward the range by one step, never jumps.
            ind = float(x[i])
            dep_window = (float(hard_lo[d]), float(hard_hi[d]))
        c_lo, c_hi = limits.coupled_bounds(coupled, np.array(ind))
        x[i] = ind
        # In C and W when they meet, else the point of W nearest C.
        inside_range = min(max(float(x[d]), float(c_lo)), float(c_hi))
        x[d] = min(max(inside_range, dep_window[0]), dep_window[1])
    x[slave] = x[master]
    _report(clamps, names, before, x, ClampReason.COUPLED_LIMIT)

    # 6. coupled motion: the joints of a pair reach the new command each at its own speed
    before = x.copy()
    earlier = None
    if before_last is not None:
        earlier = _as_vector(before_last, "before_last", n)
        if not np.all(np.isfinite(earlier)):
            raise SafetyInputError("before_last must be finite")
    for coupled in table.coupled:
        i, d = table.index(coupled.independent), table.index(coupled.dependent)
        x[i], x[d] = _pair_box(limits, coupled).keep_motion_inside(
            (float(last[i]), float(last[d])),
            (float(x[i]), float(x[d])),
            ((float(soft_lo[i]), float(soft_hi[i])), (float(hard_lo[i]), float(hard_hi[i]))),
            ((float(soft_lo[d]), float(soft_hi[d])), (float(hard_lo[d]), float(hard_hi[d]))),
            None if earlier is None else (float(earlier[i]), float(earlier[d])),
        )
    _report(clamps, names, before, x, ClampReason.COUPLED_MOTION)

    x.setflags(write=False)
    return SafetyResult(x, tuple(clamps))


_BOX_TOLERANCE = 1e-9
"""Rounding allowed when a motion box touches its room's edge [rad]."""
_BISECTIONS = 14
"""Halvings of the independent's step when a box must be shortened (1/16384 of a step)."""


class _PairBox:
    """One coupled table for step 6's many one-point queries, in plain floats (numpy's
    per-call cost made a shortened step cost up to 2.7 ms).

    The box of a step must lie in the table narrowed by ``coupled_margin / 2`` (at most an
    eighth of its width): commands keep ``coupled_margin`` inside, so a pair moving along
    a sloped edge still advances, and the half left absorbs a command that arrives late,
    when the joints head for the next one from a point the box did not cover.
    """

    def __init__(self, limits: Limits, coupled: CoupledLimit) -> None:
        self.table_at = coupled.bounds_at  # the table's own range at one angle [rad]
        self.x = [float(v) for v in coupled.breakpoints]
        dep = limits.table.index(coupled.dependent)
        self.stop_lo, self.stop_hi = float(limits.table.lower[dep]), float(limits.table.upper[dep])
        self.margin_lo, self.margin_hi = float(limits.lower[dep]), float(limits.upper[dep])
        self.margin = float(limits.config.coupled_margin)

    def narrowed_at(self, x: float) -> tuple[float, float]:
        """:meth:`Limits.coupled_bounds` at one ``x``: where commands are kept."""
        lo, hi = self.table_at(x)
        shrink = min(self.margin, (hi - lo) / 4)
        return max(lo + shrink, self.margin_lo), min(hi - shrink, self.margin_hi)

    def _room_at(self, x: float) -> tuple[float, float]:
        lo, hi = self.table_at(x)
        allowance = min(self.margin / 2, (hi - lo) / 8)
        return max(lo + allowance, self.stop_lo), min(hi - allowance, self.stop_hi)

    def fits(self, xs: tuple[float, ...], ds: tuple[float, ...]) -> bool:
        """Whether the box spanned by the points ``(xs[k], ds[k])`` lies in the room."""
        a, b = min(xs), max(xs)
        lower, upper = self._room_at(a)
        lo_b, hi_b = self._room_at(b)
        lower, upper = max(lower, lo_b), min(upper, hi_b)
        xs = self.x
        for k in range(bisect.bisect_right(xs, a), bisect.bisect_left(xs, b)):
            lo_k, hi_k = self._room_at(xs[k])
            lower, upper = max(lower, lo_k), min(upper, hi_k)
        return lower - _BOX_TOLERANCE <= min(ds) and max(ds) <= upper + _BOX_TOLERANCE

    def _dependent_at(self, x: float, wanted: float, windows) -> float:
        """``wanted`` in the narrowed range at ``x`` and in the first velocity window that
        meets it; where none does, the point of the hard window nearest the range."""
        c_lo, c_hi = self.narrowed_at(x)
        for w_lo, w_hi in windows:
            if max(c_lo, w_lo) <= min(c_hi, w_hi):
                return min(max(wanted, c_lo, w_lo), c_hi, w_hi)
        w_lo, w_hi = windows[-1]
        return min(max(min(max(wanted, c_lo), c_hi), w_lo), w_hi)

    def keep_motion_inside(
        self, last, new, ind_windows, dep_windows, before=None
    ) -> tuple[float, float]:
        """``new`` (independent, dependent) [rad], with the independent's step shortened
        until the box spanned by ``last``, ``before`` and the answer lies in the room.

        Each joint moves to its new target monotonically at its own speed (the simulated
        NAO does, NAOqi's per-joint interpolation does), so the pair stays inside the box
        of ``last`` and ``new`` whatever the order; a check of the straight line would
        miss a dependent that arrives first. ``before`` (the command before ``last``)
        widens the box to where the joints may still be when ``new`` arrives right after
        a late ``last``. The shortened independent stays in its window around the measured
        angle where a fitting box allows it (else the hard window, as step 5); the
        dependent is then clamped as :meth:`_dependent_at` says. A last command outside
        the room (a start posture) is left to step 5.
        """
        (x0, d0), (x1, d1) = last, new
        if before is not None and not self.fits((before[0], x0), (before[1], d0)):
            before = None  # coming in from outside: the box of the last step alone
        xb, db = before if before is not None else last
        if self.fits((xb, x0, x1), (db, d0, d1)) or not self.fits((xb, x0), (db, d0)):
            return new
        soft_lo, soft_hi = ind_windows[0]
        nearest = min(max(x0, soft_lo), soft_hi)  # the soft window's point nearest x0
        floor = (nearest - x0) / (x1 - x0) if x1 != x0 else 0.0
        floor = min(max(floor, 0.0), 1.0)
        start = x0 + floor * (x1 - x0)
        candidate = (start, self._dependent_at(start, d1, dep_windows))
        if floor > 0 and not self.fits((xb, x0, candidate[0]), (db, d0, candidate[1])):
            floor = 0.0  # no fitting box in the soft window: the hard one, as step 5
            candidate = (x0, self._dependent_at(x0, d1, dep_windows))
        fitting = self.fits((xb, x0, candidate[0]), (db, d0, candidate[1]))
        best = candidate if fitting else (x0, d0)
        low, high = floor, 1.0
        for _ in range(_BISECTIONS):
            share = (low + high) / 2
            x = x0 + share * (x1 - x0)
            d = self._dependent_at(x, d1, dep_windows)
            if self.fits((xb, x0, x), (db, d0, d)):
                low, best = share, (x, d)
            else:
                high = share
        return best


_PAIR_BOXES: dict[tuple[int, int], _PairBox] = {}


def _pair_box(limits: Limits, coupled: CoupledLimit) -> _PairBox:
    key = (id(limits), id(coupled))
    box = _PAIR_BOXES.get(key)
    if box is None:
        box = _PAIR_BOXES[key] = _PairBox(limits, coupled)
    return box


def safe_start(
    measured: np.ndarray,
    config: SafetyConfig = SafetyConfig(),  # noqa: B008
    table: JointTable = NAO_V6,
) -> np.ndarray:
    """The filter's first "last command": the measured posture inside the hard stops [rad].

    Not projected into the margins or coupled ranges: a robot that starts outside them
    is brought in by the chain at the velocity limit, one step per tick, never by a jump.

    Raises:
        SafetyInputError: a measured angle is not finite (the start would be a guess).
    """
    n = len(table.names)
    m = _as_vector(measured, "measured", n)
    if not np.all(np.isfinite(m)):
        bad = [table.names[i] for i in np.flatnonzero(~np.isfinite(m))]
        raise SafetyInputError(f"cannot start: measured angles are not finite for {bad}")
    x = np.clip(m, table.lower, table.upper)
    x[table.index(table.hip_slave)] = x[table.index(table.hip_master)]
    x.setflags(write=False)
    return x


def project_into_limits(
    posture: np.ndarray,
    config: SafetyConfig = SafetyConfig(),  # noqa: B008
    table: JointTable = NAO_V6,
) -> np.ndarray:
    """``posture`` [rad] moved into the margins and coupled ranges (e.g. a safe posture).

    Raises:
        SafetyInputError: a value is not finite.
    """
    x = np.array(safe_start(posture, config, table))
    limits = limits_for(config, table)
    x = np.clip(x, limits.lower, limits.upper)
    for coupled in table.coupled:
        i, d = table.index(coupled.independent), table.index(coupled.dependent)
        lo, hi = limits.coupled_bounds(coupled, np.array(x[i]))
        x[d] = min(max(x[d], float(lo)), float(hi))
    x.setflags(write=False)
    return x


class SafetyFilter:
    """The chain with its state: the last command sent and the clamp counters.

    Args:
        initial_measured: the robot's measured posture [rad] at start.
        period: the streamer's tick period [s].
        config: margins and scales.
        table: the joint table.
        guard: the balance and self-collision stage's margins
            (:mod:`nao_duet.robot.balance_guard`), ``None``: no such stage.

    Attributes:
        last_command: the last command returned [rad], read-only.
        guard: the stage (``guard.active``: the robot started standing), or ``None``.
        clamp_counts: (joints x :data:`REASONS`) counts of clamps so far.
        calls: commands produced so far.
    """

    def __init__(
        self,
        initial_measured: np.ndarray,
        period: float,
        config: SafetyConfig = SafetyConfig(),  # noqa: B008
        table: JointTable = NAO_V6,
        guard: GuardConfig | None = None,
    ) -> None:
        if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
            raise SafetyConfigError(f"period must be a finite time > 0 s, got {period!r}")
        self.config = config
        self.table = table
        self.period = float(period)
        self.last_command = safe_start(initial_measured, config, table)
        self.guard: BodyGuard | None = None
        if guard is not None:
            limits = limits_for(config, table)
            self.guard = BodyGuard(
                self.last_command,
                self.period,
                limits.max_velocity * config.velocity_scale,
                limits.lower,
                limits.upper,
                guard,
                table,
            )
        self._before_last: np.ndarray | None = None  # the command sent before the last
        self._undo: tuple[np.ndarray, np.ndarray | None] | None = None
        self.clamp_counts = np.zeros((len(table.names), len(REASONS)), dtype=np.int64)
        self.calls = 0
        self._reason_column = {r: k for k, r in enumerate(REASONS)}

    def __call__(
        self, request: np.ndarray, elapsed: float, measured: np.ndarray | None = None
    ) -> SafetyResult:
        """Filter one request, sent ``elapsed`` s after the previous command."""
        guard = self.guard
        if guard is not None and guard.active:
            result = self._guarded(guard, request, elapsed, measured)
        else:
            result = self._limits(request, elapsed, measured)
        self._undo = (self.last_command, self._before_last)
        self._before_last = self.last_command
        self.last_command = result.command
        self.calls += 1
        for clamp in result.clamps:
            self.clamp_counts[self.table.index(clamp.joint), self._reason_column[clamp.reason]] += 1
        return result

    def _limits(self, request, elapsed, measured) -> SafetyResult:
        """:func:`apply_limits` against this chain's last two commands."""
        return apply_limits(
            request,
            self.last_command,
            elapsed,
            self.period,
            measured,
            self.config,
            self.table,
            self._before_last,
        )

    def _guarded(self, guard: BodyGuard, request, elapsed, measured) -> SafetyResult:
        """The limits between the balance and self-collision stage's two halves."""
        names = self.table.names
        clamps: list[Clamp] = []
        try:
            wanted = np.asarray(request, dtype=float)
        except (TypeError, ValueError):
            wanted = None  # apply_limits says what is wrong with it
        if wanted is not None and wanted.shape == (len(names),):
            prepared = guard.prepare(wanted, self.last_command, elapsed)
            same = (wanted == prepared) | (np.isnan(wanted) & np.isnan(prepared))
            for i in np.flatnonzero(~same):
                clamps.append(
                    Clamp(names[i], float(wanted[i]), float(prepared[i]), ClampReason.FEET)
                )
            request = prepared
        result = self._limits(request, elapsed, measured)
        verdict = guard.finish(result.command, self.last_command)
        if verdict.reason is None:
            command = result.command
        else:
            command = verdict.command
            command.setflags(write=False)
        after: list[Clamp] = []
        if verdict.reason is not None:
            _report(after, names, result.command, command, ClampReason(verdict.reason))
        return SafetyResult(command, tuple(clamps) + result.clamps + tuple(after))

    def unsend(self) -> None:
        """Forget the last command returned: it was not sent (the next one is clamped
        against the commands before it). Only the newest one can be taken back."""
        if self._undo is not None:
            self.last_command, self._before_last = self._undo
            self._undo = None
            if self.guard is not None:
                self.guard.unsend()

    def counts_by_joint(self) -> dict[str, dict[str, int]]:
        """Clamp counts as ``{joint: {reason: count}}``, only the non-zero ones."""
        out: dict[str, dict[str, int]] = {}
        for j, k in zip(*np.nonzero(self.clamp_counts), strict=True):
            out.setdefault(self.table.names[j], {})[REASONS[k].value] = int(self.clamp_counts[j, k])
        return out
