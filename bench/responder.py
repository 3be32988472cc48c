"""Benchmark of the live responder's cost per frame on real data (SBU, K3HI).

For SBU and K3HI punching and kicking, split as in ``bench/interaction.py`` (train on one
split; the test split holds recordings of participants not seen in training), one FNN is
fitted per feature kind (a few trainlm epochs: the cost does not depend on the weights).
Every test frame is then pushed one at a time, ``time.perf_counter`` (wall) and
``time.thread_time_ns`` (this thread's CPU time: a shared machine's other processes
pollute the wall p99, not it) around each push, and per case the report gives the median
and p99 of both in microseconds (target p99 <= 200 us) of:

* ``angles.single_frame``: angle features (the paper's), the single-frame encode path;
* ``angles.batch_path``: the same model through the encoders' batch methods (the
  reference path, the baseline), pushed alternately with the single-frame responder,
  recording by recording, so both see the same machine load;
* ``angles.single_frame_with_skeleton``: push plus reading the reactor's skeleton (what
  a virtual character needs; robot mode sends the features and skips the decode), with
  ``median_ratio``/``p99_ratio`` against ``angles.single_frame`` (its baseline: the
  same push without the decode);
* ``positions``: position features, the single-frame path, with ``batch_path`` (its
  baseline, as for angles) and ``median_ratio``/``p99_ratio`` against it. Position
  features have no single-frame encoder, so both run the same code: the ratio is an
  A/A check (about 1; its p99 shows the noise floor). ``to_angles_single_frame`` gives
  the ratios against ``angles.single_frame``, the paper's features, pushed in the same
  run.
* ``rnn_positions``: the Elman net as ``nao-duet train --model rnn`` fits it (blend and
  response layer, position features; a few trainbr epochs), the single-frame path, with
  ratios against ``positions`` (the FNN).

All six paths are pushed alternately, recording by recording (the order reversed
every other recording), so every path and its baseline see the same machine load.

Prints one JSON document, with the load average before and after: the timings depend
on what else runs on the machine. ``--repeats`` passes over the test frames per path.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time
from dataclasses import replace

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from nao_duet.interaction.datasets import load_dataset  # noqa: E402
from nao_duet.interaction.model import ModelConfig, fit_interaction_model  # noqa: E402
from nao_duet.interaction.responder import Responder  # noqa: E402

from bench.interaction import DEFAULT_DATA, split  # noqa: E402

CASES = ("sbu/punching", "sbu/kicking", "k3hi/punching", "k3hi/kicking")


def _push_costs(
    responder: Responder, actor: np.ndarray, skeleton: bool
) -> tuple[list[float], list[float]]:
    """Wall and CPU (this thread's) seconds per push over one recording, from a reset
    responder."""
    responder.reset()
    wall, cpu = [], []
    for frame in actor:
        start_cpu = time.thread_time_ns()
        start = time.perf_counter()
        response = responder.push(frame)
        if skeleton:
            response.skeleton  # noqa: B018 - the lazy decode is what is measured
        wall.append(time.perf_counter() - start)
        cpu.append((time.thread_time_ns() - start_cpu) * 1e-9)
    return wall, cpu


def _summary(costs: list[float], cpu: list[float]) -> dict[str, float]:
    """Wall-clock median/p99/max [us] and the same of this thread's CPU time: the wall
    p99 of a shared machine holds other processes' time slices, the CPU time does not."""
    us, cpu_us = 1e6 * np.array(costs), 1e6 * np.array(cpu)
    return {
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
        "cpu_median_us": float(np.median(cpu_us)),
        "cpu_p99_us": float(np.percentile(cpu_us, 99)),
        "cpu_max_us": float(cpu_us.max()),
        "pushes": int(us.size),
    }


def _ratios(path: dict[str, float], baseline: dict[str, float]) -> dict[str, float]:
    return {
        "median_ratio": path["median_us"] / baseline["median_us"],
        "p99_ratio": path["p99_us"] / baseline["p99_us"],
    }


def measure(paths: dict[str, tuple[Responder, bool]], test, repeats: int) -> dict[str, dict]:
    """Per named (responder, read skeleton) path: cost summary, paths interleaved."""
    costs: dict[str, list[float]] = {name: [] for name in paths}
    cpu: dict[str, list[float]] = {name: [] for name in paths}
    names = list(paths)
    turn = 0
    for _ in range(repeats):
        for recording in test:
            for name in names if turn % 2 == 0 else names[::-1]:
                responder, skeleton = paths[name]
                wall, thread = _push_costs(responder, recording.actor, skeleton)
                costs[name] += wall
                cpu[name] += thread
            turn += 1
    return {name: _summary(costs[name], cpu[name]) for name in costs}


def run_case(data: pathlib.Path, case: str, repeats: int) -> dict:
    dataset, interaction = case.split("/")
    train, test, how = split(load_dataset(data, interaction, [dataset]))
    base = ModelConfig(net="fnn", epochs=2)
    angles = fit_interaction_model(
        train, replace(base, actor_features="angles", reactor_features="angles")
    )
    positions = fit_interaction_model(train, base)
    # The Elman net as `nao-duet train --model rnn` makes it (blend, response layer).
    elman = fit_interaction_model(train, replace(base, net="rnn"))
    timed = measure(
        {
            "single_frame": (Responder(angles), False),
            "batch_path": (Responder(angles, single_frame=False), False),
            "single_frame_with_skeleton": (Responder(angles), True),
            "positions": (Responder(positions), False),
            "positions_batch_path": (Responder(positions, single_frame=False), False),
            "rnn_positions": (Responder(elman), False),
        },
        test,
        repeats,
    )
    single, batch = timed["single_frame"], timed["batch_path"]
    skeleton = timed["single_frame_with_skeleton"]
    position, position_batch = timed["positions"], timed["positions_batch_path"]
    return {
        "split": how,
        "test_recordings": len(test),
        "dims": {"actor": angles.actor_space.dim, "reactor": angles.reactor_space.dim},
        "history": angles.mapping.history,
        "angles": {
            "single_frame": single,
            "batch_path": batch,
            "single_frame_with_skeleton": {
                **skeleton,
                "baseline": "single_frame",
                **_ratios(skeleton, single),
            },
            **_ratios(single, batch),
            "p99_target_met": single["p99_us"] <= 200.0,
            "cpu_p99_target_met": single["cpu_p99_us"] <= 200.0,
        },
        "positions": {
            **position,
            "batch_path": position_batch,
            **_ratios(position, position_batch),
            "to_angles_single_frame": _ratios(position, single),
            "p99_target_met": position["p99_us"] <= 200.0,
            "cpu_p99_target_met": position["cpu_p99_us"] <= 200.0,
        },
        "rnn_positions": {
            **timed["rnn_positions"],
            "baseline": "positions (the FNN, same features)",
            **_ratios(timed["rnn_positions"], position),
            "p99_target_met": timed["rnn_positions"]["p99_us"] <= 200.0,
            "cpu_p99_target_met": timed["rnn_positions"]["cpu_p99_us"] <= 200.0,
        },
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data", type=pathlib.Path, default=DEFAULT_DATA)
    parser.add_argument("--cases", nargs="+", default=list(CASES), help="e.g. sbu/punching")
    parser.add_argument("--repeats", type=int, default=3, help="passes over the test frames")
    args = parser.parse_args(argv)
    if not (args.data / "MANIFEST.tsv").is_file():
        print(json.dumps({"error": f"no dataset folder with MANIFEST.tsv at {args.data}"}))
        return 2
    report = {"cpus": os.cpu_count(), "load_average_before": list(os.getloadavg())}
    report["repeats"] = args.repeats
    report["cases"] = {case: run_case(args.data, case, args.repeats) for case in args.cases}
    report["load_average_after"] = list(os.getloadavg())
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
