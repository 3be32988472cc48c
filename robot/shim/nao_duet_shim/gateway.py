# -*- coding: utf-8 -*-
"""The gateway: the allowlisted NAOqi methods, each re-checked before it is forwarded, and
the stream watchdog."""

from __future__ import absolute_import, division, print_function

import collections
import logging
import sys
import threading
import time
import traceback

from . import clock
from .arguments import (
    MAX_MOTION_DURATION,
    _arity,
    _flag,
    _keyframe_args,
    _keyframes,
    _name_list,
    _number,
    _values,
)
from .coupled import _clip
from .errors import (
    ARGUMENT_ERROR,
    NAOQI_ERROR,
    NO_SUCH_METHOD,
    TIMEOUT,
    WATCHDOG_ACTIVE,
    ShimError,
)
from .power import PowerRules
from .version import __version__
from .wire import is_finite, native_str, to_wire

LOG = logging.getLogger("nao_duet_shim")

# ALRobotPosture postures in which the watchdog only holds (it never makes NAO stand up).
NOT_STANDING = frozenset(["Crouch", "Sit", "SitRelax", "LyingBack", "LyingBelly"])

# NAOqi's blocking calls: run on their own threads so the connection keeps being served.
BLOCKING = frozenset(
    [
        "ALMotion.angleInterpolation",
        "ALMotion.angleInterpolationWithSpeed",
        "ALMotion.stiffnessInterpolation",
        "ALMotion.wakeUp",
        "ALMotion.rest",
        "ALMotion.stopMove",
        "ALRobotPosture.goToPosture",
    ]
)


def _as_lists(targets):
    """``{joint: rad}`` -> ``{joint: [rad]}``."""
    return dict((j, [v]) for j, v in targets.items())


class Gateway(object):
    """The allowlisted NAOqi methods, each re-checked before it is forwarded.

    Every remote method name is looked up in the explicit table built in
    ``__init__``; a name that is not there is ``NoSuchMethod``.
    """

    def __init__(self, table, backend, safety, options):
        self.table = table
        self.backend = backend
        self.safety = safety
        self.options = options
        self.power = PowerRules(table, options.allow_power_cut, options.min_standing_stiffness)
        self._motion_lock = threading.RLock()  # orders joint commands: check then send
        # Orders what changes stiffness (or may: postures wake NAO up): a power check
        # and the call it allowed are never split by another client's wakeUp.
        self._power_lock = threading.RLock()
        self._clients_lock = threading.Lock()
        self._clients = []
        self._recovering = threading.Event()
        self.watchdog_fires = []
        self._stop = threading.Event()
        self._calls = {}
        self.handlers = {
            "ALMotion.setAngles": self._set_angles,
            "ALMotion.changeAngles": self._change_angles,
            "ALMotion.angleInterpolation": self._angle_interpolation,
            "ALMotion.angleInterpolationWithSpeed": self._angle_interpolation_with_speed,
            "ALMotion.getAngles": self._get_angles,
            "ALMotion.setStiffnesses": self._set_stiffnesses,
            "ALMotion.getStiffnesses": self._names_query("getStiffnesses"),
            "ALMotion.stiffnessInterpolation": self._stiffness_interpolation,
            "ALMotion.wakeUp": self._posture_call("wakeUp", takes_chain=False),
            "ALMotion.rest": self._posture_call("rest", takes_chain=True),
            "ALMotion.robotIsWakeUp": self._plain("ALMotion", "robotIsWakeUp"),
            "ALMotion.getLimits": self._names_query("getLimits", single=True),
            "ALMotion.getBodyNames": self._names_query("getBodyNames", single=True),
            "ALMotion.getJointNames": self._names_query("getJointNames", single=True),
            "ALMotion.stopMove": self._stop_call("stopMove"),
            "ALMotion.killAll": self._stop_call("killAll"),
            "ALMotion.getSummary": self._plain("ALMotion", "getSummary"),
            "ALMotion.getRobotConfig": self._plain("ALMotion", "getRobotConfig"),
            "ALMotion.getMotionCycleTime": self._plain("ALMotion", "getMotionCycleTime"),
            "ALMemory.getData": self._memory_get_data,
            "ALMemory.getListData": self._memory_get_list_data,
            "ALRobotPosture.goToPosture": self._go_to_posture,
            "ALRobotPosture.getPosture": self._plain("ALRobotPosture", "getPosture"),
            "ALRobotPosture.getPostureList": self._plain("ALRobotPosture", "getPostureList"),
            "Shim.getStatus": self._status,
            "Shim.listMethods": self._list_methods,
            "Shim.release": self._release,
        }

    # --- NAOqi calls ------------------------------------------------------------------
    def naoqi(self, service, method, args, timeout=None):
        """Call one NAOqi method (names from this module, never from a client)."""
        key = (service, method)
        call = self._calls.get(key)
        if call is None:
            call = self._calls[key] = self.backend.bind(service, method)
        return call(args, self.options.call_timeout if timeout is None else timeout)

    def measured_angles(self):
        """All joints' measured angles [rad], table order."""
        names = list(self.table.names)
        angles = self._read_angles(names, "Body")
        return [angles[n] for n in names]

    def _with_pairs(self, joints):
        """``joints`` and both joints of every coupled pair they touch, each once."""
        names = list(joints)
        for c in self.table.coupled:
            if c.independent in names or c.dependent in names:
                names.extend(n for n in (c.independent, c.dependent) if n not in names)
        return names

    def measured_pairs(self, joints):
        """Measured angles [rad] of both joints of every coupled pair ``joints`` touch.

        NAOqi moves the joints to a new target from wherever they are, and after a
        burst of late messages that can be far from the last command: the pair's
        motion box must start there (see :meth:`SafetyNet._keep_coupled_paths`).

        Returns:
            ``{joint: angle}``, empty when no coupled joint is commanded.
        """
        touched = set(joints)
        names = []
        for c in self.table.coupled:
            if c.independent in touched or c.dependent in touched:
                names.extend([c.independent, c.dependent])
        if not names:
            return {}
        try:
            return self._read_angles(names, ", ".join(names))
        except ShimError as exc:
            raise ShimError(
                exc.type_name,
                "nothing was sent: the step of the coupled pairs cannot be checked"
                " without their measured angles: %s" % exc.message,
            )

    def _read_angles(self, names, label):
        """``{name: measured angle [rad]}`` from NAOqi, every value a finite number
        (``label``: how the error names the joints asked for)."""
        values = self.naoqi("ALMotion", "getAngles", [names, True])
        if not isinstance(values, (list, tuple)) or len(values) != len(names):
            raise ShimError(
                NAOQI_ERROR,
                "ALMotion.getAngles(%s, True) returned %r, not %d angles"
                % (label, values, len(names)),
            )
        out = {}
        for n, v in zip(names, values):
            try:
                v = float(v)
            except (TypeError, ValueError):
                v = float("nan")
            if not is_finite(v):
                raise ShimError(NAOQI_ERROR, "NAOqi measured %s = %r" % (n, v))
            out[n] = v
        return out

    def _ensure_base(self):
        if not self.safety.has_base():
            self.safety.set_base(self.measured_angles(), clock.monotonic())

    def _refuse_if_recovering(self):
        if self._recovering.is_set():
            raise ShimError(
                WATCHDOG_ACTIVE,
                "the watchdog is bringing the robot to %s; joint"
                " commands are refused until it is done" % self.options.safe_posture,
            )

    # --- clients ----------------------------------------------------------------------
    def add_client(self, client):
        with self._clients_lock:
            self._clients.append(client)

    def remove_client(self, client):
        """A closed connection; kept while it streams, so the watchdog still sees it stop."""
        client.connected = False
        with self._clients_lock:
            if client in self._clients and not client.stream.streaming:
                self._clients.remove(client)

    def call(self, client, method, params):
        """Run one request; its result (wire-ready)."""
        handler = self.handlers.get(method)
        if handler is None:
            raise ShimError(
                NO_SUCH_METHOD,
                "%r is not served by this shim; served: %s"
                % (method, ", ".join(sorted(self.handlers))),
            )
        return to_wire(handler(client, method, params))

    # --- handlers: joint commands ---------------------------------------------------
    def _joints(self, value):
        joints = self.table.expand(_name_list(value, "joint name"))
        if not joints:
            raise ShimError(ARGUMENT_ERROR, "no joint named: give at least one joint or chain")
        if len(set(joints)) != len(joints):
            twice = sorted(set(j for j in joints if joints.count(j) > 1))
            raise ShimError(ARGUMENT_ERROR, "a joint is named twice: %s" % ", ".join(twice))
        return joints

    def _set_angles(self, client, method, params):
        _arity(params, method, 3)
        joints = self._joints(params[0])
        values = _values(params[1], len(joints), "angles")
        fraction = _number(params[2], "fractionMaxSpeed")
        return self._stream_targets(client, joints, values, fraction)

    def _change_angles(self, client, method, params):
        # Sent to NAOqi as setAngles of the absolute targets, so the check and the
        # command see the same numbers.
        _arity(params, method, 3)
        joints = self._joints(params[0])
        changes = _values(params[1], len(joints), "changes")
        fraction = _number(params[2], "fractionMaxSpeed")
        with self._motion_lock:
            self._ensure_base()
            last = self.safety.last_command()
            values = [last[self.table.index[j]] + c for j, c in zip(joints, changes)]
            return self._stream_targets(client, joints, values, fraction)

    def _stream_targets(self, client, joints, values, fraction):
        with self._motion_lock:
            self._refuse_if_recovering()
            fraction = self.safety.check_fraction(fraction, "fractionMaxSpeed")
            self._ensure_base()
            measured = self.measured_pairs(joints)
            now = clock.monotonic()
            saved = self.safety.save()
            out_joints, out_values = self.safety.check_targets(
                joints, values, now, measured=measured
            )
            try:
                self.naoqi("ALMotion", "setAngles", [out_joints, out_values, fraction])
            except ShimError as exc:
                self.safety.restore(saved)  # NAOqi did not take it: keep the old reference
                if exc.type_name == TIMEOUT:  # ... or took it and its answer never came
                    self._unanswered(
                        exc,
                        dict((j, [v]) for j, v in zip(out_joints, out_values)),
                        reference=True,
                    )
                raise
            self.safety.stamp_forwarded(out_joints, clock.monotonic())
            client.stream.note(now)
        return None

    def _angle_interpolation(self, client, method, params):
        _arity(params, method, 4)
        joints = self._joints(params[0])
        values, times = _keyframes(len(joints), params[1], params[2], "angles")
        absolute = _flag(params[3], "isAbsolute")
        with self._motion_lock:
            self._refuse_if_recovering()
            self._ensure_base()
            if not absolute:  # relative to the last command, as NAOqi's to the current one
                last = self.safety.last_command()
                values = [
                    [last[self.table.index[j]] + x for x in v] for j, v in zip(joints, values)
                ]
            # NAOqi starts from where the joints are, not from the last command.
            measured = self._read_angles(
                self._with_pairs(joints), "the joints of the trajectory and their pairs"
            )
            saved = self.safety.save()
            values, times = self.safety.check_trajectory(
                joints, values, times, clock.monotonic(), measured
            )
            client.stream.end()
            heading = dict((j, v[-1]) for j, v in zip(joints, values))
            reach = dict(zip(joints, values))
            self._begin_motion(heading, joints, reach=reach)
        duration = max(t[-1] for t in times)
        return self._blocking_motion(
            heading,
            lambda: self.naoqi(
                "ALMotion",
                "angleInterpolation",
                _keyframe_args(params[0], joints, values, times) + [True],
                timeout=self.options.motion_timeout + duration,
            ),
            saved,
            joints,
            begun=True,
            reach=reach,
        )

    def _angle_interpolation_with_speed(self, client, method, params):
        _arity(params, method, 3)
        joints = self._joints(params[0])
        values = _values(params[1], len(joints), "targetAngles")
        fraction = _number(params[2], "maxSpeedFraction")
        with self._motion_lock:
            self._refuse_if_recovering()
            fraction = self.safety.check_fraction(fraction, "maxSpeedFraction")
            self._ensure_base()
            saved = self.safety.save()
            out_joints, out_values = self.safety.check_targets(
                joints,
                values,
                clock.monotonic(),
                check_velocity=False,
                fraction=fraction,
                measured=self.measured_pairs(joints),
            )
            try:
                self._check_speed_duration(method, dict(zip(out_joints, out_values)), fraction)
            except ShimError:
                self.safety.restore(saved)  # refused: its targets are no reference
                raise
            client.stream.end()
            heading = dict(zip(out_joints, out_values))
            self._begin_motion(heading, out_joints)
        return self._blocking_motion(
            heading,
            lambda: self.naoqi(
                "ALMotion",
                "angleInterpolationWithSpeed",
                [out_joints, out_values, fraction],
                timeout=self.options.motion_timeout,
            ),
            saved,
            out_joints,
            begun=True,
        )

    def _check_speed_duration(self, method, targets, fraction):
        """Refuse a move at ``fraction`` of max speed longer than ``MAX_MOTION_DURATION``.

        ``targets``: ``{joint: angle [rad]}``, or None for every joint going anywhere in
        its range (a posture the table has no values for). NAOqi moves from where the
        joints are; they are read only when the joints' full ranges could take that long
        (a tiny fraction), so a usual call costs no NAOqi call.
        """
        index, table = self.table.index, self.table
        seconds = {}
        for j in table.names if targets is None else targets:
            i = index[j]
            seconds[j] = (table.upper[i] - table.lower[i]) / table.max_velocity[i] / fraction
        if max(seconds.values()) <= MAX_MOTION_DURATION or targets is None:
            targets = {}  # within the bound, or the bound is all that is known
        measured = self._read_angles(sorted(targets), "the joints to move") if targets else {}
        for j, target in targets.items():
            i = index[j]
            seconds[j] = abs(target - measured[j]) / table.max_velocity[i] / fraction
        joint = max(seconds, key=seconds.get)
        if not seconds[joint] <= MAX_MOTION_DURATION:
            raise ShimError(
                ARGUMENT_ERROR,
                "%s: at a speed fraction of %.6g, %s would take %.6g s; the longest motion"
                " is %g s" % (method, fraction, joint, seconds[joint], MAX_MOTION_DURATION),
            )

    def _posture_heading(self, posture):
        """``{joint: angle [rad]}`` of a posture the table has values for, else empty."""
        values = self.table.postures.get(posture)
        return dict(zip(self.table.names, values)) if values else {}

    def _begin_motion(self, heading, joints, moves=True, reach=None):
        """A motion NAOqi times itself starts (call with the motion lock held, in the
        same hold as its check): its joints are claimed, where it takes them known
        (``reach``: every angle on the way, default ``heading``)."""
        joints_moved = self.table.names if joints is None else joints
        self.safety.refuse_busy(joints_moved)  # one motion NAOqi runs per joint at a time
        self.safety.heading.update(heading)
        self.safety.passing(_as_lists(heading) if reach is None else reach)
        self.safety.claim(joints_moved)
        if moves:
            self.safety.invalidate(joints)

    def _blocking_motion(
        self,
        heading,
        call,
        saved=None,
        joints=None,
        begun=False,
        moves=True,
        reach=None,
        keeps_targets=False,
    ):
        """Run ``call()``, a motion NAOqi times itself, with ``heading`` (``{joint: rad}``
        where it takes the joints, if known) known to the safety net meanwhile: from its
        start the robot moves by itself, and the next command re-reads where it is.
        ``saved``: the safety net's reference before the motion's check, restored when
        NAOqi refuses the motion (its targets are then no reference). ``joints``: those
        it moves (default: all). ``reach``: ``{joint: [rad, ...]}`` every angle it takes
        them through (default: ``heading``); a motion whose answer never came (a
        timeout) may still be taking them there. A joint it moves to an end the table
        has no values for (``rest()``, a posture without values) may be heading anywhere
        in its range (:meth:`SafetyNet.anywhere`) when the answer never came, when a
        posture answers that it did not get there (False), and, with ``keeps_targets``
        (``rest()``: the robot ends limp), always."""
        if reach is None:
            reach = _as_lists(heading)
        moved = self.table.names if joints is None else joints
        unknown = [j for j in moved if j not in heading] if moves else []
        with self._motion_lock:
            if not begun:
                self._begin_motion(heading, joints, moves, reach)
            since = self.safety.epoch()  # the late answers taken before it is sent
        try:
            result = call()
        except ShimError as exc:
            with self._motion_lock:
                if saved is not None:  # its own joints: others may have moved meanwhile
                    self.safety.restore(saved, moved)
                if exc.type_name == TIMEOUT:
                    self._unanswered(exc, reach, anywhere=unknown)
            raise
        else:
            if moves:
                with self._motion_lock:  # answered: the joints are where it left them,
                    self.safety.settled(joints, since)
                    # ... but a joint that did not get there (limp) keeps the end as
                    # NAOqi's target, and goes on to it once stiff again
                    self.safety.still_heading(_as_lists(heading))
                    if keeps_targets or result is False:
                        self.safety.anywhere(unknown)
            return result
        finally:
            with self._motion_lock:
                for j in heading:
                    self.safety.heading.pop(j, None)
                self.safety.passed(list(reach))
                self.safety.unclaim(self.table.names if joints is None else joints)
                if moves:
                    self.safety.invalidate(joints)

    def _unanswered(self, exc, targets, reference=False, anywhere=()):
        """A call that timed out (``exc``) may still take the joints to ``targets``
        (:meth:`SafetyNet.unanswered`), even after calls sent later, until its late answer
        comes (the backend's ``exc.late``); from a backend that cannot tell, for good."""
        call = self.safety.unanswered(targets, reference=reference, anywhere=anywhere)
        late = getattr(exc, "late", None)
        if late is None:
            LOG.warning(
                "the %s backend cannot tell when a call that timed out ends: where it may"
                " take %s counts until the shim restarts",
                self.backend.name,
                ", ".join(sorted(set(targets) | set(anywhere))) or "no joint",
            )
            return
        late.when_done(lambda: self.safety.answered_late(call))

    # --- handlers: stiffness --------------------------------------------------------
    def _stiffness_values(self, values, what):
        out = []
        for v in values:
            if not is_finite(v):
                raise ShimError(ARGUMENT_ERROR, "%s must be finite, got %r" % (what, v))
            if v < 0 or v > 1:
                changes = []
                self.safety._note(changes, what, "range", "%r outside [0, 1]" % v)
                self.safety._settle(changes)
                v = _clip(v, 0.0, 1.0)
            out.append(v)
        return out

    def _check_power(self, what, lowest):
        """Refuse a stiffness command that cuts a standing robot's legs (:mod:`.power`).

        ``lowest``: ``{joint: the lowest stiffness the command gives it}``. NAOqi is
        asked only when a leg joint goes below the safe level: its stiffness now (no cut
        where it is already that low) and where the legs are.
        """
        low = sorted(j for j, v in lowest.items() if j in self.power.legs)
        low = [j for j in low if lowest[j] < self.power.min_stiffness]
        if not low:
            return
        now = self.naoqi("ALMotion", "getStiffnesses", [low])
        if not isinstance(now, (list, tuple)) or len(now) != len(low):
            raise ShimError(
                NAOQI_ERROR,
                "nothing was sent: ALMotion.getStiffnesses(%s) returned %r, so a cut of a"
                " standing robot's power cannot be ruled out" % (", ".join(low), now),
            )
        current = {}
        for j, v in zip(low, now):
            try:
                current[j] = float(v)
            except (TypeError, ValueError):
                current[j] = 1.0  # unreadable: taken as stiff
        cut = self.power.cuts(lowest, current)
        if cut:
            measured = self._read_angles(self.power.knees, "the knees")
            self.power.check(what, cut, measured)

    def _set_stiffnesses(self, client, method, params):
        _arity(params, method, 2)
        joints = self._joints(params[0])
        values = params[1]
        if not isinstance(values, list):  # NAOqi: one stiffness for every joint named
            values = [values] * len(joints)
        values = self._stiffness_values(_values(values, len(joints), "stiffnesses"), "stiffness")
        self._refuse_if_recovering()  # at once: the watchdog's blend holds the power lock
        with self._power_lock:
            with self._motion_lock:
                self._refuse_if_recovering()
            self._check_power(method, dict(zip(joints, values)))
            return self.naoqi("ALMotion", "setStiffnesses", [joints, values])

    def _stiffness_interpolation(self, client, method, params):
        _arity(params, method, 3)
        joints = self._joints(params[0])
        values, times = params[1], params[2]
        if len(joints) > 1 and not isinstance(values, list):  # NAOqi: one for every joint
            values = [values] * len(joints)
        if len(joints) > 1 and not isinstance(times, list):
            times = [times] * len(joints)
        values, times = _keyframes(len(joints), values, times, "stiffnesses")
        values = [self._stiffness_values(v, "stiffness") for v in values]
        duration = max(t[-1] for t in times)
        self._refuse_if_recovering()  # at once: the watchdog's blend holds the power lock
        with self._power_lock:
            with self._motion_lock:
                self._refuse_if_recovering()
            self._check_power(method, dict((j, min(v)) for j, v in zip(joints, values)))
            return self.naoqi(
                "ALMotion",
                "stiffnessInterpolation",
                _keyframe_args(params[0], joints, values, times),
                timeout=self.options.motion_timeout + duration,
            )

    # --- handlers: posture and stop -------------------------------------------------
    def _posture_call(self, name, takes_chain):
        """``wakeUp()`` / ``rest([chain])``: NAOqi moves the robot by itself."""

        def handler(client, method, params):
            _arity(params, method, 0, 1 if takes_chain else 0)
            args = []
            joints = self.table.names
            if params and params[0] is not None:
                chain = native_str(params[0], "chain name")
                joints = self.table.expand([chain])
                args = [chain]
            heading = {}
            if name == "wakeUp":  # NAOqi's wakeUp ends in StandInit
                heading = self._posture_heading("StandInit")
            with self._power_lock:
                with self._motion_lock:
                    self._refuse_if_recovering()
                    if name == "rest":  # ends with every joint named at stiffness 0
                        self._check_power(method, dict((j, 0.0) for j in joints))
                    client.stream.end()
                return self._blocking_motion(
                    heading,
                    lambda: self.naoqi("ALMotion", name, args, timeout=self.options.motion_timeout),
                    joints=list(joints) if args else None,
                    # rest(chain) only turns that chain's motors off: its targets stay
                    # the last commands, where it goes once stiff again.
                    moves=not args,
                    # rest() ends limp: a joint it did not bring to the rest posture
                    # (whose values the table has not) keeps it as NAOqi's target.
                    keeps_targets=not args,
                )

        return handler

    def _go_to_posture(self, client, method, params):
        _arity(params, method, 2)
        posture = native_str(params[0], "posture name")
        if posture not in self.table.posture_names:
            raise ShimError(
                NAOQI_ERROR,
                "unknown posture %r; NAOqi's postures: %s"
                % (posture, ", ".join(self.table.posture_names)),
            )
        speed = self.safety.check_fraction(
            _number(params[1], "maxSpeedFraction"), "maxSpeedFraction"
        )
        with self._motion_lock:
            self._refuse_if_recovering()
            heading = self._posture_heading(posture)
            self._check_speed_duration(method, heading or None, speed)
            client.stream.end()
        with self._power_lock:  # goToPosture wakes the robot up
            return self._blocking_motion(
                heading,
                lambda: self.naoqi(
                    "ALRobotPosture",
                    "goToPosture",
                    [posture, speed],
                    timeout=self.options.motion_timeout,
                ),
            )

    def _stop_call(self, name):
        def handler(client, method, params):
            _arity(params, method, 0)
            client.stream.end()  # an explicit stop ends the stream: no watchdog needed
            if name != "killAll":  # stopMove stops walking: the joints go on
                return self.naoqi("ALMotion", name, [])
            # The stop and what it makes the safety net forget in one hold: a command
            # NAOqi took after the stop but before its answer was forgotten too, and
            # the joint went on to a target the shim no longer knew.
            with self._motion_lock:
                try:
                    return self.naoqi("ALMotion", name, [])
                finally:
                    self.safety.after_stop(clock.monotonic())

        return handler

    # --- handlers: queries ----------------------------------------------------------
    def _plain(self, service, name):
        def handler(client, method, params):
            _arity(params, method, 0)
            return self.naoqi(service, name, [])

        return handler

    def _names_query(self, name, single=False):
        """A query taking names (validated here, forwarded as given)."""

        def handler(client, method, params):
            _arity(params, method, 1)
            if single and isinstance(params[0], list):
                raise ShimError(ARGUMENT_ERROR, "%s takes one name, got a list" % method)
            if single:
                names = _name_list(params[0], "joint name")
                self.table.expand(names)
                return self.naoqi("ALMotion", name, [names[0]])
            return self._per_joint_query(name, params[0], [])

        return handler

    def _per_joint_query(self, name, sent, extra):
        """``ALMotion.<name>(names, *extra)``, one value per joint of the names' expansion.

        Repeated names (or chains that overlap) are not forwarded as they came: NAOqi is
        asked once for each distinct joint and the answer is laid out in the client's
        order, so the work per call is bounded by the joints, not by the list.
        """
        names = _name_list(sent, "joint name")
        joints = self.table.expand(names)
        distinct = list(collections.OrderedDict.fromkeys(joints))
        if len(distinct) == len(joints) and len(set(names)) == len(names):
            return self.naoqi(
                "ALMotion", name, [names if isinstance(sent, list) else names[0]] + extra
            )
        values = self.naoqi("ALMotion", name, [distinct] + extra)
        if not isinstance(values, (list, tuple)) or len(values) != len(distinct):
            raise ShimError(
                NAOQI_ERROR,
                "ALMotion.%s returned %r, not %d values" % (name, values, len(distinct)),
            )
        by_joint = dict(zip(distinct, values))
        return [by_joint[j] for j in joints]

    def _get_angles(self, client, method, params):
        _arity(params, method, 2)
        sensors = _flag(params[1], "useSensors")
        return self._per_joint_query("getAngles", params[0], [sensors])

    def _memory_get_data(self, client, method, params):
        _arity(params, method, 1)
        return self.naoqi("ALMemory", "getData", [native_str(params[0], "ALMemory key")])

    def _memory_get_list_data(self, client, method, params):
        _arity(params, method, 1)
        if not isinstance(params[0], list):
            raise ShimError(ARGUMENT_ERROR, "%s takes a list of keys" % method)
        keys = _name_list(params[0], "ALMemory key")
        distinct = list(collections.OrderedDict.fromkeys(keys))
        if len(distinct) == len(keys):
            return self.naoqi("ALMemory", "getListData", [keys])
        values = self.naoqi("ALMemory", "getListData", [distinct])  # each key read once
        if not isinstance(values, (list, tuple)) or len(values) != len(distinct):
            raise ShimError(
                NAOQI_ERROR,
                "ALMemory.getListData returned %r, not %d values" % (values, len(distinct)),
            )
        by_key = dict(zip(distinct, values))
        return [by_key[k] for k in keys]

    def _status(self, client, method, params):
        _arity(params, method, 0)
        with self._clients_lock:
            clients = [
                {
                    "id": c.client_id,
                    "peer": c.peer,
                    "connected": c.connected,
                    "streaming": c.stream.streaming,
                    "period_s": c.stream.period(),
                }
                for c in self._clients
            ]
        return {
            "version": __version__,
            "python": "%d.%d.%d" % sys.version_info[:3],
            "backend": self.backend.name,
            "policy": self.safety.policy,
            "velocity_tolerance_s": self.safety.tolerance,
            "commands": self.safety.commands,
            "clamps": self.safety.clamps,
            "refusals": self.safety.refusals,
            "power": {
                "allow_cut": self.power.allow,
                "min_standing_stiffness": self.power.min_stiffness,
                "refusals": self.power.refusals,
            },
            "watchdog": {
                "fires": len(self.watchdog_fires),
                "events": list(self.watchdog_fires),
                "timeout_s": self.options.watchdog_timeout,
                "min_timeout_s": self.options.watchdog_min_timeout,
                "safe_posture": self.options.safe_posture,
                "recovering": self._recovering.is_set(),
            },
            "clients": clients,
            "joint_table": self.table.path,
        }

    def _release(self, client, method, params):
        """The client ended its stream on purpose (its last command, e.g. the end of a
        blend to a safe posture, is what NAOqi holds): the silence after it is no fault,
        so the watchdog leaves it be. Its next joint command starts a new stream."""
        _arity(params, method, 0)
        was = client.stream.streaming
        client.stream.end()
        LOG.info("%s released its stream%s", client.label(), "" if was else " (none running)")
        return was

    def _list_methods(self, client, method, params):
        _arity(params, method, 0)
        return sorted(self.handlers)

    # --- watchdog ---------------------------------------------------------------------
    def timeout_for(self, stream):
        """How long a streaming client may fall silent [s]."""
        if self.options.watchdog_timeout is not None:
            return self.options.watchdog_timeout
        return max(3 * stream.period(), self.options.watchdog_min_timeout)

    def watch(self):
        """The watchdog loop (its own thread) until :meth:`stop`."""
        while not self._stop.wait(0.005):
            try:
                self._watch_once()
            except Exception:  # the watchdog must outlive any bug in one round
                LOG.error("watchdog round failed:\n%s", traceback.format_exc())

    def _watch_once(self):
        now = clock.monotonic()
        stalled = None
        with self._clients_lock:
            for c in self._clients:
                silence = c.stream.silence(now)
                if silence is not None and silence > self.timeout_for(c.stream):
                    stalled = c
                    timeout = self.timeout_for(c.stream)
                    break
        if stalled is None:
            return
        stalled.stream.end()
        if not stalled.connected:
            self.remove_client(stalled)
        self.recover(
            "%s stopped streaming: silent %.3f s > timeout %.3f s"
            % (stalled.label(), silence, timeout)
        )

    def recover(self, reason):
        """Stop motion, hold where the joints are (``killAll``), blend to the safe posture.

        Never cuts stiffness: if the robot is awake it stays stiff; if it is not, there
        is nothing to hold. A robot sitting, crouching or lying (``getPosture``) is only
        held: blending it to a standing posture would make it stand up.
        """
        LOG.warning("watchdog: %s", reason)
        event = {"reason": reason, "steps": []}
        awake = None
        self._recovering.set()
        try:
            with self._motion_lock:
                self._recovery_step(
                    event, "stopMove", lambda: self.naoqi("ALMotion", "stopMove", [])
                )
                awake = self._recovery_step(
                    event, "robotIsWakeUp", lambda: self.naoqi("ALMotion", "robotIsWakeUp", [])
                )
                if awake:
                    # killAll stops every motion task where its command is: the stream's
                    # motion stops here, stiff, with no new target to jump to (a hold at
                    # the measured angles would be one, as far as the joints lag).
                    self._recovery_step(
                        event, "hold", lambda: self.naoqi("ALMotion", "killAll", [])
                    )
                    self.safety.after_stop(clock.monotonic())
            # The motions killAll ended release their joints as their calls return.
            deadline = clock.monotonic() + 2.0
            while self.safety.busy and clock.monotonic() < deadline:
                time.sleep(0.01)
            if awake and self.options.safe_posture != "none":
                posture = self._recovery_step(
                    event, "getPosture", lambda: self.naoqi("ALRobotPosture", "getPosture", [])
                )
                if posture in NOT_STANDING:
                    # Blending to a standing posture would make it stand up: hold only.
                    event["steps"].append("held: the robot is in %s, not standing" % posture)
                    return
                with self._power_lock:  # it wakes NAO up: never amid a power check
                    self._recovery_step(
                        event,
                        "goToPosture",
                        lambda: self._blocking_motion(
                            self._posture_heading(self.options.safe_posture),
                            lambda: self.naoqi(
                                "ALRobotPosture",
                                "goToPosture",
                                [self.options.safe_posture, self.options.safe_speed],
                                timeout=self.options.motion_timeout,
                            ),
                        ),
                    )
        finally:
            # No invalidate here: killAll (after_stop) and the posture (_blocking_motion)
            # re-read the joints they stopped or moved. Without them (a robot not woken
            # up, a failed step) the joints still head for their last commands, which
            # must stay the base: the measured angles would hide where they are going.
            self._recovering.clear()
            self.watchdog_fires.append(event)
            LOG.warning("watchdog: done: %s", ", ".join(event["steps"]))

    def _recovery_step(self, event, name, fn):
        try:
            result = fn()
            event["steps"].append(name)
            return result
        except ShimError as exc:
            event["steps"].append("%s failed: %s" % (name, exc.message))
            LOG.error("watchdog: %s failed: %s: %s", name, exc.type_name, exc.message)
            return None

    def any_streaming(self):
        with self._clients_lock:
            return any(c.stream.streaming for c in self._clients)

    def stop(self):
        self._stop.set()
