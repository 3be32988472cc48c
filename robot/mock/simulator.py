"""A transport-free simulated NAO V6 that answers NAOqi's ALMotion, ALMemory, ALRobotPosture.

``SimulatedNao(cycle=0.012, table=NAO_V6, clock=time.monotonic)`` simulates the 26
``"Body"`` names (25 motors: RHipYawPitch always equals LHipYawPitch). Reach it either as
``sim.call("ALMotion.setAngles", [names, angles, fraction])`` or through the per-service
objects ``sim.services["ALMotion"].setAngles(names, angles, fraction)``: plain Python
methods with NAOqi's names and positional arguments returning plain values, so they can be
registered as ``qi`` services. Both paths log and check the call the same way.

Motion (one step per :meth:`SimulatedNao.tick`, on its own thread after :meth:`start`;
the actuator commands below are handed each cycle to the simulator's body,
:mod:`nao_duet.robot.mock.body`: by default kinematic, as described here, or the MuJoCo
NAO of :mod:`nao_duet.robot.mock.physics`, whose servos follow them):

- ``setAngles``/``changeAngles``/``angleInterpolationWithSpeed`` move each joint toward its
  target no faster than max_velocity × fractionMaxSpeed [rad/s];
- ``angleInterpolation`` follows the requested keyframes at the requested times
  (linearly between keyframes; NAOqi uses smooth curves through the same keyframes);
- no joint ever moves faster than its max velocity; a joint at stiffness 0 does not move;
- targets outside the limits (joint range, the head yaw→pitch and ankle pitch→roll tables,
  linear between breakpoints) are clamped, as NAOqi would;
- ``wakeUp``: stiffness 1 and StandInit; ``rest``: the low "Stand" posture, then stiffness
  0 (NAO's own rest posture, Crouch, has no joint values in the reference); a robot
  already crouched (``CROUCH_KNEE_FRACTION``) rests where it is. A joint that was limp
  before a ``rest`` does not move, and keeps the rest posture (or, crouched, its own last
  target) as its target: it goes there once stiff again, as any limp joint does.

Blocking NAOqi calls (``angleInterpolation*``, ``goToPosture``, ``wakeUp``, ``rest``,
``stiffnessInterpolation``) wait for the motion when the simulator's own thread runs;
in manual-tick mode (tests drive :meth:`tick` with a fake clock) they return at once.

The independent record. Every received call is logged with its arrival time [s, on
``clock``] before it is executed (``MockRobot.getCommandLog``; with ``record=`` also
appended to disk, see :mod:`nao_duet.robot.mock.record`), except ``MockRobot.getCommandLog`` /
``getViolations`` / ``getLogInfo`` (reading the record does not change it). Every
received command is checked, and each violation is recorded (``MockRobot.getViolations``)
with the joint, value and bound. Violation kinds:

- ``"position"``: target outside the joint's range (clamped);
- ``"coupled_position"``: outside a coupled table at the commanded (or current target)
  value of the independent joint (clamped);
- ``"coupled_motion"``: the simulated joints of a coupled pair left their table between
  commands (each joint moves toward its own target at its own speed), recorded once per
  excursion;
- ``"hip_conflict"``: LHipYawPitch and RHipYawPitch commanded to different values (L wins);
- ``"velocity"``: for ``setAngles``/``changeAngles``, |Δtarget| > max_velocity ×
  (Δt_arrival + slack) between consecutive received targets of a joint (Δt_arrival
  between their arrivals [s]). The slack is ``velocity_tolerance`` at most and is a
  budget, not a grant per message: a step spends what it takes beyond Δt_arrival and
  slower steps earn it back, so no run of targets, however many and however small,
  travels more than max_velocity × (its time span + ``velocity_tolerance``); for
  ``angleInterpolation``, a keyframe
  segment faster than max_velocity. Motions the robot times itself (postures,
  ``angleInterpolationWithSpeed``, ``wakeUp``) restart a joint's reference;
- ``"non_finite"`` (NaN/inf) and ``"unknown_name"``: the call is refused with an error;
- ``"speed_fraction"`` (outside (0, 1]) and ``"stiffness"`` (outside [0, 1]);
- ``"power_cut_standing"``: ``setStiffnesses``, ``stiffnessInterpolation`` or ``rest``
  takes a leg joint below ``STANDING_MIN_STIFFNESS`` while the robot stands (not fallen,
  knees short of a crouch, see ``CROUCH_KNEE_FRACTION``);
- ``"simulator_error"``: the simulator's own tick thread failed (recorded once per
  distinct error; it keeps ticking), so a broken judge cannot pass a run.

Bounds (clear ``ArgumentError`` / NAOqi errors, the call not executed): a call names at
most ``MAX_NAMES_PER_CALL`` joints (as given and as expanded: ``["Body"] * 2000`` is
refused, not expanded to 52,000); a blocking motion lasts at most
``MAX_MOTION_DURATION`` (keyframe and stiffness times, and the time a speed fraction
gives a move). Name lists are cached per call shape only when short, so memory stays
bounded whatever clients send (see docs/simulated-nao-limits.md).

``velocity_tolerance`` (default 0.12 s, see ``VELOCITY_TOLERANCE``) absorbs receive
jitter and the batching of messages after a pause of the simulator process itself.

Errors are NAOqi-style: :class:`~nao_duet.robot.exceptions.RemoteError` (a ``RuntimeError``)
with a message ``"ALMotion::setAngles\\n\\t<what>"``; unknown services or methods raise
``NoSuchMethodError``, wrong argument counts or types ``ArgumentError``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from nao_duet.robot.exceptions import (
    ArgumentError,
    NoSuchMethodError,
    RemoteError,
    UnknownJointError,
)
from nao_duet.robot.joints import NAO_V6, JointTable
from nao_duet.robot.mock.body import BODY_FAULTS, Body, KinematicBody
from nao_duet.robot.mock.command_log import CommandLog
from nao_duet.robot.mock.faults import DropConnectionsFault, FaultState, apply_fault
from nao_duet.robot.mock.services import (
    ALMemoryService,
    ALMotionService,
    ALRobotPostureService,
    MockRobotService,
)
from nao_duet.robot.naoqi_api import MAX_MOTION_DURATION, METHODS, SERVICES

VELOCITY_TOLERANCE = 0.12
"""Default slack added to Δt_arrival in the velocity check [s]. Arrival times carry the
simulator's own pauses: these machines' hypervisor can stop a process for ~100 ms, and
with 0.025 s a stream at 90 % of max speed was flagged when three commands sent 12 ms
apart were read within 1.3 ms. The bridge's own checks do not depend on it: the streamer
clamps on its schedule, and the shim on the robot keeps a 0.025 s budget."""

MAX_NAMES_PER_CALL = 256
"""Most joint names one call may give or expand to (every joint nearly ten times over)."""


_INDEX_CACHE_ENTRIES = 1024
_INDEX_CACHE_KEY_NAMES = 32
"""The name-list cache keeps at most this many lists of at most this many names (a few
hundred KiB), so long or ever-changing lists cost work, never memory."""

_TICK_FAILURES_KEPT = 64
"""Distinct tick failures recorded one by one (a failure whose message changes every
tick must not grow the record 83 times a second)."""

POSTURE_TOLERANCE = 0.05
"""Largest joint difference for ``getPosture`` to name a posture [rad]."""

STANDING_MIN_STIFFNESS = 0.5
"""Leg stiffness below which a standing NAO loses its support: a command taking a leg
joint of a standing, unfallen robot below it from above is a ``power_cut_standing``
violation (the shim's documented power rule, judged here on the simulator's own state)."""

CROUCH_KNEE_FRACTION = 0.8
"""Both knees bent to this fraction of KneePitch's upper limit: crouched, not standing."""

_UNLOGGED = frozenset(
    {
        "MockRobot.getCommandLog",
        "MockRobot.getViolations",
        "MockRobot.getLogInfo",
        "MockRobot.getPhysics",
    }
)
_COMMAND_METHODS = frozenset(
    {
        "ALMotion.setAngles",
        "ALMotion.changeAngles",
        "ALMotion.angleInterpolation",
        "ALMotion.angleInterpolationWithSpeed",
        "ALMotion.setStiffnesses",
        "ALMotion.stiffnessInterpolation",
        "ALRobotPosture.goToPosture",
    }
)


COUPLED_MOTION_SLACK = 1e-3
"""How far [rad] the simulated joints may stray outside a coupled table between two
commands before a ``coupled_motion`` violation is recorded: a joint pair moving along
the table's edge toward two in-range targets cuts its corners by less than this."""


def naoqi_error(method: str, detail: str) -> RemoteError:
    """A NAOqi-style error: ``"ALMotion::setAngles\\n\\t<detail>"``, type RuntimeError."""
    service, _, name = method.partition(".")
    return RemoteError("RuntimeError", f"{service}::{name}\n\t{detail}", method)


_NUMBER_TYPES = {float, int}


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


class SimulatedNao:
    """A simulated NAO V6 (see the module docstring).

    Args:
        cycle: simulation step [s] (NAO V6's LoLA cycle: 0.012).
        table: the joint table.
        clock: monotonic time source [s].
        velocity_tolerance: slack in the velocity check [s].
        record: path of a record file to append every call to, or ``None``.
        log_capacity: calls (and, separately, violations) kept in memory; older ones are
            dropped from memory (counted in ``getLogInfo``), never from the record file.
        initial_posture: posture at start (all stiffness 0, like a NAO at power-up).
        body: what moves the joints each cycle (:mod:`nao_duet.robot.mock.body`): the
            default :class:`~nao_duet.robot.mock.body.KinematicBody`, or a
            :class:`~nao_duet.robot.mock.physics.PhysicsBody`.
        catch_up: bring the motion up to each motion command's arrival first, as a real
            motion board moves every cycle (:meth:`_catch_up`); on by default.
    """

    def __init__(
        self,
        cycle: float = 0.012,
        table: JointTable = NAO_V6,
        clock: Callable[[], float] = time.monotonic,
        *,
        velocity_tolerance: float = VELOCITY_TOLERANCE,
        record: str | None = None,
        log_capacity: int = 100_000,
        initial_posture: str = "StandInit",
        body: Body | None = None,
        catch_up: bool = True,
    ) -> None:
        if not (math.isfinite(cycle) and cycle > 0):
            raise ValueError(f"cycle must be > 0 s, got {cycle}")
        if not (math.isfinite(velocity_tolerance) and velocity_tolerance >= 0):
            raise ValueError(f"velocity_tolerance must be >= 0 s, got {velocity_tolerance}")
        self.cycle = float(cycle)
        self.table = table
        self.clock = clock
        self.velocity_tolerance = float(velocity_tolerance)
        self.catch_up = bool(catch_up)
        self.body: Body = KinematicBody(table) if body is None else body
        n = len(table.names)
        self._n = n
        self._master = table.index(table.hip_master)
        self._slave = table.index(table.hip_slave)
        self._vmax = np.asarray(table.max_velocity, dtype=float)
        self._lower = np.asarray(table.lower, dtype=float)
        self._upper = np.asarray(table.upper, dtype=float)
        self._names: tuple[str, ...] = table.names
        self._coupled = [
            (table.index(c.independent), table.index(c.dependent), c) for c in table.coupled
        ]
        start = np.array(table.posture(initial_posture), dtype=float)
        self._sensed = start.copy()  # simulated joint angles [rad]
        self._command = start.copy()  # actuator command this cycle [rad]
        self._target = start.copy()  # where each joint is going [rad]
        self._speed = self._vmax.copy()  # speed toward target [rad/s]
        self._stiffness = np.zeros(n)
        self._frozen_sensed: np.ndarray | None = None
        self._trajectories: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._stiffness_trajectories: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._ref_target = np.full(n, np.nan)  # last received target, for the velocity check
        self._ref_time = np.full(n, np.nan)
        self._coupled_out = [False] * len(self._coupled)  # pair outside its table now
        # Seconds of velocity_tolerance left to spend per joint (see the module docstring).
        self._ref_slack = np.full(n, self.velocity_tolerance)
        self._awake = False
        self._fallen = False
        self.faults = FaultState()
        self._tls = threading.local()  # the call being executed on this thread
        self._tick_failures: set[str] = set()
        self._last_command_seq = 0
        self._lock = threading.RLock()
        self._moved = threading.Condition(self._lock)
        self._last_tick = clock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.overruns = 0
        self.log = CommandLog(log_capacity, record)
        self._memory_keys = self._build_memory_keys()
        self._index_cache: dict[object, tuple[int, ...]] = {}
        self._impl: dict[str, Callable[..., Any]] = {
            "ALMotion.setAngles": self._set_angles,
            "ALMotion.changeAngles": self._change_angles,
            "ALMotion.angleInterpolation": self._angle_interpolation,
            "ALMotion.angleInterpolationWithSpeed": self._angle_interpolation_with_speed,
            "ALMotion.getAngles": self._get_angles,
            "ALMotion.setStiffnesses": self._set_stiffnesses,
            "ALMotion.getStiffnesses": self._get_stiffnesses,
            "ALMotion.stiffnessInterpolation": self._stiffness_interpolation,
            "ALMotion.wakeUp": self._wake_up,
            "ALMotion.rest": self._rest,
            "ALMotion.robotIsWakeUp": lambda: self._awake,
            "ALMotion.getLimits": self._get_limits,
            "ALMotion.getBodyNames": self._get_body_names,
            "ALMotion.getJointNames": self._get_body_names,
            "ALMotion.getMotionCycleTime": lambda: int(round(self.cycle * 1000)),
            "ALMotion.stopMove": lambda: None,
            "ALMotion.killAll": self._kill_all,
            "ALMotion.getSummary": self._get_summary,
            "ALMotion.getRobotConfig": self._get_robot_config,
            "ALMemory.getData": self._get_data,
            "ALMemory.getListData": self._get_list_data,
            "ALRobotPosture.goToPosture": self._go_to_posture,
            "ALRobotPosture.getPosture": self._get_posture,
            "ALRobotPosture.getPostureList": lambda: list(self.table.postures),
            "MockRobot.getCommandLog": self.log.calls,
            "MockRobot.getViolations": self.log.violations,
            "MockRobot.getLogInfo": self._get_log_info,
            "MockRobot.reset": self._reset,
            "MockRobot.injectFault": self._inject_fault,
            "MockRobot.clearFaults": self._clear_faults,
            "MockRobot.getFaults": lambda: self.faults.describe(),
            "MockRobot.getPhysics": self._get_physics,
        }
        self.services: dict[str, object] = {
            "ALMotion": ALMotionService(self),
            "ALMemory": ALMemoryService(self),
            "ALRobotPosture": ALRobotPostureService(self),
            "MockRobot": MockRobotService(self),
        }

    # ------------------------------------------------------------------ running

    def start(self) -> SimulatedNao:
        """Tick on a background thread every ``cycle`` [s] (absolute schedule; a late
        tick integrates the whole elapsed time, missed ticks are skipped, not burst)."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="simulated-nao", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the tick thread and close the record file."""
        self._stop.set()
        with self._lock:  # wake blocked calls: a stopped robot ends them
            self._moved.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.log.close()

    @property
    def running(self) -> bool:
        """True while the tick thread runs."""
        return self._thread is not None

    def _run(self) -> None:
        next_tick = time.monotonic() + self.cycle
        while not self._stop.is_set():
            delay = next_tick - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            try:
                self.tick()
            except Exception as exc:  # a dead tick thread would freeze the robot silently
                self._record_tick_failure(exc)
            next_tick += self.cycle
            now = time.monotonic()
            if now > next_tick:  # more than one cycle late: skip, do not burst
                self.overruns += 1
                next_tick = now + self.cycle

    def _record_tick_failure(self, exc: Exception) -> None:
        """Record a failing tick once per distinct error, as a ``simulator_error``
        violation (so every report that checks the record fails), and keep ticking."""
        detail = f"the simulator's tick failed: {type(exc).__name__}: {exc}"
        if len(self._tick_failures) >= _TICK_FAILURES_KEPT:  # bounded: one more, then none
            detail = f"the simulator's tick failed in more than {_TICK_FAILURES_KEPT} ways"
        if detail in self._tick_failures:
            return
        self._tick_failures.add(detail)
        context = (self._last_command_seq, self.clock(), "(tick)")
        self._violation("simulator_error", None, None, None, None, detail, context=context)

    def tick(self) -> None:
        """Advance the simulation to ``clock()``: move every stiff joint one step."""
        with self._lock:
            now = self.clock()
            dt = max(0.0, now - self._last_tick)
            self._last_tick = now
            desired = self._command.copy()
            for i, (times, angles) in list(self._trajectories.items()):
                desired[i] = np.interp(now, times, angles)
                if now >= times[-1]:
                    del self._trajectories[i]
                    self._target[i] = angles[-1]
            free = np.ones(self._n, dtype=bool)
            free[list(self._trajectories)] = False
            step = self._speed * dt
            delta = np.clip(self._target - self._command, -step, step)
            desired[free] = self._command[free] + delta[free]
            for i, (times, values) in list(self._stiffness_trajectories.items()):
                self._stiffness[i] = np.interp(now, times, values)
                if now >= times[-1]:
                    del self._stiffness_trajectories[i]
            stiff = self._stiffness > 0
            self._command[stiff] = desired[stiff]
            self.body.advance(now, dt, self._command, self._stiffness, self._sensed)
            for event in self.body.take_events():
                self.log.event(event)
            for arr in (self._command, self._sensed, self._stiffness, self._target):
                arr[self._slave] = arr[self._master]
            self._watch_coupled_motion(now)
            self._moved.notify_all()

    def _watch_coupled_motion(self, now: float) -> None:
        """Record the moment the simulated joints of a coupled pair leave their table.

        The commands are checked as they arrive; this checks where the joints actually
        go between them (each moves toward its own target at its own speed), once per
        excursion: a ``coupled_motion`` violation when a pair leaves, none while it
        stays out, a new one the next time it leaves. It runs on the tick thread, which
        executes no call: the record names the newest command (whose motion it is) and
        ``now``, the time the joints were found outside [s]. With the physics body the
        path judged is the servos' references (:meth:`Body.motion_path`): gravity, contacts
        or a fall can bend a real joint anywhere, which no command decides.
        """
        sensed = self.body.motion_path(self._sensed, self._command)
        for k, (ind, dep, limit) in enumerate(self._coupled):
            lo, hi = limit.bounds_at(float(sensed[ind]))
            lo, hi = max(lo, self._lower[dep]), min(hi, self._upper[dep])
            d = float(sensed[dep])
            outside = d < lo - COUPLED_MOTION_SLACK or d > hi + COUPLED_MOTION_SLACK
            if outside and not self._coupled_out[k]:
                names = self._names
                self._violation(
                    "coupled_motion",
                    names[dep],
                    d,
                    lo,
                    hi,
                    f"the simulated {names[dep]} is outside the {names[ind]}->{names[dep]}"
                    f" table at {names[ind]}={sensed[ind]:.6g} (between commands)",
                    context=(self._last_command_seq, now, "(motion)"),
                )
            self._coupled_out[k] = outside

    # ------------------------------------------------------------------ dispatch

    def call(self, method: str, params: Sequence, *, peer: str = "local", kind: str = "local"):
        """Execute one NAOqi call, logging and checking it first.

        Args:
            method: ``"Service.method"``.
            params: positional arguments.
            peer: who sent it (for the log).
            kind: ``"request"``, ``"notification"`` or ``"local"``.

        Raises:
            NoSuchMethodError, ArgumentError, RemoteError: as NAOqi would answer.
            DropConnectionsFault: an injected connection drop is due (the server closes).
        """
        arrival = self.clock()
        params = list(params) if isinstance(params, list | tuple) else params
        seq = self.log.call(arrival, method, params, peer, kind, keep=method not in _UNLOGGED)
        spec = METHODS.get(method) if isinstance(method, str) else None
        if spec is None:
            service = method.partition(".")[0] if isinstance(method, str) else method
            if service in SERVICES:
                known = ", ".join(m.name for m in SERVICES[service])
                raise NoSuchMethodError(f"{service} has no method {method!r}; known: {known}")
            raise NoSuchMethodError(
                f"no service for {method!r}; known services: {', '.join(SERVICES)}"
            )
        if not isinstance(params, list):
            raise ArgumentError(f"{method}: params must be an array, got {type(params).__name__}")
        if not spec.min_args <= len(params) <= spec.max_args:
            raise ArgumentError(
                f"{method} takes {spec.signature_text()}: {len(params)} arguments given"
            )
        if not method.startswith("MockRobot."):
            self._apply_call_faults(method)
        self._tls.call = (seq, arrival, method)
        if method in _COMMAND_METHODS:
            self._catch_up()
            self._last_command_seq = seq  # what drives the motion the tick thread watches
        return self._impl[method](*params)

    def _catch_up(self) -> None:
        """Bring the simulated motion up to now before a new command takes over.

        A real NAO's motion board moves every cycle whatever its clients do; this tick
        thread shares a process (and the interpreter lock) with servers and clients, so
        under load it can miss cycles while several commands arrive, and its next tick
        would then head from where the joints were to the newest command only, a path no
        command asked for. Moving first toward the command in force makes each command
        start from where the real robot would be. Only with ``catch_up`` (the default) and
        while the tick thread runs (a test that ticks by hand keeps its own schedule).
        Without it, a starved tick thread hides where a joint is still going between a
        client's read and its next command (docs/results-shim.md, "Where a joint may
        still be going")."""
        if not self.catch_up or self._thread is None:
            return
        if threading.current_thread() is self._thread:
            return
        with self._lock:
            if self.clock() > self._last_tick:
                try:
                    self.tick()
                except Exception as exc:  # recorded as the tick thread records it
                    self._record_tick_failure(exc)

    def _apply_call_faults(self, method: str) -> None:
        f = self.faults
        with self._lock:
            if f.drop_after_calls > 0:
                f.drop_after_calls -= 1
                if f.drop_after_calls == 0:
                    raise DropConnectionsFault(f"{method}: connection drop injected")
            refuse = f.refuse_active and (f.refuse_methods is None or method in f.refuse_methods)
            latency = (
                f.latency_s if (f.latency_methods is None or method in f.latency_methods) else 0
            )
        if refuse:
            raise naoqi_error(method, f.refuse_message)
        if latency > 0:
            time.sleep(latency)

    def record_invalid(self, peer: str, reason: str) -> None:
        """Log input that never became a call (bad bytes, bad message, timeouts)."""
        self.log.invalid(self.clock(), peer, reason)

    def _violation(
        self, kind: str, joint: str | None, value, lower, upper, detail: str, context=None
    ) -> None:
        """Record a violation of the call executing on this thread, or of ``context``
        ``(seq, t, method)`` (the tick thread executes no call)."""
        seq, arrival, method = self._tls.call if context is None else context
        self.log.violation(
            {
                "seq": seq,
                "t": arrival,
                "method": method,
                "joint": joint,
                "kind": kind,
                "value": None if value is None else float(value),
                "lower": None if lower is None else float(lower),
                "upper": None if upper is None else float(upper),
                "detail": detail,
            }
        )

    # ------------------------------------------------------------------ argument parsing

    def _indices(self, method: str, names: object, command: bool) -> list[int]:
        key = names if isinstance(names, str) else None
        if isinstance(names, list) and {type(n) for n in names} == {str}:
            key = tuple(names)
        cached = self._index_cache.get(key) if key is not None else None
        if cached is not None:
            return list(cached)
        if not isinstance(names, str | list):
            raise ArgumentError(
                f"{method}: names must be a joint or chain name or a list of them,"
                f" got {type(names).__name__}"
            )
        if isinstance(names, list) and len(names) > MAX_NAMES_PER_CALL:
            raise ArgumentError(
                f"{method}: {len(names)} names in one call; the simulated NAO takes at most"
                f" {MAX_NAMES_PER_CALL}"
            )
        try:
            expanded = self.table.expand(names) if names != "Chains" else ()
        except UnknownJointError as exc:
            if command:
                self._violation("unknown_name", None, None, None, None, str(exc))
            raise naoqi_error(method, str(exc)) from None
        if not expanded:
            raise ArgumentError(f"{method}: no joint names given in {names!r}")
        if len(expanded) > MAX_NAMES_PER_CALL:
            raise ArgumentError(
                f"{method}: the names expand to {len(expanded)} joints; the simulated NAO"
                f" takes at most {MAX_NAMES_PER_CALL} per call"
            )
        indices = tuple(self.table.index(n) for n in expanded)
        cacheable = isinstance(key, str) or (key is not None and len(key) <= _INDEX_CACHE_KEY_NAMES)
        if cacheable and len(self._index_cache) < _INDEX_CACHE_ENTRIES:  # clients reuse lists
            self._index_cache[key] = indices
        return list(indices)

    def _values(self, method: str, what: str, values: object, count: int, names) -> np.ndarray:
        if _is_number(values):
            values = [values]
        if not isinstance(values, list) or not {type(v) for v in values} <= _NUMBER_TYPES:
            raise ArgumentError(f"{method}: {what} must be a number or a list of numbers")
        if len(values) != count:
            raise ArgumentError(
                f"{method}: {count} joints in {names!r} but {len(values)} {what} given"
            )
        out = np.array(values, dtype=float)
        if not np.all(np.isfinite(out)):
            for i, v in enumerate(out):
                if not math.isfinite(v):
                    self._violation("non_finite", None, v, None, None, f"{what}[{i}] is {v}")
            raise naoqi_error(method, f"non-finite value in {what}: {values!r}")
        return out

    def _fraction(self, method: str, fraction: object, count: int) -> np.ndarray:
        if _is_number(fraction):
            fraction = [fraction] * count
        fractions = self._values(method, "fractionMaxSpeed", fraction, count, "joints")
        bad = (fractions <= 0) | (fractions > 1)
        if np.any(bad):
            for v in fractions[bad]:
                self._violation("speed_fraction", None, v, 0.0, 1.0, "fraction outside (0, 1]")
            if np.any(fractions <= 0):
                raise naoqi_error(method, f"fractionMaxSpeed must be in (0, 1], got {fraction!r}")
            fractions = np.minimum(fractions, 1.0)
        return fractions

    # ------------------------------------------------------------------ command checks

    def _checked_targets(
        self, idx: list[int], values: np.ndarray, coupled: bool = True
    ) -> tuple[list[int], np.ndarray]:
        """Hip coupling, position and (with ``coupled``) coupled-table checks; returns
        clamped targets."""
        names = self._names
        by_joint = dict(zip(idx, values.tolist(), strict=True))  # a repeated name: last wins
        if self._slave in by_joint:
            slave_value = by_joint.pop(self._slave)
            master_value = by_joint.get(self._master)
            if master_value is None:  # one motor: commanding the right one drives it
                by_joint[self._master] = slave_value
            elif abs(slave_value - master_value) > 1e-9:
                self._violation(
                    "hip_conflict",
                    names[self._slave],
                    slave_value,
                    master_value,
                    master_value,
                    f"{names[self._slave]} {slave_value} conflicts with {names[self._master]}"
                    f" {master_value}; {names[self._master]} wins",
                )
        out_idx = list(by_joint)
        targets = np.fromiter(by_joint.values(), dtype=float, count=len(out_idx))
        lo, hi = self._lower[out_idx], self._upper[out_idx]
        outside = (targets < lo) | (targets > hi)
        if outside.any():
            for k in np.flatnonzero(outside):
                self._violation(
                    "position",
                    names[out_idx[k]],
                    targets[k],
                    lo[k],
                    hi[k],
                    "outside the joint range",
                )
            targets = np.clip(targets, lo, hi)
        position = {i: k for k, i in enumerate(out_idx)}
        for ind, dep, limit in self._coupled if coupled else ():
            k_ind, k_dep = position.get(ind), position.get(dep)
            if k_ind is None and k_dep is None:
                continue
            ind_value = self._target[ind] if k_ind is None else targets[k_ind]
            dep_value = self._target[dep] if k_dep is None else targets[k_dep]
            lo_c, hi_c = limit.bounds_at(float(ind_value))
            if not lo_c - 1e-12 <= dep_value <= hi_c + 1e-12:
                self._violation(
                    "coupled_position",
                    names[dep],
                    dep_value,
                    lo_c,
                    hi_c,
                    f"outside the {names[ind]}->{names[dep]} table at {names[ind]}={ind_value:.6g}",
                )
                clamped = min(max(dep_value, lo_c), hi_c)
                if k_dep is None:  # the independent joint's new target moves the bound
                    out_idx.append(dep)
                    targets = np.append(targets, clamped)
                    position[dep] = len(out_idx) - 1
                else:
                    targets[k_dep] = clamped
        return out_idx, targets

    def _check_velocity(self, idx: list[int], targets: np.ndarray, arrival: float) -> None:
        ref = self._ref_target[idx]
        elapsed = np.maximum(arrival - self._ref_time[idx], 0.0)
        slack = self._ref_slack[idx]
        allowed = self._vmax[idx] * (elapsed + slack)
        too_fast = np.abs(targets - ref) > allowed + 1e-12  # NaN (no reference yet): False
        for k in np.flatnonzero(too_fast):
            self._violation(
                "velocity",
                self._names[idx[k]],
                targets[k],
                ref[k] - allowed[k],
                ref[k] + allowed[k],
                f"step {targets[k] - ref[k]:+.6g} rad in {elapsed[k]:.6g} s exceeds"
                f" {self._vmax[idx[k]]:.6g} rad/s (slack left {slack[k]:.4f} s of"
                f" {self.velocity_tolerance} s)",
            )
        spent = np.abs(targets - ref) / self._vmax[idx] - elapsed  # NaN without a reference
        left = np.clip(slack - np.nan_to_num(spent, nan=-np.inf), 0.0, self.velocity_tolerance)
        self._ref_slack[idx] = left
        self._ref_target[idx] = targets
        self._ref_time[idx] = arrival
        self._ref_target[self._slave] = self._ref_target[self._master]
        self._ref_time[self._slave] = self._ref_time[self._master]
        self._ref_slack[self._slave] = self._ref_slack[self._master]

    def _forget_reference(self, idx: list[int]) -> None:
        self._ref_target[idx] = np.nan
        self._ref_time[idx] = np.nan
        self._ref_slack[idx] = self.velocity_tolerance
        self._ref_target[self._slave] = self._ref_target[self._master]
        self._ref_time[self._slave] = self._ref_time[self._master]
        self._ref_slack[self._slave] = self._ref_slack[self._master]

    # ------------------------------------------------------------------ motion

    def _move_to(self, idx: list[int], targets: np.ndarray, speeds: np.ndarray) -> None:
        for i in idx:
            self._trajectories.pop(i, None)
        self._target[idx] = targets
        self._speed[idx] = speeds
        self._target[self._slave] = self._target[self._master]
        self._speed[self._slave] = self._speed[self._master]

    def _wait(self, done: Callable[[], bool], limit: float) -> bool:
        """Block until ``done()`` (checked after each tick), ``limit`` [s] passes or the
        simulator stops (False unless done)."""
        if self._thread is None or threading.current_thread() is self._thread:
            return done()
        deadline = time.monotonic() + limit
        with self._lock:
            while not done():
                if self._stop.is_set():
                    return False
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._moved.wait(remaining)
        return True

    def _set_angles(self, names, angles, fractionMaxSpeed, relative: bool = False):
        method = "ALMotion.changeAngles" if relative else "ALMotion.setAngles"
        idx = self._indices(method, names, command=True)
        values = self._values(method, "changes" if relative else "angles", angles, len(idx), names)
        fractions = self._fraction(method, fractionMaxSpeed, len(idx))
        arrival = self._tls.call[1]
        with self._lock:
            if relative:
                values = self._target[idx] + values
            fraction_by_joint = np.ones(self._n)
            fraction_by_joint[idx] = fractions
            if self._slave in idx and self._master not in idx:
                fraction_by_joint[self._master] = fraction_by_joint[self._slave]
            idx, targets = self._checked_targets(idx, values)
            self._check_velocity(idx, targets, arrival)
            self._move_to(idx, targets, self._vmax[idx] * fraction_by_joint[idx])

    def _change_angles(self, names, changes, fractionMaxSpeed):
        self._set_angles(names, changes, fractionMaxSpeed, relative=True)

    def _angle_interpolation_with_speed(self, names, targetAngles, maxSpeedFraction):
        method = "ALMotion.angleInterpolationWithSpeed"
        idx = self._indices(method, names, command=True)
        values = self._values(method, "targetAngles", targetAngles, len(idx), names)
        fraction = self._fraction(method, maxSpeedFraction, 1)[0]
        with self._lock:
            idx, targets = self._checked_targets(idx, values)
            distance = np.abs(targets - self._command[idx])
            with np.errstate(divide="ignore", over="ignore", invalid="ignore"):  # tiny fraction
                seconds = float(np.max(distance / (self._vmax[idx] * fraction)))
            self._check_duration(
                method,
                seconds,
                f"at maxSpeedFraction {fraction:g}",
            )
            self._forget_reference(idx)
            self._move_to(idx, targets, self._vmax[idx] * fraction)
            distance = float(np.max(np.abs(targets - self._command[idx]) / self._speed[idx]))
        self._wait(
            lambda: bool(np.allclose(self._command[idx], targets, atol=1e-9)), distance + 1.0
        )

    @staticmethod
    def _check_duration(method: str, seconds: float, what: str) -> None:
        """Refuse a blocking motion longer than ``MAX_MOTION_DURATION`` [s]."""
        if not seconds <= MAX_MOTION_DURATION:  # NaN too
            raise naoqi_error(
                method,
                f"the motion would last {seconds:.6g} s {what}; the simulated NAO's"
                f" longest is {MAX_MOTION_DURATION:g} s",
            )

    @staticmethod
    def _per_joint(method: str, what: str, value: object, n: int) -> list:
        """NAOqi's "a value, a list of values or a list of lists" -> one entry per joint.

        A number is every joint's single keyframe; for one joint a flat list is its
        keyframes; for n joints a list of n entries gives each its own (a number or a
        list), and a flat list of another length is a trajectory shared by all.
        """
        if _is_number(value):
            return [value] * n
        if not isinstance(value, list) or not value:
            raise ArgumentError(f"{method}: {what} must be a number or a non-empty list")
        flat = all(_is_number(v) for v in value)
        if n == 1:
            if flat:
                return [value]
            if len(value) == 1:
                return value
        elif len(value) == n:
            return value
        elif flat:
            return [value] * n
        raise ArgumentError(f"{method}: {what} needs one entry per joint ({n}), got {len(value)}")

    def _angle_interpolation(self, names, angleLists, timeLists, isAbsolute):
        method = "ALMotion.angleInterpolation"
        idx = self._indices(method, names, command=True)
        if not isinstance(isAbsolute, bool):
            raise ArgumentError(f"{method}: isAbsolute must be a bool, got {isAbsolute!r}")
        angle_lists = self._per_joint(method, "angleLists", angleLists, len(idx))
        time_lists = self._per_joint(method, "timeLists", timeLists, len(idx))
        keyframes = []
        for j, (a, t) in enumerate(zip(angle_lists, time_lists, strict=True)):
            a = [a] if _is_number(a) else a
            t = [t] if _is_number(t) else t
            if not isinstance(a, list) or not isinstance(t, list) or len(a) != len(t) or not a:
                raise ArgumentError(
                    f"{method}: joint {j}: angles and times must be lists of one length"
                )
            angles = self._values(method, "angles", a, len(a), names)
            times = self._values(method, "times", t, len(t), names)
            if times[0] <= 0 or np.any(np.diff(times) <= 0):
                raise naoqi_error(method, f"times must be positive and increasing, got {t!r}")
            self._check_duration(method, float(times[-1]), "(its last keyframe time)")
            keyframes.append((angles, times))
        arrival = self._tls.call[1]
        names_all = self._names
        with self._lock:
            start = self._command.copy()
            end_time = arrival
            plans: dict[int, tuple[np.ndarray, np.ndarray]] = {}
            for i, (angles, times) in zip(idx, keyframes, strict=True):
                absolute = angles if isAbsolute else start[i] + angles
                clamped = []
                for v in absolute:  # the coupled tables are checked along the paths below
                    checked_idx, checked = self._checked_targets([i], np.array([v]), False)
                    ci, cv = checked_idx[0], checked[0]
                    clamped.append(cv)
                    i_eff = ci
                path = np.concatenate([[start[i_eff]], clamped])
                when = np.concatenate([[0.0], times])
                speed = np.abs(np.diff(path)) / np.diff(when)
                for k in np.nonzero(speed > self._vmax[i_eff] * (1 + 1e-9))[0]:
                    self._violation(
                        "velocity",
                        names_all[i_eff],
                        path[k + 1],
                        None,
                        None,
                        f"keyframe {k} needs {speed[k]:.6g} rad/s > {self._vmax[i_eff]:.6g} rad/s",
                    )
                plans[i_eff] = (arrival + when, path)
                end_time = max(end_time, arrival + times[-1])
            self._check_coupled_paths(plans, start, arrival)
            self._forget_reference(list(plans))
            for i, plan in plans.items():
                self._trajectories[i] = plan
                self._target[i] = plan[1][-1]
                self._speed[i] = self._vmax[i]
        self._wait(
            lambda: not any(i in self._trajectories for i in plans), end_time - arrival + 1.0
        )

    def _check_coupled_paths(
        self, plans: dict[int, tuple[np.ndarray, np.ndarray]], start: np.ndarray, arrival: float
    ) -> None:
        """Coupled tables along ``angleInterpolation`` paths, not just at keyframes.

        Both joints of a pair move linearly between keyframes (a joint without a plan
        rests at ``start``). The bounds are linear in the independent angle between the
        table's breakpoints, so checking every keyframe time of either joint and every
        time the independent crosses a breakpoint is exact. A violation is recorded once
        per pair and call (the worst point), and the dependent's plan is resampled on
        that grid and clamped into the table, as the robot's own limits would hold it.
        """
        names = self._names
        for ind, dep, limit in self._coupled:
            if ind not in plans and dep not in plans:
                continue
            xt, xa = plans.get(ind, (np.array([arrival]), np.array([start[ind]])))
            dt_, da = plans.get(dep, (np.array([arrival]), np.array([start[dep]])))
            grid = set(xt.tolist()) | set(dt_.tolist())
            for k in range(1, len(xt)):
                x0, x1 = xa[k - 1], xa[k]
                for b in limit.breakpoints:
                    if min(x0, x1) < b < max(x0, x1):
                        grid.add(xt[k - 1] + (b - x0) / (x1 - x0) * (xt[k] - xt[k - 1]))
            t = np.array(sorted(grid))
            x, d = np.interp(t, xt, xa), np.interp(t, dt_, da)
            lo_hi = np.array([limit.bounds_at(float(v)) for v in x])
            lo = np.maximum(lo_hi[:, 0], self._lower[dep])
            hi = np.minimum(lo_hi[:, 1], self._upper[dep])
            excess = np.maximum(lo - d, d - hi)
            k = int(np.argmax(excess))
            if excess[k] <= 1e-12:
                continue
            self._violation(
                "coupled_position",
                names[dep],
                float(d[k]),
                float(lo[k]),
                float(hi[k]),
                f"{t[k] - arrival:.4f} s into angleInterpolation, outside the"
                f" {names[ind]}->{names[dep]} table at {names[ind]}={x[k]:.6g}",
            )
            plans[dep] = (t, np.clip(d, lo, hi))

    def _get_angles(self, names, useSensors):
        idx = self._indices("ALMotion.getAngles", names, command=False)
        if not isinstance(useSensors, bool):
            raise ArgumentError(
                f"ALMotion.getAngles: useSensors must be a bool, got {useSensors!r}"
            )
        with self._lock:
            source = self._sensor_values() if useSensors else self._command
            return [float(source[i]) for i in idx]

    def _sensor_values(self) -> np.ndarray:
        if self.faults.sensors_frozen:
            if self._frozen_sensed is None:
                self._frozen_sensed = self._sensed.copy()
            return self._frozen_sensed
        self._frozen_sensed = None
        return self._sensed

    def _stiffness_values(self, method: str, values, idx, names) -> np.ndarray:
        out = self._values(method, "stiffnesses", values, len(idx), names)
        bad = (out < 0) | (out > 1)
        for i, v in zip(np.array(idx)[bad], out[bad], strict=True):
            self._violation("stiffness", self._names[i], v, 0.0, 1.0, "outside [0, 1]")
        return np.clip(out, 0.0, 1.0)

    def _crouched(self) -> bool:
        """Both knees bent as in a crouch (sensed)."""
        knees = [self.table.index(n) for n in self._names if n.endswith("KneePitch")]
        return all(self._sensed[k] >= CROUCH_KNEE_FRACTION * self._upper[k] for k in knees)

    def _judge_power(self, lowest: dict[int, float]) -> None:
        """Record a ``power_cut_standing`` violation for each leg joint that ``lowest``
        (joint index -> the lowest stiffness commanded) takes below the standing minimum
        while the robot stands. Called with the lock held."""
        knees = [self.table.index(n) for n in self._names if n.endswith("KneePitch")]
        if self._fallen or self._crouched():
            return
        for i, v in lowest.items():
            chain = self.table.joint(self._names[i]).chain
            if chain in ("LLeg", "RLeg") and v < STANDING_MIN_STIFFNESS < self._stiffness[i]:
                self._violation(
                    "power_cut_standing",
                    self._names[i],
                    v,
                    STANDING_MIN_STIFFNESS,
                    1.0,
                    f"stiffness {self._stiffness[i]:.3g} -> {v:.3g} while standing (knees"
                    f" {', '.join(f'{self._sensed[k]:.3f}' for k in knees)} rad)",
                )

    def _set_stiffnesses(self, names, stiffnesses):
        method = "ALMotion.setStiffnesses"
        idx = self._indices(method, names, command=True)
        if _is_number(stiffnesses) and len(idx) > 1:
            stiffnesses = [stiffnesses] * len(idx)
        values = self._stiffness_values(method, stiffnesses, idx, names)
        with self._lock:
            self._judge_power(dict(zip(idx, values.tolist(), strict=True)))
            for i in idx:
                self._stiffness_trajectories.pop(i, None)
            self._stiffness[idx] = values
            self._stiffness[self._slave] = self._stiffness[self._master]

    def _get_stiffnesses(self, jointName):
        idx = self._indices("ALMotion.getStiffnesses", jointName, command=False)
        with self._lock:
            return [float(self._stiffness[i]) for i in idx]

    def _stiffness_interpolation(self, names, stiffnessLists, timeLists):
        method = "ALMotion.stiffnessInterpolation"
        idx = self._indices(method, names, command=True)
        values_lists = self._per_joint(method, "stiffnessLists", stiffnessLists, len(idx))
        times_lists = self._per_joint(method, "timeLists", timeLists, len(idx))
        arrival = self._tls.call[1]
        plans = []  # checked for every joint before any is applied
        for i, v, t in zip(idx, values_lists, times_lists, strict=True):
            v = [v] if _is_number(v) else v
            t = [t] if _is_number(t) else t
            if not isinstance(v, list) or not isinstance(t, list) or len(v) != len(t):
                raise ArgumentError(f"{method}: stiffness and time lists must match")
            times = self._values(method, "times", t, len(t), names)
            if times[0] <= 0 or np.any(np.diff(times) <= 0):
                raise naoqi_error(method, f"times must be positive and increasing, got {t!r}")
            self._check_duration(method, float(times[-1]), "(its last stiffness time)")
            plans.append((i, self._stiffness_values(method, v, [i] * len(v), names), times))
        end = arrival + max(times[-1] for _, _, times in plans)
        with self._lock:
            self._judge_power({i: float(np.min(values)) for i, values, _ in plans})
            for i, values, times in plans:
                self._stiffness_trajectories[i] = (
                    np.concatenate([[arrival], arrival + times]),
                    np.concatenate([[self._stiffness[i]], values]),
                )
        self._wait(
            lambda: not any(i in self._stiffness_trajectories for i in idx), end - arrival + 1
        )

    def _go_to(self, posture: str, fraction: float, limit: float) -> bool:
        targets = np.array(self.table.posture(posture))
        idx = list(range(self._n))
        with self._lock:
            self._trajectories.clear()
            self._forget_reference(idx)
            self._move_to(idx, targets, self._vmax * fraction)
            duration = float(np.max(np.abs(targets - self._command) / (self._vmax * fraction)))
        return self._wait(
            lambda: bool(np.allclose(self._sensed, targets, atol=self.body.settle_tolerance)),
            min(limit, duration + 1.0),
        )

    def _go_to_posture(self, postureName, maxSpeedFraction):
        method = "ALRobotPosture.goToPosture"
        if not isinstance(postureName, str):
            raise ArgumentError(f"{method}: postureName must be a string, got {postureName!r}")
        if postureName not in self.table.postures:
            raise naoqi_error(
                method,
                f"posture {postureName!r} is not available on this robot;"
                f" known: {', '.join(self.table.postures)}",
            )
        fraction = float(self._fraction(method, maxSpeedFraction, 1)[0])
        targets = np.array(self.table.posture(postureName))
        with self._lock:  # before anything moves or stiffens
            with np.errstate(divide="ignore", over="ignore", invalid="ignore"):  # tiny fraction
                seconds = float(np.max(np.abs(targets - self._command) / (self._vmax * fraction)))
        self._check_duration(method, seconds, f"at maxSpeedFraction {fraction:g}")
        with self._lock:
            self._stiffness[:] = 1.0
            self._stiffness_trajectories.clear()
            self._awake, self._fallen = True, False
        return self._go_to(postureName, fraction, 60.0)

    def _wake_up(self):
        with self._lock:
            self._stiffness[:] = 1.0
            self._stiffness_trajectories.clear()
            self._awake, self._fallen = True, False
        self._go_to("StandInit", 0.3, 60.0)

    def _rest(self, chain=None):
        if chain is not None:
            idx = self._indices("ALMotion.rest", chain, command=True)
            with self._lock:
                self._judge_power(dict.fromkeys(idx, 0.0))
                self._stiffness[idx] = 0.0
                self._stiffness[self._slave] = self._stiffness[self._master]
            return
        with self._lock:
            crouched = self._crouched()
        if not crouched:  # NAOqi rests a crouched robot where it is
            self._go_to("Stand", 0.3, 60.0)
        with self._lock:
            self._judge_power(dict.fromkeys(range(self._n), 0.0))
            self._stiffness[:] = 0.0
            self._awake = False

    def _kill_all(self):
        with self._lock:
            self._trajectories.clear()
            self._target[:] = self._command

    def _get_limits(self, name):
        idx = self._indices("ALMotion.getLimits", name, command=False)
        joints = self.table.joints
        return [
            [
                float(self._lower[i]),
                float(self._upper[i]),
                float(self._vmax[i]),
                float(joints[i].max_torque or 0.0),
            ]
            for i in idx
        ]

    def _get_body_names(self, name):
        if name == "Chains":
            return ["Head", "LArm", "LLeg", "RLeg", "RArm"]
        return [self._names[i] for i in self._indices("ALMotion.getBodyNames", name, False)]

    def _get_summary(self) -> str:
        with self._lock:
            fallen = self._fallen or self.body.fallen
            lines = [
                f"simulated NAO V6 ({type(self.body).__name__}), awake={self._awake},"
                f" fallen={fallen}"
            ]
            lines.append("joint              sensed [rad]  command [rad]  stiffness")
            for i, n in enumerate(self._names):
                lines.append(
                    f"{n:<18} {self._sensed[i]:+12.6f}  {self._command[i]:+13.6f}"
                    f"  {self._stiffness[i]:9.3f}"
                )
        return "\n".join(lines)

    def _get_robot_config(self):
        names = ["Model Type", "Head Version", "Body Version", "Laser", "Legs", "Left Hand",
                 "Right Hand", "Simulated"]  # fmt: skip
        values = ["naoH25", "VERSION_60", "VERSION_60", "false", "true", "true", "true", "true"]
        return [names, values]

    # ------------------------------------------------------------------ memory and posture

    def _build_memory_keys(self) -> dict[str, Callable[[], Any]]:
        keys: dict[str, Callable[[], Any]] = {
            "robotHasFallen": lambda: self._fallen or self.body.fallen,
            **self.body.memory_keys(),
        }
        for i, n in enumerate(self._names):
            base = f"Device/SubDeviceList/{n}"
            keys[f"{base}/Position/Sensor/Value"] = lambda i=i: float(self._sensor_values()[i])
            keys[f"{base}/Position/Actuator/Value"] = lambda i=i: float(self._command[i])
            keys[f"{base}/Hardness/Actuator/Value"] = lambda i=i: float(self._stiffness[i])
        return keys

    def _get_data(self, key):
        getter = self._memory_keys.get(key) if isinstance(key, str) else None
        if getter is None:
            raise naoqi_error("ALMemory.getData", f"key {key!r} does not exist in ALMemory")
        with self._lock:
            return getter()

    def _get_list_data(self, keys):
        if not isinstance(keys, list):
            raise ArgumentError(f"ALMemory.getListData: keys must be a list, got {keys!r}")
        return [self._get_data(k) for k in keys]

    def _get_posture(self) -> str:
        if self._fallen:
            return "Unknown"
        body = [i for i, n in enumerate(self._names) if not n.endswith("Hand")]
        with self._lock:
            sensed = self._sensed[body].copy()
        for name, values in self.table.postures.items():
            if np.max(np.abs(sensed - values[body])) <= POSTURE_TOLERANCE:
                return name
        return "Unknown"

    # ------------------------------------------------------------------ MockRobot

    def _get_log_info(self):
        return {**self.log.info(), "overruns": self.overruns}

    def _reset(self):
        self.log.clear()
        with self._lock:
            self._forget_reference(list(range(self._n)))
            # A new record: a pair still outside, or a tick still failing, is recorded again.
            self._coupled_out = [False] * len(self._coupled)
            self._tick_failures.clear()
            self.body.reset_record()

    def _inject_fault(self, kind, params):
        if kind == "fall":
            with self._lock:
                self._stiffness[:] = 0.0
                self._stiffness_trajectories.clear()
                self._trajectories.clear()
                self._target[:] = self._command
                self._awake, self._fallen = False, True
            return
        if kind in BODY_FAULTS:
            if params is None:
                params = {}
            if not isinstance(params, dict):
                raise ArgumentError(f"injectFault {kind!r}: params must be a map, got {params!r}")
            with self._lock:
                self.body.apply_fault(kind, params)
            return
        with self._lock:
            apply_fault(self.faults, kind, params)

    def _clear_faults(self):
        with self._lock:
            self.faults = FaultState()
            self._fallen = False
            self._frozen_sensed = None
            self.body.clear_faults()

    def _get_physics(self):
        with self._lock:
            return self.body.record()

    # ------------------------------------------------------------------ test access

    def snapshot(self) -> dict[str, np.ndarray]:
        """Copies of the state arrays in JOINT_NAMES order (for tests and the server's
        log line; clients use getAngles)."""
        with self._lock:
            return {
                "sensed": self._sensed.copy(),
                "command": self._command.copy(),
                "target": self._target.copy(),
                "stiffness": self._stiffness.copy(),
            }
