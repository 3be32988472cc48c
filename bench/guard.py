"""Cost of the balance and self-collision stage per command, against the chain without it.

Each workload (3,000 requests) is streamed through ``SafetyFilter`` without the stage
(the baseline: the existing chain) and with it (``guard=GuardConfig()``), alternately for
``--rounds`` rounds, so both see the same machine noise. Workloads:

* ``arms``: arms and head on slow sines around StandInit, legs at StandInit (normal
  motion: the soles kept, nothing near a margin: the stage's one-posture path);
* ``near``: the same with the left hand swinging into the thigh and back and the body
  leaning toward the heels (the stage samples steps and cuts them);
* ``legs``: every joint on a sine, legs included (each request's legs would move a sole:
  the stage projects them every tick);
* ``random``: a new random target in the joint ranges every 10 ticks, with NaN joints
  (the safety test's worst case).

Reported per workload: median and p99 per command [ms] of the chain alone and with the
stage (wall), the stage's share (with minus without, at the median and p99) and the ratio;
the same chains' CPU time (``time.thread_time_ns``: the machine may be shared, and CPU
time leaves out the time other processes take the core); and the stage's own time, wall
and CPU, measured around its two calls inside the chain (``stage_own_*``: median and p99
over all commands of all rounds). ``--reference`` times the stage's Python methods
(``BodyGuard(..., compiled=False)``) instead of its compiled kernels. Prints JSON. Target:
the stage's p99 <= 0.3 ms (issue 17).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from nao_duet.robot.balance_guard import BodyGuard, GuardConfig  # noqa: E402
from nao_duet.robot.joints import NAO_V6  # noqa: E402
from nao_duet.robot.safety import SafetyFilter, limits_for  # noqa: E402

PERIOD = NAO_V6.cycle_time
BASE = np.array(NAO_V6.posture("StandInit"), dtype=float)
ARMS_HEAD = [NAO_V6.index(n) for n in NAO_V6.expand(["Head", "LArm", "RArm"])]


def workload(kind: str, n: int, seed: int = 0) -> list[np.ndarray]:
    """``n`` requests [rad] of one kind."""
    rng = np.random.default_rng(seed)
    index = NAO_V6.index
    requests = []
    target = BASE
    for k in range(n):
        r = BASE.copy()
        if kind == "arms":
            r[ARMS_HEAD] += 0.3 * np.sin(k * 0.03 + np.arange(len(ARMS_HEAD)))
        elif kind == "near":
            swing = 0.5 + 0.5 * np.sin(k * 0.02)
            r[index("LShoulderPitch")] = 1.4 + 0.35 * swing
            r[index("LShoulderRoll")] = 0.3 - 0.55 * swing
            r[index("LElbowRoll")] = -1.0 + 0.95 * swing
            for side in "LR":
                r[index(f"{side}AnklePitch")] += 0.25 * swing
                r[index(f"{side}HipPitch")] += 0.2 * swing
        elif kind == "legs":
            r += 0.2 * np.sin(k * 0.03 + np.arange(len(r)))
        else:
            if k % 10 == 0:
                target = rng.uniform(NAO_V6.lower, NAO_V6.upper)
                target[rng.random(len(r)) < 0.1] = np.nan
            r = target
        requests.append(r)
    return requests


def run(requests: list[np.ndarray], guard: bool, compiled: bool = True) -> dict[str, np.ndarray]:
    """Per call [s]: the chain's wall and CPU time, and (with the stage) the stage's own
    (``prepare`` + ``finish``, timed inside the chain), streaming ``requests`` through a
    fresh filter; ``compiled`` False: the stage's Python methods (the reference)."""
    chain = SafetyFilter(BASE, PERIOD, guard=GuardConfig() if guard else None)
    if guard and not compiled:
        limits = limits_for(chain.config)
        chain.guard = BodyGuard(
            chain.last_command,
            PERIOD,
            limits.max_velocity * chain.config.velocity_scale,
            limits.lower,
            limits.upper,
            GuardConfig(),
            compiled=False,
        )
    n = len(requests)
    out = {key: np.zeros(n) for key in ("wall", "cpu", "stage_wall", "stage_cpu")}
    k = 0
    if guard:
        stage = chain.guard

        def timed(method):
            def call(*args):
                w, c = time.perf_counter_ns(), time.thread_time_ns()
                result = method(*args)
                out["stage_cpu"][k] += time.thread_time_ns() - c
                out["stage_wall"][k] += time.perf_counter_ns() - w
                return result

            return call

        stage.prepare, stage.finish = timed(stage.prepare), timed(stage.finish)
    for k, request in enumerate(requests):  # noqa: B007 (timed() reads k)
        w, c = time.perf_counter_ns(), time.thread_time_ns()
        chain(request, PERIOD)
        out["cpu"][k] = time.thread_time_ns() - c
        out["wall"][k] = time.perf_counter_ns() - w
    return {key: v * 1e-9 for key, v in out.items()}


def _stats(x: np.ndarray) -> dict[str, float]:
    """Median and p99 [ms] of times [s]."""
    return {"median_ms": float(np.median(x) * 1e3), "p99_ms": float(np.percentile(x, 99) * 1e3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--requests", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--workloads", default="arms,near,legs,random")
    parser.add_argument(
        "--reference",
        action="store_true",
        help="time the stage's Python methods instead of its compiled kernels",
    )
    args = parser.parse_args()
    compiled = not args.reference
    out = {
        "bench": "guard",
        "requests": args.requests,
        "rounds": args.rounds,
        "stage": "compiled" if compiled else "reference",
        "workloads": {},
    }
    for kind in args.workloads.split(","):
        requests = workload(kind, args.requests)
        base, staged = [], []
        for _ in range(args.rounds):
            base.append(run(requests, guard=False))
            staged.append(run(requests, guard=True, compiled=compiled))

        def joined(rounds, key):
            return np.concatenate([r[key] for r in rounds])

        b, s = joined(base, "wall"), joined(staged, "wall")
        result = {
            "chain_median_ms": float(np.median(b) * 1e3),
            "chain_p99_ms": float(np.percentile(b, 99) * 1e3),
            "with_stage_median_ms": float(np.median(s) * 1e3),
            "with_stage_p99_ms": float(np.percentile(s, 99) * 1e3),
            "stage_median_ms": float((np.median(s) - np.median(b)) * 1e3),
            "stage_p99_ms": float((np.percentile(s, 99) - np.percentile(b, 99)) * 1e3),
            "ratio_median": float(np.median(s) / np.median(b)),
            "chain_cpu": _stats(joined(base, "cpu")),
            "with_stage_cpu": _stats(joined(staged, "cpu")),
            "stage_own_wall": _stats(joined(staged, "stage_wall")),
            "stage_own_cpu": _stats(joined(staged, "stage_cpu")),
        }
        out["workloads"][kind] = result
        print(json.dumps({kind: result}), file=sys.stderr, flush=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
