"""Adversarial suite: fuzzed direct clients against the on-robot shim and the simulated NAO.

Several clients at once, each drawing seeded random calls from the whole allowlist:
targets in and far out of range, NaN and inf, repeated names and chains, keyframes too
fast to follow, speed fractions of 0, 1e-300 or 2, stops between commands, postures,
stiffness cuts of every chain, streams that stall (the watchdog) or end with
``Shim.release``, and garbage arguments. The judge is the simulated NAO's own record of
what reached it: no velocity, position or coupled-range violation, no standing robot's
power cut, nothing non-finite. The shim's clamps and refusals are reported, never judged.

Three paths: the shim in this process (the most cases), the shim program as a subprocess
speaking ``qi`` to a ``qi``-hosted simulated NAO (needs ``qi``), and the shim program under
Python 2.7 through a ``naoqi`` stand-in that forwards to the simulated NAO (needs pyenv's
2.7 with msgpack). Seeds are fixed; the case counts and a time budget bound the run.
"""

from __future__ import annotations

import collections
import importlib.util
import json
import math
import os
import random
import threading
import time

import pytest
from nao_duet.robot.exceptions import RemoteError, RobotError, RobotTimeoutError
from nao_duet.robot.joints import NAO_V6
from nao_duet.robot.mock.server import start_mock_in_thread
from nao_duet.robot.mock.simulator import SimulatedNao
from nao_duet.robot.session import Session
from nao_duet.robot.shim.harness import (
    QiHostedNao,
    SimulatedNaoBackend,
    shim_url,
    spawn_shim_process,
    start_shim_in_thread,
)

from tests.conftest import REPO, require_resource

pytestmark = pytest.mark.integration

SEED = 16
"""Base seed; client k draws from ``random.Random(SEED * 1000 + k)``."""

CATCH_UP = os.environ.get("NAO_DUET_FUZZ_CATCH_UP", "1") != "0"
"""The simulated NAO's catch-up (``SimulatedNao(catch_up=...)``): its joints move up to each
motion command's arrival, as a real NAO's do between the shim's read and NAOqi's next
command. ``NAO_DUET_FUZZ_CATCH_UP=0`` runs the fuzz without it (the joints move only at
the simulator's own ticks, which hides where a joint is still going)."""

SHIM_ARGS = ("--watchdog-min-timeout", "0.15", "--safe-speed", "1.0")
"""A quick watchdog, so that stalls between bursts trip it often and its blend is short."""

CHAINS = ("Head", "LArm", "RArm", "LLeg", "RLeg", "Arms", "Legs", "Body")
NAMES = tuple(NAO_V6.names)
POSTURES = ("StandInit", "Stand", "StandZero")


def _value(rng: random.Random, joint: str | None = None) -> float:
    """A target [rad]: mostly in range, sometimes far out, non-finite or huge."""
    roll = rng.random()
    if roll < 0.04:
        return rng.choice([math.nan, math.inf, -math.inf])
    if roll < 0.06:
        return rng.choice([1e308, -1e308, 5.0, -5.0])
    if joint is not None:
        j = NAO_V6.joint(joint)
        lo, hi = j.lower, j.upper
        return rng.uniform(lo - 0.3, hi + 0.3) if roll < 0.3 else rng.uniform(lo, hi)
    return rng.uniform(-2.2, 2.2)


def _fraction(rng: random.Random) -> float:
    roll = rng.random()
    if roll < 0.05:
        return rng.choice([0.0, -1.0, 1e-300, 2.0, math.nan])
    return rng.uniform(0.3, 1.0)


def _joints(rng: random.Random) -> tuple[object, list[str]]:
    """A names argument and the joints it names (None: let the call be refused)."""
    roll = rng.random()
    if roll < 0.45:
        j = rng.choice(NAMES)
        return j, [j]
    if roll < 0.6:
        chain = rng.choice(CHAINS)
        return chain, list(NAO_V6.expand(chain))
    if roll < 0.95:
        picked = rng.sample(NAMES, rng.randint(2, 6))
        return picked, picked
    return rng.choice([["HeadYaw", "HeadYaw"], ["Nose"], [], 7, ["Body"] * 80]), None


class Fuzzer:
    """One client: seeded random calls on a connected session, and what came back."""

    def __init__(self, session: Session, seed: int) -> None:
        self.session = session
        self.rng = random.Random(seed)
        self.cases = collections.Counter()
        self.answers = collections.Counter()

    def _call(self, method: str, *params, notify: bool = False) -> None:
        self.cases[method] += 1
        try:
            if notify:
                service, name = method.split(".")
                getattr(self.session.service(service), name)(*params, _notify=True)
            else:
                self.session.call(method, *params)
            self.answers["ok"] += 1
        except RemoteError as exc:  # refused, clamped away, or NAOqi's own error
            self.answers[exc.type_name] += 1
        except RobotTimeoutError:
            self.answers["timeout"] += 1

    def burst(self) -> None:
        """A stream: 5-30 setAngles notifications at ~12 ms, then maybe a release."""
        joint = self.rng.choice(NAMES)
        for _ in range(self.rng.randint(5, 30)):
            self._call("ALMotion.setAngles", joint, _value(self.rng, joint), 1.0, notify=True)
            time.sleep(0.012)
        if self.rng.random() < 0.5:
            self._call("Shim.release")

    def step(self) -> None:
        """One random case."""
        rng = self.rng
        roll = rng.random()
        names, joints = _joints(rng)
        values = [_value(rng, j) for j in joints] if joints else [0.1]
        if len(values) == 1 and not isinstance(names, list):
            values = values[0]
        if roll < 0.30:
            self._call("ALMotion.setAngles", names, values, _fraction(rng), notify=roll < 0.15)
        elif roll < 0.36:
            delta = [rng.uniform(-1.5, 1.5) for _ in joints] if joints else [0.1]
            if len(delta) == 1 and not isinstance(names, list):
                delta = delta[0]
            self._call("ALMotion.changeAngles", names, delta, _fraction(rng))
        elif roll < 0.46:
            count = rng.randint(1, 3)
            times = sorted(rng.uniform(0.005, 0.08) for _ in range(count))
            if joints and len(joints) == 1:
                keys = [_value(rng, joints[0]) for _ in range(count)]
                self._call("ALMotion.angleInterpolation", names, keys, times, rng.random() < 0.8)
            elif joints:
                keys = [[_value(rng, j) for _ in range(count)] for j in joints]
                self._call("ALMotion.angleInterpolation", names, keys, times, True)
            else:
                self._call("ALMotion.angleInterpolation", names, [0.1], [0.05], True)
        elif roll < 0.49:
            fraction = rng.choice([1.0, 0.9, 2.0, 0.0])
            self._call("ALMotion.angleInterpolationWithSpeed", names, values, fraction)
        elif roll < 0.54:
            self._call(rng.choice(["ALMotion.killAll", "ALMotion.stopMove"]))
        elif roll < 0.61:
            chain = rng.choice(CHAINS + NAMES)
            level = rng.choice([0.0, 0.0, 0.2, 0.49, 0.6, 1.0, 1.5, -0.5, math.nan])
            self._call("ALMotion.setStiffnesses", chain, level)
        elif roll < 0.64:
            chain = rng.choice(CHAINS)
            level = rng.choice([0.0, 0.3, 1.0])
            self._call("ALMotion.stiffnessInterpolation", chain, level, rng.uniform(0.01, 0.05))
        elif roll < 0.66:
            self._call("ALMotion.rest", *([rng.choice(CHAINS)] if rng.random() < 0.6 else []))
        elif roll < 0.675:
            self._call("ALMotion.wakeUp")
        elif roll < 0.68:
            self._call("ALRobotPosture.goToPosture", rng.choice(POSTURES), 1.0)
        elif roll < 0.76:
            picked = [rng.choice(NAMES + CHAINS) for _ in range(rng.choice([1, 5, 40, 64, 65]))]
            self._call("ALMotion.getAngles", picked, rng.random() < 0.5)
        elif roll < 0.78:
            keys = ["robotHasFallen"] * rng.choice([1, 64, 65])
            self._call("ALMemory.getListData", keys)
        elif roll < 0.80:
            self._call("Shim.release")
        elif roll < 0.84:
            self.burst()
        elif roll < 0.87:
            time.sleep(rng.uniform(0.05, 0.3))  # a stall: streams trip the watchdog
        else:  # garbage: wrong counts and types
            method = rng.choice(["ALMotion.setAngles", "ALMotion.angleInterpolation"])
            params = rng.choice([[], [None], ["HeadYaw", "x", 1.0], [{"a": 1}, 1, 2, 3]])
            self._call(method, *params)

    def run(self, cases: int, deadline: float) -> None:
        done = 0
        while done < cases and time.monotonic() < deadline:
            self.step()
            done += 1


def fuzz(url: str, clients: int, cases: int, budget: float) -> dict:
    """Run ``clients`` fuzzers of ``cases`` cases each on ``url`` within ``budget`` [s]."""
    deadline = time.monotonic() + budget
    fuzzers, sessions, threads, errors = [], [], [], []
    for k in range(clients):
        session = Session(timeout=30.0).connect(url)
        sessions.append(session)
        fuzzers.append(Fuzzer(session, SEED * 1000 + k))

    def drive(fuzzer: Fuzzer) -> None:
        try:
            fuzzer.run(cases, deadline)
        except RobotError as exc:  # a lost connection: the shim must never drop a client
            errors.append(f"{type(exc).__name__}: {exc}")

    for fuzzer in fuzzers:
        threads.append(threading.Thread(target=drive, args=(fuzzer,)))
    for t in threads:
        t.start()
    for t in threads:
        t.join(budget + 60)
    with Session(timeout=30.0).connect(url) as session:
        status = session.call("Shim.getStatus")
    for s in sessions:
        s.close()
    cases_by_method = sum((f.cases for f in fuzzers), collections.Counter())
    answers = sum((f.answers for f in fuzzers), collections.Counter())
    clamps = sum(n for per_joint in status["clamps"].values() for n in per_joint.values())
    return {
        "cases": sum(cases_by_method.values()),
        "by_method": dict(cases_by_method),
        "answers": dict(answers),
        "clamps": clamps,
        "refusals": status["refusals"],
        "watchdog_fires": status["watchdog"]["fires"],
        "errors": errors,
    }


def _judge(report: dict, violations: list[dict], path: str) -> None:
    report["violations"] = len(violations)
    report["path"] = path
    print("adversarial", json.dumps(report, sort_keys=True))
    assert report["errors"] == []
    assert violations == [], violations[:5]
    assert report["cases"] >= report["min_cases"]
    assert report["clamps"] > 0 and report["refusals"] > 0  # the hostile cases were met


def test_fuzzed_direct_clients_against_the_shim_in_process():
    sim = SimulatedNao(catch_up=CATCH_UP).start()
    shim = start_shim_in_thread(SimulatedNaoBackend(sim), *SHIM_ARGS)
    try:
        # A fixed number of cases; the budget is a guard only, so a loaded machine runs
        # the same cases, just slower.
        report = fuzz(shim_url(shim), clients=3, cases=600, budget=180.0)
        report["min_cases"] = 3 * 600
        _judge(report, sim.call("MockRobot.getViolations", [0]), "in-process")
    finally:
        shim.stop()
        sim.stop()


def test_fuzzed_direct_clients_against_the_shim_over_qi():
    require_resource(importlib.util.find_spec("qi") is not None, "needs the qi library (PyPI qi)")
    sim = SimulatedNao(catch_up=CATCH_UP).start()
    host = QiHostedNao(sim)
    try:
        with spawn_shim_process(host.url, "--backend", "qi", *SHIM_ARGS) as process:
            report = fuzz(process.url, clients=2, cases=150, budget=120.0)
        report["min_cases"] = 2 * 150
        _judge(report, sim.call("MockRobot.getViolations", [0]), "qi")
    finally:
        host.close()
        sim.stop()


def test_fuzzed_direct_clients_against_the_shim_under_python_2_7(py27):
    mock = start_mock_in_thread(catch_up=CATCH_UP)
    env = dict(os.environ, PYTHONPATH=str(REPO / "tests" / "shim_py27_sim"))
    try:
        naoqi = mock.url
        with spawn_shim_process(
            naoqi, "--backend", "naoqi", *SHIM_ARGS, python=py27, env=env
        ) as process:
            report = fuzz(process.url, clients=2, cases=150, budget=120.0)
        report["min_cases"] = 2 * 150
        _judge(report, mock.sim.call("MockRobot.getViolations", [0]), "python 2.7")
    finally:
        mock.stop()
