# -*- coding: utf-8 -*-
"""The safety net: every joint command re-checked against the joint table."""

from __future__ import absolute_import, division, print_function

import collections
import logging

from .coupled import (
    BOX_BISECTIONS,
    COUPLED_CLAMP_MARGIN,
    _box_violation,
    _clip,
    _dependent_in_range,
    _hull_violation,
    _interp,
    _range_over,
    coupled_path_violation,
)
from .errors import ARGUMENT_ERROR, SAFETY_REFUSED, ShimError
from .wire import is_finite

LOG = logging.getLogger("nao_duet_shim")


KEYFRAME_MARGIN = 1e-6
"""Relative margin [1] inside max velocity for keyframe segments (rounding)."""


class Unanswered(object):
    """A call whose answer never came (a timeout), which NAOqi may take late, even after
    calls the shim sent later: ``spans`` ``{joint index: (lo, hi)}`` [rad] of where it may
    take each joint; ``reference``: a ``setAngles`` (its targets may be NAOqi's velocity
    reference); ``done``: the epoch in which its late answer was taken, None while NAOqi
    may still be running it (:meth:`SafetyNet.answered_late`)."""

    __slots__ = ("spans", "reference", "done")

    def __init__(self, spans, reference):
        self.spans = spans
        self.reference = reference
        self.done = None


class SafetyNet(object):
    """Re-checks joint commands against the joint table before NAOqi sees them.

    It keeps two things per joint. The velocity reference: the last command NAOqi took
    (value [rad], the time it was sent or will be reached [s, monotonic], the slack
    left), kept across stops and motions, the measured angle where there is none (the
    first command, a trajectory cut short): never "no reference". The position base:
    where the joint is or is heading (for holds, relative commands and coupled checks),
    re-read from NAOqi's measured angles for the joints a motion NAOqi runs by itself
    moved (postures, wakeUp, interpolations, killAll, the watchdog). While such a motion
    runs its joints are claimed (:meth:`claim`) and where it takes them is known
    (``heading``), and every angle it takes them through on the way (:meth:`passing`:
    an interpolation's keyframes). A call whose answer never came may still be moving its
    joints (:meth:`unanswered`), NAOqi may even take it after calls sent later; an
    answered motion's end stays NAOqi's target for a joint that did not get there (a limp
    one goes on once stiff again, :meth:`still_heading`), and after a whole-body rest()
    a joint may be heading anywhere (:meth:`anywhere`): where they may take the joints
    stays known, through re-read bases, until a command to them is answered, a motion of
    theirs ends or a stop (:meth:`settled`), for an unanswered call only one sent after
    its late answer came (:meth:`answered_late`). An unanswered ``setAngles`` may also
    be NAOqi's velocity reference, taken as late as now: the next step must be within
    reach of it too.

    Policy ``clamp``: non-finite values hold the last command, positions are clamped to
    the limits (coupled tables included; the independent's step is shortened so that
    the dependent can follow within its velocity, position winning only for a pair that
    starts outside its table); a step larger than ``max_velocity * (dt + slack)`` is clamped to
    ``max_velocity * (dt + slack / 2)``; every change is counted per joint and
    reason. ``dt`` runs between the moments two commands are forwarded [s]; ``slack``
    [s] starts at ``tolerance``, loses what each step takes beyond ``dt`` and earns
    back what a slower one leaves, never above ``tolerance``: over any run of commands
    a joint travels at most ``max_velocity * (their time span + tolerance)``.
    Policy ``refuse``: any such change refuses the whole command.
    Not thread-safe: the caller serialises commands.
    """

    REASONS = ("non-finite", "position", "coupled", "velocity", "hip-coupling", "speed", "range")

    def __init__(self, table, policy="clamp", tolerance=0.025):
        if policy not in ("clamp", "refuse"):
            raise ShimError(ARGUMENT_ERROR, "policy must be clamp or refuse, got %r" % policy)
        if not (is_finite(tolerance) and tolerance >= 0):
            raise ShimError(ARGUMENT_ERROR, "velocity tolerance must be >= 0 s")
        self.table = table
        self.policy = policy
        self.tolerance = tolerance
        n = len(table.names)
        self._last = [None] * n  # where each joint is or is heading [rad]: the position base
        self._ref = [None] * n  # the velocity reference [rad]: the last command NAOqi took
        self._last_time = [None] * n  # when it was taken or will be reached [s]
        self._slack = [tolerance] * n  # [s] of the velocity tolerance left per joint
        self.heading = {}  # joint -> where a motion NAOqi runs by itself takes it [rad]
        # (lo, hi) [rad] of the targets each joint may still be heading for that its base
        # does not show: an answered motion's end a limp joint never reached, anywhere
        # after a rest(); kept when the base is re-read.
        self._pending = [None] * n
        # Calls whose answer never came (Unanswered), each kept for a joint until a
        # command or a motion of it, or a stop, sent after its late answer came.
        self._unanswered = []
        self._late_answers = collections.deque()  # Unanswered: answered late, any thread
        self._epoch = 0  # counts the late answers taken
        # (lo, hi) [rad] of every angle a motion NAOqi runs now takes each joint through.
        self._through = [None] * n
        self.busy = {}  # joint -> motions NAOqi runs by itself on it now (refcount)
        self.clamps = {}  # joint -> reason -> count
        self.refusals = 0
        self.commands = 0
        self._hip = (table.index[table.hip_master], table.index[table.hip_slave])

    # --- base -------------------------------------------------------------------------
    def has_base(self):
        return all(v is not None for v in self._last)

    def invalidate(self, joints=None):
        """The robot moves ``joints`` (default: all) by itself: the next command re-reads
        where they are; the others still head for their last commands.

        Only the position base goes; the velocity reference stays (the last command
        NAOqi took, its time and the slack spent): a command right after a motion ended
        is still checked against the one before it.
        """
        if joints is None:
            self._last = [None] * len(self._last)
            return
        index = self.table.index
        for j in joints:
            self._last[index[j]] = None
        if any(index[j] in self._hip for j in joints):
            for i in self._hip:
                self._last[i] = None

    def claim(self, joints):
        """A motion NAOqi runs by itself starts on ``joints``: commands to them are
        refused until :meth:`unclaim` (two sources of motion for one joint, each checked
        from where the other is not, could add up beyond its limits)."""
        for j in self._with_hip(joints):
            self.busy[j] = self.busy.get(j, 0) + 1

    def unclaim(self, joints):
        for j in self._with_hip(joints):
            left = self.busy.get(j, 0) - 1
            if left > 0:
                self.busy[j] = left
            else:
                self.busy.pop(j, None)

    def _with_hip(self, joints):
        joints = list(joints)
        hip = (self.table.hip_master, self.table.hip_slave)
        if any(j in hip for j in joints):
            joints.extend(j for j in hip if j not in joints)
        return joints

    def refuse_busy(self, joints):
        busy = [j for j in joints if j in self.busy]
        if busy:
            self.refusals += 1
            raise ShimError(
                SAFETY_REFUSED,
                "%s %s in a motion NAOqi runs by itself (an interpolation, a posture or"
                " wakeUp, maybe another client's); nothing was sent to NAOqi: wait for it"
                " to end" % (", ".join(busy), "is" if len(busy) == 1 else "are"),
            )

    def after_stop(self, now):
        """``killAll`` at ``now`` [s]: the joints stopped where they are (the
        position base is re-read), on their way to the last command, which stays the
        velocity reference (and the slack spent stays spent); a command a motion would
        only have reached later (keyframes, a speed fraction) is no reference: for those
        joints the measured angles are."""
        for i, t in enumerate(self._last_time):
            if t is not None and t > now:
                self._ref[i] = self._last_time[i] = None  # measured, below
        self.invalidate()
        self.settled()

    def set_base(self, values, now):
        """Take measured ``values`` (all joints, table order, rad) as the base of the
        joints that have none (a joint still heading for its last command keeps it).

        Where a joint has no valid velocity reference (the first command, a stopped
        trajectory), they are its reference too, dated ``now`` [s]: never "none", which
        would let the next command jump anywhere.
        """
        self._last = [float(v) if old is None else old for v, old in zip(values, self._last)]
        for i, v in enumerate(self._last):
            if self._ref[i] is None or self._last_time[i] is None:
                self._ref[i], self._last_time[i] = v, now
                self._slack[i] = self.tolerance

    def last_command(self):
        """The last command per joint [rad] (``None`` where unknown), table order."""
        return list(self._last)

    def save(self):
        """The last commands, to :meth:`restore` if NAOqi never got the next one."""
        return (
            list(self._last),
            list(self._ref),
            list(self._last_time),
            list(self._slack),
            list(self._pending),
            [(u, u.spans) for u in self._unanswered],
        )

    def restore(self, saved, joints=None):
        """Back to :meth:`save`'s state for ``joints`` (default: all; a motion that failed
        gives its own: others may have been commanded while it ran); a call whose answer
        never came since stays."""
        indices = range(len(self._last))
        if joints is not None:
            indices = [self.table.index[j] for j in self._with_hip(joints)]
        for now, then in zip(
            (self._last, self._ref, self._last_time, self._slack, self._pending), saved[:5]
        ):
            for i in indices:
                now[i] = then[i]
        kept = [u for u, _ in saved[5]]
        for u, spans in saved[5]:
            u.spans = spans  # _forget_unanswered makes new dicts: these are as saved
        self._unanswered = kept + [u for u in self._unanswered if u not in kept]

    def _widen(self, spans, targets):
        """Widen ``spans`` (per joint, ``(lo, hi)`` or None) to hold ``targets``
        (``{joint: [rad, ...]}``, non-finite values left out; the hip's two joints as one)."""
        index = self.table.index
        for j, values in targets.items():
            values = [float(v) for v in values if is_finite(v)]
            if not values:
                continue
            for i in set([index[j]] + (list(self._hip) if index[j] in self._hip else [])):
                lo, hi = spans[i] or (min(values), max(values))
                spans[i] = (min([lo] + values), max([hi] + values))

    def unanswered(self, targets, reference=False, anywhere=()):
        """A call whose answer never came (a timeout): NAOqi may have taken it, late, and
        be taking the joints to ``targets`` (``{joint: [rad, ...]}``; ``anywhere``: joints
        it takes to an end the table has no values for, :meth:`anywhere`) while the shim
        keeps its last answered commands, and it may take it after calls sent later.
        Until its late answer has come (:meth:`answered_late`) and after that a command
        to a joint is answered, a motion of it or a stop ends, the joint's motions are
        checked from anywhere between where it is and these. ``reference``: a
        ``setAngles``, whose targets may also be NAOqi's velocity reference, taken as late
        as now.

        Returns:
            the :class:`Unanswered` call, for :meth:`answered_late`.
        """
        spans = [None] * len(self._last)
        self._widen(spans, targets)
        self._widen(spans, self._ranges(anywhere))
        call = Unanswered(dict((i, v) for i, v in enumerate(spans) if v is not None), reference)
        if call.spans:
            self._unanswered.append(call)
        return call

    def answered_late(self, call):
        """The late answer of an :meth:`unanswered` ``call`` came: NAOqi is done with it.
        Safe from any thread (libqi's, a backend's helper): it is taken under the
        caller's serialisation at the next check (:meth:`epoch`)."""
        self._late_answers.append(call)

    def epoch(self):
        """The late answers taken so far: a command or motion sent now follows them."""
        while self._late_answers:
            self._epoch += 1
            self._late_answers.popleft().done = self._epoch
        return self._epoch

    def _forget_unanswered(self, indices, since):
        """A command, a motion or a stop of joints ``indices``, sent at :meth:`epoch`
        ``since``, answered: NAOqi's new targets replace those of the unanswered calls
        that were done before it; a call that may still run after it keeps counting."""
        self.epoch()
        indices = set(indices)
        kept = []
        for u in self._unanswered:
            if u.done is not None and u.done <= since and indices.intersection(u.spans):
                u.spans = dict((i, v) for i, v in u.spans.items() if i not in indices)
            if u.spans:
                kept.append(u)
        self._unanswered = kept

    def _unanswered_span(self, i, reference=False):
        """``(lo, hi)`` [rad] of the targets unanswered calls (only ``setAngles`` with
        ``reference``) may take joint ``i`` to, or None."""
        out = None
        for u in self._unanswered:
            span = u.spans.get(i)
            if span is None or (reference and not u.reference):
                continue
            out = span if out is None else (min(out[0], span[0]), max(out[1], span[1]))
        return out

    def _ranges(self, joints):
        """``{joint: [lower, upper]}`` [rad]: the range of each of ``joints``."""
        table = self.table
        return dict((j, [table.lower[table.index[j]], table.upper[table.index[j]]]) for j in joints)

    def still_heading(self, targets):
        """NAOqi answered a motion that takes the joints to ``targets`` (``{joint: [rad,
        ...]}``): they are where it left them, but its targets stay NAOqi's, so a joint
        that did not get there (limp: it keeps its target and goes on once stiff again)
        may still be heading for them, until a command to it is answered, another motion
        of it ends or a stop."""
        self._widen(self._pending, targets)

    def anywhere(self, joints):
        """NAOqi may be taking ``joints`` to targets the shim has no values for: a
        whole-body ``rest()`` sends them to NAOqi's rest posture, which a joint it did not
        bring there (limp, or held back) keeps as its target and goes to once stiff again;
        a posture without values whose answer never came goes on. Each counts as heading
        anywhere in its range (the safe side: refusals and clamps), until a command to it
        is answered, a motion of it ends or a stop (:meth:`settled`)."""
        self._widen(self._pending, self._ranges(joints))

    def settled(self, joints=None, since=None):
        """NAOqi answered a motion (or a stop) of ``joints`` (default: all), sent at
        :meth:`epoch` ``since`` (default: now): they are where it left them, heading for
        nothing an unanswered call done before it asked for."""
        since = self.epoch() if since is None else since
        if joints is None:
            self._pending = [None] * len(self._pending)
            self._forget_unanswered(range(len(self._pending)), since)
            return
        indices = [self.table.index[j] for j in self._with_hip(joints)]
        for i in indices:
            self._pending[i] = None
        self._forget_unanswered(indices, since)

    def passing(self, reach):
        """A motion NAOqi runs by itself starts and takes the joints through every angle
        of ``reach`` (``{joint: [rad, ...]}``: an interpolation's keyframes), not only to
        its end (``heading``): until :meth:`passed`, each counts as anywhere between where
        it is and all of them (a stop does not end this: the motion may still start)."""
        self._widen(self._through, reach)

    def passed(self, joints):
        """The motion :meth:`passing` announced for ``joints`` is over (its call ended)."""
        for j in self._with_hip(joints):
            self._through[self.table.index[j]] = None

    def _ends(self, i):
        """The ends [rad] of where joint ``i`` may still be heading that its base does not
        show (:meth:`unanswered`, :meth:`still_heading`, :meth:`passing`)."""
        out = []
        for span in (self._pending[i], self._through[i], self._unanswered_span(i)):
            if span is not None:
                out.extend(v for v in span if v not in out)
        return out

    def stamp_forwarded(self, joints, when):
        """Date the last command of ``joints`` at ``when``, the moment NAOqi took it.

        The next command's ``dt`` then runs from when NAOqi got this one, not from when
        the shim received it: a shim that stalls between receiving and forwarding can
        never let a step through that NAOqi sees arrive too soon after the last.
        """
        index = self.table.index
        for j in joints:
            i = index[j]
            if self._last_time[i] is not None and when > self._last_time[i]:
                self._last_time[i] = when
        if any(index[j] in self._hip for j in joints):
            for i in self._hip:
                if self._last_time[i] is not None and when > self._last_time[i]:
                    self._last_time[i] = when

    # --- reporting --------------------------------------------------------------------
    def _note(self, changes, joint, reason, detail):
        changes.append((joint, reason, detail))

    def _settle(self, changes):
        """Count the changes, or refuse the command under the refuse policy.

        A ``hip-coupling`` change is NAOqi's own rule (LHipYawPitch wins), not a limit:
        it is counted, never refused.
        """
        if not changes:
            return
        if self.policy == "refuse" and any(r != "hip-coupling" for _, r, _ in changes):
            self.refusals += 1
            raise ShimError(
                SAFETY_REFUSED,
                "refused (policy refuse), nothing was sent to NAOqi: "
                + "; ".join("%s: %s" % (j, d) for j, _, d in changes),
            )
        for joint, reason, detail in changes:
            per_joint = self.clamps.setdefault(joint, {})
            per_joint[reason] = per_joint.get(reason, 0) + 1
            LOG.info("clamped %s (%s): %s", joint, reason, detail)

    # --- targets ----------------------------------------------------------------------
    def _velocity_window(self, i, now):
        """``(allowed, reach)`` [rad] of joint ``i``'s step at ``now`` [s]: a step beyond
        ``allowed`` (max velocity over dt plus the slack left) is too fast, and is cut
        to ``reach`` (half the slack, keeping the other half for the jitter between here
        and the robot); both infinite without a velocity reference."""
        if self._last_time[i] is None:
            return float("inf"), float("inf")
        dt = max(0.0, now - self._last_time[i])
        vmax, left = self.table.max_velocity[i], self._slack[i]
        return vmax * (dt + left), vmax * (dt + left / 2)

    def check_targets(self, joints, values, now, check_velocity=True, fraction=None, measured=None):
        """Safe versions of one command's targets; commits them as the last command.

        Args:
            joints: joint names (expanded, no duplicates).
            values: one float per joint [rad].
            now: arrival time [s, monotonic].
            check_velocity: False where NAOqi itself moves at ``fraction`` of max speed
                (``angleInterpolationWithSpeed``).
            fraction: that speed fraction, for the time the targets will be reached.
            measured: ``{joint: angle [rad]}`` measured just now for the coupled pairs
                (:meth:`Gateway.measured_pairs`), or None: where the joints may really
                be, for the pairs' motion boxes.

        An uncommanded joint of a coupled pair may still be heading for a running
        motion's target or anywhere up to what an unanswered call may take it to: the
        other joint is clamped into the range valid over all of it (or refused, naming it).

        Returns:
            ``(joints, values)`` to forward; a coupled joint whose range the command
            moved may be added.

        Raises:
            ShimError: ``SafetyRefused`` under the refuse policy.
        """
        table = self.table
        index = table.index
        self.refuse_busy(joints)
        changes = []
        new = dict(zip(joints, values))
        master, slave = table.hip_master, table.hip_slave
        hip_conflict = master in new and slave in new and new[slave] != new[master]
        for j in joints:
            i = index[j]
            v = new[j]
            last = self._last[i]
            if not is_finite(v):
                self._note(
                    changes, j, "non-finite", "%r held at the last command %.6g rad" % (v, last)
                )
                v = last
            lo, hi = table.lower[i], table.upper[i]
            if v < lo or v > hi:
                self._note(changes, j, "position", "%.6g rad outside [%.6g, %.6g]" % (v, lo, hi))
                v = _clip(v, lo, hi)
            if check_velocity and self._last_time[i] is not None:
                ref = self._ref[i]
                allowed, reach = self._velocity_window(i, now)
                if abs(v - ref) > allowed:
                    dt = max(0.0, now - self._last_time[i])
                    self._note(
                        changes,
                        j,
                        "velocity",
                        "step %.6g rad from the last command in %.4f s exceeds %.6g rad"
                        " (max %.6g rad/s, slack left %.4f s of %.3f s)"
                        % (
                            v - ref,
                            dt,
                            allowed,
                            table.max_velocity[i],
                            self._slack[i],
                            self.tolerance,
                        ),
                    )
                    v = _clip(v, ref - reach, ref + reach)
            if check_velocity and self._unanswered_span(i, reference=True) is not None:
                v = self._late_step(changes, j, v, now)
            new[j] = v
        if hip_conflict:  # one motor: LHipYawPitch wins, as on NAO
            self._note(
                changes, slave, "hip-coupling", "set to %s's %.6g rad" % (master, new[master])
            )
        if master in new and slave in new:
            new[slave] = new[master]
        if slave in new and master not in new:
            new_master = new[slave]
        else:
            new_master = new.get(master)
        out_joints = list(joints)
        heading = self.heading
        for c in table.coupled:
            x = new.get(c.independent, self._last[index[c.independent]])
            i = index[c.dependent]
            d = new.get(c.dependent, self._last[i])
            # Where a motion NAOqi runs by itself takes an uncommanded joint: the pair
            # must be in range where the joints are and where they will be.
            xs = [x] + (
                [heading[c.independent]]
                if c.independent not in new and c.independent in heading
                else []
            )
            ds = [d] + (
                [heading[c.dependent]] if c.dependent not in new and c.dependent in heading else []
            )
            # ... and anywhere up to what an unanswered call may still take it to: the
            # bounds are linear between breakpoints, so the range's ends are enough.
            x_pending = self._pending_of(c.independent, new)
            d_pending = self._pending_of(c.dependent, new)
            lo, hi = _range_over(
                c, table.lower[i], table.upper[i], min(xs + x_pending), max(xs + x_pending)
            )
            if lo > hi:  # no value fits all the way: where it will be (else refused below)
                x = xs[-1]
                lo, hi = _range_over(c, table.lower[i], table.upper[i], x, x)
            ds = ds[:1] + d_pending + ds[1:]  # a running motion's target stays last
            if any(v < lo or v > hi for v in ds):
                d = ds[-1]  # where it will be, clamped
                self._note(
                    changes,
                    c.dependent,
                    "coupled",
                    "%.6g rad outside [%.6g, %.6g] at %s %.6g rad%s"
                    % (
                        [v for v in ds if v < lo or v > hi][-1],
                        lo,
                        hi,
                        c.independent,
                        x,
                        self._still_moving(c.independent, x_pending)
                        + self._still_moving(c.dependent, d_pending),
                    ),
                )
                if c.dependent not in new:
                    out_joints.append(c.dependent)
                # A little inside the edge: a pair clamped onto a sloped edge could not
                # move along it (its box would poke out at once).
                room = min(COUPLED_CLAMP_MARGIN, (hi - lo) / 4.0)
                new[c.dependent] = _clip(d, lo + room, hi - room)
        self._keep_coupled_paths(new, changes, measured or {}, now, check_velocity)
        self._verify_targets(new, out_joints, now, check_velocity)
        self._settle(changes)
        self.commands += 1
        for j in out_joints:
            i = index[j]
            reach = now
            if not check_velocity and fraction:
                reach = now + abs(new[j] - self._last[i]) / (fraction * table.max_velocity[i])
            if check_velocity and self._last_time[i] is not None:
                # The slack this step took beyond its dt (or earned back, if slower).
                dt = max(0.0, now - self._last_time[i])
                spent = abs(new[j] - self._ref[i]) / table.max_velocity[i] - dt
                self._slack[i] = min(self.tolerance, max(0.0, self._slack[i] - spent))
            else:
                self._slack[i] = self.tolerance
            self._last[i] = self._ref[i] = new[j]
            self._last_time[i] = reach
            self._pending[i] = None  # NAOqi's new target replaces them
        if new_master is not None:
            hip = index[master if master in new else slave]
            hip_time, hip_slack = self._last_time[hip], self._slack[hip]
            for i in self._hip:
                self._last[i] = self._ref[i] = new_master
                self._last_time[i] = hip_time
                self._slack[i] = hip_slack
                self._pending[i] = None
        self._forget_commanded(out_joints + ([master] if new_master is not None else []))
        return out_joints, [new[j] for j in out_joints]

    def _forget_commanded(self, joints):
        """NAOqi's new targets for ``joints``, sent now, replace those of the unanswered
        calls done before (the caller holds its serialisation until the answer)."""
        self._forget_unanswered([self.table.index[j] for j in self._with_hip(joints)], self.epoch())

    def _late_window(self, i):
        """``(lo, hi)`` [rad]: the targets within max velocity × the tolerance of every
        setAngles target of joint ``i`` whose answer never came (NAOqi may have taken it
        just now: no dt), or None."""
        late = self._unanswered_span(i, reference=True)
        if late is None:
            return None
        w = self.table.max_velocity[i] * self.tolerance
        return late[1] - w, late[0] + w

    def _late_step(self, changes, joint, v, now):
        """``v`` [rad] kept within reach of the unanswered setAngles targets too (clamped
        to half the window's margin, and within the last command's reach).

        Raises:
            ShimError: ``SafetyRefused`` when no target is within reach of them all.
        """
        table = self.table
        i = table.index[joint]
        lo, hi = self._late_window(i)
        if lo <= v <= hi:
            return v
        late = self._unanswered_span(i, reference=True)
        half = table.max_velocity[i] * self.tolerance / 2
        lo_r, hi_r = late[1] - half, late[0] + half
        if self._last_time[i] is not None:
            reach = self._velocity_window(i, now)[1]
            lo_r, hi_r = max(lo_r, self._ref[i] - reach), min(hi_r, self._ref[i] + reach)
        lo_r, hi_r = max(lo_r, table.lower[i]), min(hi_r, table.upper[i])
        where = "%.6g" % late[0] if late[0] == late[1] else "%.6g to %.6g" % late
        if lo_r > hi_r:
            self.refusals += 1
            raise ShimError(
                SAFETY_REFUSED,
                "%s: no step is within max velocity %.6g rad/s of both its last answered"
                " command %.6g rad and %s rad, a setAngles whose answer never came (NAOqi may"
                " have taken it just now); nothing was sent to NAOqi"
                % (joint, table.max_velocity[i], self._ref[i], where),
            )
        self._note(
            changes,
            joint,
            "velocity",
            "%.6g rad is more than %.6g rad (max %.6g rad/s over %.3f s) from %s rad, a"
            " setAngles whose answer never came (NAOqi may have taken it just now)"
            % (v, 2 * half, table.max_velocity[i], self.tolerance, where),
        )
        return _clip(v, lo_r, hi_r)

    def _pending_of(self, joint, new):
        """The ends [rad] of where ``joint`` may still be heading that its base does not
        show (:meth:`_ends`), unless this command moves it (NAOqi's new target replaces
        them)."""
        return [] if joint in new else self._ends(self.table.index[joint])

    def _still_moving(self, joint, pending):
        if not pending:
            return ""
        return (
            " (%s may still be moving to %s rad: a running motion, a call whose answer"
            " never came or a target it has not reached)"
            % (joint, " to ".join("%.6g" % v for v in sorted(set(pending))))
        )

    def _keep_coupled_paths(self, new, changes, measured, now, check_velocity):
        """Shorten a step whose motion from where the joints are may leave a coupled range.

        Both ends are in range by now, but NAOqi moves each joint to its new target at
        its own speed, in any order, so the pair passes anywhere in the box spanned by
        where it is and the new values: the pitch of a head turning along the table's
        sloped lower edge arrives first, where the yaw does not allow it yet; a long step
        (yaw 0 -> 2.0 rad with the pitch resting at 0.3) crosses the narrow band at
        1.53 rad, where the pitch may reach only 0.2. Where the pair is: the last
        command, or anywhere between it and the ``measured`` angles (brought into the
        range), since after a burst of late messages the joints are still far behind
        it and the sensors lag a little behind them. Where those two alone span a box
        out of range (a noisy or lagging reading beside a box the last step left on
        the edge), the last command is repeated until the joints catch up. Otherwise
        the independent's step is shortened (bisection) to the longest part whose box
        stays in range, with the dependent moved into range at the shortened value; at
        worst the independent holds and the dependent still makes its own move, so the
        next step can go on. The streamer's steps keep a margin inside the tables and
        pass as they are while the readings keep up with the joints. The dependent
        never moves further
        than its velocity allows in this step (``now`` [s], as the velocity clamp): where
        the independent's new value would leave it out of range beyond that reach (a
        pitch step that shrinks the roll's range by more than the roll can follow), the
        independent's step is shortened the same way.
        """
        table, index = self.table, self.table.index
        for c in table.coupled:
            if c.independent not in new and c.dependent not in new:
                continue
            i, xi = index[c.dependent], index[c.independent]
            x0, d0 = self._last[xi], self._last[i]
            if x0 is None or d0 is None:
                continue  # no base: nothing to draw a path from
            x1, d1 = new.get(c.independent, x0), new.get(c.dependent, d0)
            lo_d, hi_d = table.lower[i], table.upper[i]
            if _box_violation(c, lo_d, hi_d, x0, d0, x0, d0) is not None:
                continue  # starting outside (a measured base): the way back is the target
            start = [(x0, d0)]
            was_read = c.independent in measured and c.dependent in measured
            if was_read:
                xm = _clip(measured[c.independent], table.lower[xi], table.upper[xi])
                lo, hi = c.bounds(xm)
                dm = _clip(measured[c.dependent], max(lo, lo_d), min(hi, hi_d))
                # Kept even when it and the last command alone span a box that leaves
                # the range (a reading a fraction of a mrad off, a lagging sensor):
                # dropping it would let a long step through while the joints are still
                # far behind. The pair then only goes on to the last command.
                start.append((xm, dm))
            # Where unanswered calls may still take either joint (:meth:`unanswered`): the
            # pair may be anywhere on the way there when this step starts.
            for xp in self._ends(xi):
                start.append((xp, d0))
            for dp in self._ends(i):
                start.append((x0, dp))

            def leaves(x, d, c=c, lo_d=lo_d, hi_d=hi_d, start=start):
                return _hull_violation(c, lo_d, hi_d, start + [(x, d)])

            movable = c.dependent in new  # an uncommanded dependent stays where it is
            # How far the dependent may move in this step, as the velocity clamp has it.
            allowed = reach = float("inf")
            if check_velocity and movable:
                allowed, reach = self._velocity_window(i, now)

            # The dependent's velocity reference: the last command NAOqi took (where it is,
            # d0, once a motion of its own or a stop made that differ).
            r0 = d0 if self._ref[i] is None else self._ref[i]

            def follow(
                xe,
                c=c,
                d0=d0,
                r0=r0,
                d1=d1,
                x0=x0,
                lo_d=lo_d,
                hi_d=hi_d,
                reach=reach,
                movable=movable,
            ):
                """The dependent at the independent's ``xe``: toward ``d1``, valid from
                ``x0`` to ``xe``, within its reach (``d0`` if it is not commanded)."""
                if not movable:
                    return d0
                d = _dependent_in_range(c, lo_d, hi_d, d1, x0, xe)
                return _clip(d, r0 - reach, r0 + reach)

            hit = leaves(x1, d1)
            too_far = abs(d1 - r0) > allowed + 1e-12
            if hit is None and not too_far:
                continue
            good, bad = 0.0, 1.0
            # Measured and last command already span a box out of range: the pair is
            # on its way to the last command, which is repeated (every box holding
            # both leaves too).
            on_its_way = _hull_violation(c, lo_d, hi_d, start) is not None
            # Holding the independent, the dependent heads for a value valid along the
            # whole step asked for (so that the next command can take it), else at x0.
            whole = follow(x1)
            if leaves(x0, whole) is not None:
                whole = follow(x0)
            best = (x0, whole)
            if leaves(x0, whole) is not None:
                best = (x0, d0)
            for _ in range(0 if on_its_way else BOX_BISECTIONS):
                mid = (good + bad) / 2
                xe = x0 + mid * (x1 - x0)
                de = follow(xe)
                if leaves(xe, de) is None:
                    good, best = mid, (xe, de)
                else:
                    bad = mid
            if hit is None:  # in range all the way, but the dependent cannot keep up
                self._note(
                    changes,
                    c.dependent,
                    "coupled",
                    "%s would have to move %.6g rad to stay in range at %s %.6g, beyond"
                    " its %.6g rad of reach in this step (max velocity); %.0f %% of the %s"
                    " step kept"
                    % (
                        c.dependent,
                        d1 - d0,
                        c.independent,
                        x1,
                        reach,
                        100 * good,
                        c.independent,
                    ),
                )
            else:
                since = ""
                if was_read:
                    since = " (measured at %s %.6g, %s %.6g)" % (
                        c.independent,
                        start[1][0],
                        c.dependent,
                        start[1][1],
                    )
                self._note(
                    changes,
                    c.dependent,
                    "coupled",
                    "the motion from (%s %.6g, %s %.6g)%s to (%.6g, %.6g) rad may leave the"
                    " coupled range at %s %.6g (%s %.6g outside [%.6g, %.6g]); %.0f %% of the"
                    " %s step kept"
                    % (
                        c.independent,
                        x0,
                        c.dependent,
                        d0,
                        since,
                        x1,
                        d1,
                        c.independent,
                        hit[0],
                        c.dependent,
                        hit[1],
                        hit[2],
                        hit[3],
                        100 * good,
                        c.independent,
                    ),
                )
            if c.independent in new:
                new[c.independent] = best[0]
            if movable:
                new[c.dependent] = best[1]

    def check_trajectory(self, joints, angle_lists, time_lists, now, measured=None):
        """Safe keyframes for ``angleInterpolation`` (absolute angles [rad], times [s]).

        Each keyframe is checked for finiteness and position, and against the previous
        keyframe for velocity, exactly (no jitter tolerance: the times are the
        client's). NAOqi starts the trajectory from wherever the joint is at that
        moment: between its ``measured`` angle (``{joint: rad}``, read just now) and the
        last command it may still be moving to. The first keyframe must be reachable
        from both (it is clamped into both windows; where they do not meet, the joint
        is too far from where it is heading for that first time, and the trajectory is
        refused). A coupled joint is clamped at each of its keyframes against the
        independent joint's keyframes, linearly interpolated; then the pair is checked
        along the whole path, from each start (:func:`coupled_path_violation`).

        Returns:
            the safe angle lists, one per joint; commits the final keyframes as the
            last command, reached at ``now`` + the last time.

        Raises:
            ShimError: ``SafetyRefused`` if the path leaves a coupled range between
                keyframes (or any change under the refuse policy).
        """
        table = self.table
        index = table.index
        self.refuse_busy(joints)
        changes = []
        master, slave = table.hip_master, table.hip_slave
        lists = dict((j, list(a)) for j, a in zip(joints, angle_lists))
        times = dict((j, list(t)) for j, t in zip(joints, time_lists))
        if (
            master in lists
            and slave in lists
            and (lists[slave] != lists[master] or times[slave] != times[master])
        ):
            self._note(changes, slave, "hip-coupling", "keyframes set to %s's" % master)
            lists[slave] = list(lists[master])
            times[slave] = list(times[master])
        measured = measured or {}
        for j in joints:
            i = index[j]
            prev, prev_t = self._last[i], 0.0
            starts = self._starts(j, measured)
            lo, hi = table.lower[i], table.upper[i]
            safe = []
            for k, (a, t) in enumerate(zip(lists[j], times[j])):
                if not is_finite(a):
                    self._note(
                        changes, j, "non-finite", "keyframe %d %r held at %.6g rad" % (k, a, prev)
                    )
                    a = prev
                if a < lo or a > hi:
                    self._note(
                        changes,
                        j,
                        "position",
                        "keyframe %d %.6g rad outside [%.6g, %.6g]" % (k, a, lo, hi),
                    )
                    a = _clip(a, lo, hi)
                # A hair inside the limit: NAOqi (and the simulated NAO) divide again.
                step = table.max_velocity[i] * (t - prev_t) * (1 - KEYFRAME_MARGIN)
                if k == 0 and len(starts) > 1:
                    a = self._first_keyframe(changes, j, a, t, starts, step, measured)
                elif abs(a - prev) > step:
                    self._note(
                        changes,
                        j,
                        "velocity",
                        "keyframe %d: %.6g rad in %.4f s exceeds"
                        " %.6g rad/s" % (k, a - prev, t - prev_t, table.max_velocity[i]),
                    )
                    a = _clip(a, prev - step, prev + step)
                safe.append(a)
                prev, prev_t = a, t
            lists[j] = safe
        for c in table.coupled:
            if c.dependent not in lists:
                continue
            i = index[c.dependent]
            if c.independent in lists:
                xt = [0.0] + times[c.independent]
                xa = [self._last[index[c.independent]]] + lists[c.independent]
            else:
                xt, xa = [0.0], [self._last[index[c.independent]]]
            safe = []
            for k, (d, t) in enumerate(zip(lists[c.dependent], times[c.dependent])):
                x = _interp(t, xt, xa)
                lo, hi = c.bounds(x)
                lo, hi = max(lo, table.lower[i]), min(hi, table.upper[i])
                if d < lo or d > hi:
                    self._note(
                        changes,
                        c.dependent,
                        "coupled",
                        "keyframe %d %.6g rad outside"
                        " [%.6g, %.6g] at %s %.6g rad" % (k, d, lo, hi, c.independent, x),
                    )
                    d = _clip(d, lo, hi)
                safe.append(d)
            lists[c.dependent] = safe
        # Keyframes alone are not enough: between them (or with one joint resting) the
        # pair may cross the coupled range. No keyframe clamp can fix that: refuse.
        for c in table.coupled:
            if c.independent not in lists and c.dependent not in lists:
                continue
            i, xi = index[c.dependent], index[c.independent]
            xt, xa = [0.0], [self._last[xi]]
            if c.independent in lists:
                xt, xa = xt + times[c.independent], xa + lists[c.independent]
            dt_, da = [0.0], [self._last[i]]
            if c.dependent in lists:
                dt_, da = dt_ + times[c.dependent], da + lists[c.dependent]
            xs = self._starts(c.independent, measured, clip=True)
            ds = self._starts(c.dependent, measured, clip=True)
            if c.independent not in lists:  # it rests anywhere between: its breakpoints too
                a, b = min(xs), max(xs)
                xs = xs + [p for p in c.breakpoints if a < p < b]
            hit = None
            for x0, d0 in set((x, d) for x in xs for d in ds):  # every start of the pair
                xa[0], da[0] = x0, d0
                hit = hit or coupled_path_violation(
                    c, table.lower[i], table.upper[i], xt, xa, dt_, da
                )
            if hit is not None:
                self.refusals += 1
                raise ShimError(
                    SAFETY_REFUSED,
                    "at %.4f s %s would be %.6g rad, outside its coupled range [%.6g, %.6g]"
                    " at %s %.6g rad, between keyframes; nothing was sent to NAOqi: add"
                    " keyframes that keep the pair inside the range"
                    % ((hit[0], c.dependent, hit[2], hit[3], hit[4], c.independent, hit[1])),
                )
        self._verify_keyframe_speeds(lists, times, measured)
        self._settle(changes)
        self.commands += 1
        for j in joints:
            i = index[j]
            self._last[i] = self._ref[i] = lists[j][-1]
            self._last_time[i] = now + times[j][-1]
            self._slack[i] = self.tolerance  # keyframes are checked exactly, no slack
            self._pending[i] = None
        if master in lists or slave in lists:
            driver = master if master in lists else slave
            for i in self._hip:
                self._last[i] = self._ref[i] = lists[driver][-1]
                self._last_time[i] = now + times[driver][-1]
                self._slack[i] = self.tolerance
                self._pending[i] = None
        self._forget_commanded(joints)
        return [lists[j] for j in joints], [times[j] for j in joints]

    def _verify_targets(self, new, out_joints, now, check_velocity):
        """The last word before NAOqi: every target in range, within its velocity window,
        and every coupled pair in its table where the joints will be (the commanded
        values, else the last commands, where a running motion takes them and anywhere
        up to what an unanswered call may still take them to).

        Raises:
            ShimError: ``SafetyRefused`` (the clamps above could not make it so).
        """
        table, index = self.table, self.table.index
        problems = []
        for j in out_joints:
            i = index[j]
            v = new[j]
            if not (table.lower[i] <= v <= table.upper[i]):
                problems.append("%s %.6g rad outside its range" % (j, v))
            if check_velocity and self._last_time[i] is not None:
                allowed = self._velocity_window(i, now)[0]
                if abs(v - self._ref[i]) > allowed + 1e-12:
                    problems.append("%s step %.6g rad beyond %.6g" % (j, v - self._ref[i], allowed))
            late = self._late_window(i) if check_velocity else None
            if late is not None and not (late[0] - 1e-12 <= v <= late[1] + 1e-12):
                problems.append(
                    "%s %.6g rad beyond max velocity from a setAngles whose answer never came"
                    % (j, v)
                )
        for c in table.coupled:
            if c.independent not in new and c.dependent not in new:
                continue
            xs, ds = self._where(c.independent, new), self._where(c.dependent, new)
            i = index[c.dependent]
            ds += self._pending_of(c.dependent, new)
            x_pending = self._pending_of(c.independent, new)
            if x_pending:  # anywhere up to them: their ends and the breakpoints between
                a, b = min(xs + x_pending), max(xs + x_pending)
                xs += x_pending + [p for p in c.breakpoints if a < p < b]
            for x in xs:
                lo, hi = c.bounds(x)
                lo, hi = max(lo, table.lower[i]), min(hi, table.upper[i])
                for d in ds:
                    if d < lo - 1e-9 or d > hi + 1e-9:
                        problems.append(
                            "%s %.6g rad outside [%.6g, %.6g] at %s %.6g rad"
                            % (c.dependent, d, lo, hi, c.independent, x)
                        )
        if problems:
            self.refusals += 1
            raise ShimError(
                SAFETY_REFUSED,
                "no safe version of this command was found, nothing was sent to NAOqi: %s"
                % "; ".join(problems),
            )

    def _where(self, joint, new):
        """Where ``joint`` will be [rad]: its commanded value, else its last command and
        where a running motion takes it."""
        if joint in new:
            return [new[joint]]
        out = [self._last[self.table.index[joint]]]
        if joint in self.heading:
            out.append(self.heading[joint])
        return [v for v in out if v is not None]

    def _verify_keyframe_speeds(self, lists, times, measured):
        """Every segment of the final keyframes within max velocity, from every start.

        The coupled clamp moves a dependent's keyframes after their velocity check; where
        that made a segment too fast, no clamp can keep both: refused.

        Raises:
            ShimError: ``SafetyRefused``.
        """
        table = self.table
        for j, angles in lists.items():
            i = table.index[j]
            limit = table.max_velocity[i] * (1 - KEYFRAME_MARGIN / 10)
            points = [(0.0, s) for s in self._starts(j, measured)]
            for t, a in zip(times[j], angles):
                for t0, a0 in points:
                    if abs(a - a0) > limit * (t - t0):
                        self.refusals += 1
                        raise ShimError(
                            SAFETY_REFUSED,
                            "%s: keyframe %.6g rad at %.4f s would need more than max"
                            " velocity %.6g rad/s from %.6g rad at %.4f s (kept in its"
                            " coupled range); nothing was sent to NAOqi: give it more time"
                            % (j, a, t, table.max_velocity[i], a0, t0),
                        )
                points = [(t, a)]

    def _starts(self, joint, measured, clip=False):
        """Where ``joint`` may be when NAOqi starts a trajectory [rad]: the last command,
        where a motion running is taking it, the ends of where it may still be heading
        (:meth:`_ends`: unanswered calls, an end a limp joint has not reached), and, if it
        was read, the measured angle; the measured angle last. The measured angle is where
        NAOqi starts from even beyond the joint's range (StandZero's elbow rolls of 0 are
        0.035 rad outside): ``clip`` brings it into the range only for the coupled path
        check, whose tables end there.

        The joint goes on moving between the reading and the moment NAOqi starts the
        trajectory, toward one of these, so it is anywhere between the measured angle
        and them: a keyframe within reach of every one is within reach of all between.
        """
        i = self.table.index[joint]
        out = [self._last[i]]
        if joint in self.heading:  # a motion NAOqi runs by itself is taking it there
            out.append(self.heading[joint])
        out.extend(v for v in self._ends(i) if v not in out)
        if joint in measured:
            m = measured[joint]
            if clip:
                m = _clip(m, self.table.lower[i], self.table.upper[i])
            if m != out[0]:
                out.append(m)
        return out

    def _first_keyframe(self, changes, joint, a, t, starts, step, measured):
        """The first keyframe ``a`` [rad] at ``t`` [s], clamped to within ``step`` [rad]
        of every start (``measured``: ``{joint: rad}`` read just now, for the message).

        Raises:
            ShimError: ``SafetyRefused`` when no angle in the joint's range is within
                reach of every start.
        """
        i = self.table.index[joint]
        m = measured.get(joint)
        where = "%s is measured at %s rad and may still be moving to %s rad" % (
            joint,
            "(not read)" if m is None else "%.6g" % m,
            ", ".join("%.6g" % x for x in ([x for x in starts if x != m] or starts)),
        )
        lo, hi = max(s - step for s in starts), min(s + step for s in starts)
        lo, hi = max(lo, self.table.lower[i]), min(hi, self.table.upper[i])
        if lo > hi:
            self.refusals += 1
            raise ShimError(
                SAFETY_REFUSED,
                "%s: no first keyframe at %.4f s is within its max velocity %.6g rad/s of"
                " all of them; nothing was sent to NAOqi: give the first keyframe more"
                " time, or wait until the joint is there" % (where, t, self.table.max_velocity[i]),
            )
        if a < lo or a > hi:
            self._note(
                changes,
                joint,
                "velocity",
                "keyframe 0: %.6g rad at %.4f s is beyond max velocity %.6g rad/s from"
                " where the joint may be (%s)" % (a, t, self.table.max_velocity[i], where),
            )
            a = _clip(a, lo, hi)
        return a

    def clip_posture(self, values):
        """``values`` (all joints, table order, rad) clipped into the position limits and
        the coupled tables, without counting: for the watchdog's hold."""
        table = self.table
        out = [_clip(v, lo, hi) for v, lo, hi in zip(values, table.lower, table.upper)]
        for c in table.coupled:
            i = table.index[c.dependent]
            lo, hi = c.bounds(out[table.index[c.independent]])
            out[i] = _clip(out[i], max(lo, table.lower[i]), min(hi, table.upper[i]))
        return out

    def check_fraction(self, value, what):
        """A fraction of max speed, finite in (0, 1]; above 1 is clamped (or refused)."""
        if not is_finite(value) or value <= 0:
            raise ShimError(
                ARGUMENT_ERROR, "%s must be a finite number in (0, 1], got %r" % (what, value)
            )
        if value > 1:
            changes = []
            self._note(changes, what, "speed", "%r above 1" % value)
            self._settle(changes)
            return 1.0
        return value
